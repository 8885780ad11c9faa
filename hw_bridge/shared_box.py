"""A latest-value box in shared memory between processes, guarded by a seqlock, without locks.

One writer copies its staged fields in with `publish`: it makes the sequence number odd, copies the
fields, and makes it even again. A reader copies the block and keeps the copy only if the sequence
number was even and unchanged across the copy. The writer never waits for a reader, and a reader
that stalls or dies costs the writer nothing (realtime_tools' RealtimeBuffer, across processes).
Every field is float64, declared once as a BoxField with its size and meaning.
"""

from __future__ import annotations

import contextlib
import itertools
import time
from dataclasses import dataclass
from multiprocessing import resource_tracker, shared_memory

import numpy as np


@dataclass(frozen=True)
class BoxField:
    """One field of a box: name, number of float64 values, what it holds (with its unit)."""

    name: str
    size: int
    doc: str


class Snapshot:
    """One consistent copy of a box: each field by name, a float for size 1, else an array."""

    def __init__(self, slices: dict[str, slice], values: np.ndarray) -> None:
        self._values = values
        self._slices = slices  # the box's, shared by its every snapshot

    def __getattr__(self, name: str) -> float | np.ndarray:
        try:
            s = self._slices[name]
        except KeyError:
            raise AttributeError(name) from None
        return float(self._values[s.start]) if s.stop - s.start == 1 else self._values[s]


class SharedBox:
    """The shared-memory seqlock: `publish` from one writer, `read` from any number of readers.

    The process that creates it (create=True) unlinks the memory on close; others only attach. A
    process that is not the creator's multiprocessing child (which shares its resource tracker) attaches
    with track=False: on Python 3.11 its own tracker would otherwise unlink the memory when it exits.
    """

    snapshot: type[Snapshot] = Snapshot  # what read() returns

    def __init__(
        self, fields: tuple[BoxField, ...], name: str | None = None, create: bool = False, track: bool = True
    ) -> None:
        self.fields = fields
        self.size = sum(f.size for f in self.fields)
        nbytes = 8 * (1 + self.size)
        self._owner = create
        self._shm = shared_memory.SharedMemory(name=name, create=create, size=nbytes if create else 0)
        if not (create or track):
            resource_tracker.unregister(self._shm._name, "shared_memory")
        if self._shm.size < nbytes:
            raise ValueError(f"shared memory {self._shm.name}: {self._shm.size} bytes, expected {nbytes}")
        self._block = np.ndarray((1 + self.size,), np.float64, self._shm.buf)
        if create:
            self._block[:] = 0.0
        self.stage = np.zeros(self.size)  # the writer fills this, then publish() copies it in
        ends = list(itertools.accumulate(f.size for f in self.fields))
        self._slices = {f.name: slice(end - f.size, end) for f, end in zip(self.fields, ends, strict=True)}
        self._views = {name: self.stage[s] for name, s in self._slices.items()}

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
                return self.snapshot(self._slices, copy) if before > 0 else None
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
