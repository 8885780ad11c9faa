"""The robot's status, published by the control loop's process and read by the UI's, without locks.

The loop writes a snapshot every few ticks into a latest-value box in shared memory
(`multiprocessing.shared_memory`), guarded by a seqlock: the writer makes the sequence number odd,
copies the fields in, and makes it even again; a reader copies the block and keeps the copy only if
the sequence number was even and unchanged across the copy. The writer never waits for a reader,
and a reader that stalls or dies costs the loop nothing (realtime_tools' RealtimeBuffer, across
processes: a browser's pose updates hold the UI process's GIL for about a millisecond each, which
inside the loop's process cost it 2-5 % of its deadlines).

Every field is float64; its name, size and meaning are declared once in `status_fields`.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from multiprocessing import resource_tracker, shared_memory

import numpy as np

from control_core.intent import FIELDS
from models.joints import N_ACTUATED

GAIN_KEYS = tuple(spec.key for spec in FIELDS)


@dataclass(frozen=True)
class StatusField:
    """One field of the snapshot: name, number of float64 values, what it holds (with its unit)."""

    name: str
    size: int
    doc: str


def status_fields(nq_true: int) -> tuple[StatusField, ...]:
    """The snapshot's fields; nq_true: the simulation's qpos size (0 on a real bus)."""
    n = N_ACTUATED
    return (
        StatusField("link_open", 1, "1 while a link is open and the loop runs; 0: no link, every drive disabled"),
        StatusField("ticks", 1, "control ticks run since the link opened"),
        StatusField("missed", 1, "deadlines missed since the link opened"),
        StatusField("sim_time", 1, "bus clock, s"),
        StatusField("realtime_factor", 1, "bus time per wall time over the last second"),
        StatusField("loop_rate", 1, "ticks per wall second over the last second, Hz"),
        StatusField("miss_recent", 1, "deadlines missed over the last second, % of deadlines"),
        StatusField("control_median", 1, "estimate + control phases, median over the last 1000 ticks, s"),
        StatusField("control_p99", 1, "estimate + control phases, 99th percentile over the last 1000 ticks, s"),
        StatusField("stage", 1, "control_core.core.Stage, by its index in the enum"),
        StatusField("hand_mode", 1, "0 guide, 1 goal"),
        StatusField("posture_mode", 1, "0 self-motion, 1 naive"),
        StatusField("parked", 1, "1 while the base is parked"),
        StatusField("estop", 1, "1 while STOP holds"),
        StatusField("upper_body_enabled", 1, "the operator's enable flag of the upper body"),
        StatusField("base_enabled", 1, "the operator's enable flag of the base"),
        StatusField("intent_seq", 1, "sequence number of the intent the loop runs"),
        StatusField("q", 20, "estimated configuration (Pinocchio order: base xyz, quaternion xyzw, joints), m, rad"),
        StatusField("v", 19, "estimated velocity (Pinocchio order), m/s, rad/s"),
        StatusField("qpos_true", nq_true, "ground truth (MuJoCo qpos), simulation only"),
        StatusField("has_truth", 1, "1 where qpos_true is the simulation's state"),
        StatusField("com_goal", 2, "COM task goal as glided (support-centred, heading axes), m"),
        StatusField("hand_goal", 3, "hand task goal as glided: base axes from the base (guide) or world (goal), m"),
        StatusField("hand_goal_world", 3, "the hand goal in the world, m"),
        StatusField("hand", 3, "estimated hand position in the world, m"),
        StatusField("com", 3, "estimated centre of mass in the world, m"),
        StatusField("contacts", 9, "estimated wheel contact points in the world, 3 x (x, y, z), m"),
        StatusField("gains", len(GAIN_KEYS), f"effective gains after the mode's scaling, {', '.join(GAIN_KEYS)}"),
        StatusField("com_error", 2, "COM task error, m"),
        StatusField("hand_error", 3, "hand task error, m"),
        StatusField("posture_error", 1, "posture task error norm, rad"),
        StatusField("wheel_load", 3, "wheel normal forces the controller's model predicts, N"),
        StatusField("wheel_load_true", 3, "wheel normal forces in the simulation, N (NaN on a real bus)"),
        StatusField("support_scale", 1, "the support guard's weight of the references, 0..1"),
        StatusField("drive_state", n, "CiA 402 state per drive (hw_bridge.cia402.State value)"),
        StatusField("drive_fault", n, "latched fault code per drive (0 none, -1 feedback lost, else EMCY code)"),
        StatusField("tau", n, "commanded torque per drive, N m"),
        StatusField("saturated", n, "1 where the torque is at the drive's limit"),
        StatusField("enable", n, "1 where the drive is commanded on"),
        StatusField("hand_force", 3, "estimated pull on the hand, world axes, N"),
        StatusField("grip_force", 3, "the simulated grip's force on the hand, N"),
        StatusField("grip_point", 3, "the grip handle's position, m (NaN when released)"),
    )


class Snapshot:
    """One consistent copy of the status: each field by name, a float for size 1, else an array."""

    def __init__(self, fields: tuple[StatusField, ...], values: np.ndarray) -> None:
        self._values = values
        self._slices: dict[str, slice] = {}
        offset = 0
        for f in fields:
            self._slices[f.name] = slice(offset, offset + f.size)
            offset += f.size

    def __getattr__(self, name: str) -> float | np.ndarray:
        try:
            s = self._slices[name]
        except KeyError:
            raise AttributeError(name) from None
        return float(self._values[s.start]) if s.stop - s.start == 1 else self._values[s]

    def gain(self, key: str) -> float:
        """An effective gain by the intent's key, e.g. "com.kp"."""
        return float(self.gains[GAIN_KEYS.index(key)])


class StatusBox:
    """The shared-memory seqlock: `publish` from one writer, `read` from any number of readers.

    The process that creates it (create=True) unlinks the memory on close; others only attach. A
    process that is not the creator's multiprocessing child (which shares its resource tracker) attaches
    with track=False: on Python 3.11 its own tracker would otherwise unlink the memory when it exits.
    """

    def __init__(self, nq_true: int, name: str | None = None, create: bool = False, track: bool = True) -> None:
        self.fields = status_fields(nq_true)
        self.size = sum(f.size for f in self.fields)
        nbytes = 8 * (1 + self.size)
        self._owner = create
        self._shm = shared_memory.SharedMemory(name=name, create=create, size=nbytes if create else 0)
        if not (create or track):
            resource_tracker.unregister(self._shm._name, "shared_memory")
        if self._shm.size < nbytes:
            raise ValueError(f"status memory {self._shm.name}: {self._shm.size} bytes, expected {nbytes}")
        self._block = np.ndarray((1 + self.size,), np.float64, self._shm.buf)
        if create:
            self._block[:] = 0.0
        self.stage = np.zeros(self.size)  # the writer fills this, then publish() copies it in
        self._views: dict[str, np.ndarray] = {}
        offset = 0
        for f in self.fields:
            self._views[f.name] = self.stage[offset : offset + f.size]
            offset += f.size

    @property
    def name(self) -> str:
        """The shared memory's name, for another process to attach to."""
        return self._shm.name

    def view(self, name: str) -> np.ndarray:
        """The writer's staging array of one field (fill it, then publish())."""
        return self._views[name]

    def publish(self) -> None:
        """Copy the staged fields into the box (the writer's side: never waits)."""
        block = self._block
        block[0] += 1.0  # odd: being written
        block[1:] = self.stage
        block[0] += 1.0  # even: consistent

    def read(self, timeout_s: float = 0.05) -> Snapshot | None:
        """The latest consistent snapshot, or None if nothing was published yet or no copy was consistent
        within timeout_s."""
        block = self._block
        deadline = time.monotonic() + timeout_s
        while True:
            before = block[0]
            copy = block[1:].copy()
            if before == block[0] and before % 2 == 0:
                return Snapshot(self.fields, copy) if before > 0 else None
            if time.monotonic() > deadline:
                return None
            time.sleep(0)

    def wait(self, condition, timeout_s: float, poll_s: float = 0.02) -> Snapshot | None:
        """The first snapshot (read every poll_s) for which condition holds; None after timeout_s."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            s = self.read()
            if s is not None and condition(s):
                return s
            time.sleep(poll_s)
        return None

    def close(self) -> None:
        """Detach (and unlink, if this process created the memory)."""
        self._views.clear()
        del self._block
        with contextlib.suppress(BufferError):
            self._shm.close()
        if self._owner:
            with contextlib.suppress(FileNotFoundError):
                self._shm.unlink()
