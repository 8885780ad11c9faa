"""The robot's status, published by the control loop's process and read by the UI's, without locks.

The loop writes a snapshot every few ticks into a latest-value box in shared memory
(hw_bridge.shared_box: a seqlock; the writer never waits for a reader). The UI runs in its own
process because a browser's pose updates hold the UI process's GIL for about a millisecond each,
which inside the loop's process cost it 2-5 % of its deadlines.

Every field is float64; its name, size and meaning are declared once in `status_fields`.
"""

from __future__ import annotations

from control_core.intent import FIELDS
from hw_bridge import shared_box
from hw_bridge.shared_box import BoxField, SharedBox
from models.joints import N_ACTUATED

GAIN_KEYS = tuple(spec.key for spec in FIELDS)


def status_fields(nq_true: int) -> tuple[BoxField, ...]:
    """The snapshot's fields; nq_true: the simulation's qpos size (0 on a real bus)."""
    n = N_ACTUATED
    return (
        BoxField("link_open", 1, "1 while a link is open and the loop runs; 0: no link, every drive disabled"),
        BoxField("ticks", 1, "control ticks run since the link opened"),
        BoxField("missed", 1, "deadlines missed since the link opened"),
        BoxField("sim_time", 1, "bus clock, s"),
        BoxField("realtime_factor", 1, "bus time per wall time over the last second"),
        BoxField("loop_rate", 1, "ticks per wall second over the last second, Hz"),
        BoxField("miss_recent", 1, "deadlines missed over the last second, % of deadlines"),
        BoxField("control_median", 1, "estimate + control phases, median over the last 1000 ticks, s"),
        BoxField("control_p99", 1, "estimate + control phases, 99th percentile over the last 1000 ticks, s"),
        BoxField("stage", 1, "control_core.core.Stage, by its index in the enum"),
        BoxField("hand_mode", 1, "0 guide, 1 goal"),
        BoxField("posture_mode", 1, "0 self-motion, 1 naive"),
        BoxField("parked", 1, "1 while the base is parked"),
        BoxField("estop", 1, "1 while STOP holds"),
        BoxField("upper_body_enabled", 1, "the operator's enable flag of the upper body"),
        BoxField("base_enabled", 1, "the operator's enable flag of the base"),
        BoxField("intent_seq", 1, "sequence number of the intent the loop runs"),
        BoxField("q", 20, "estimated configuration (Pinocchio order: base xyz, quaternion xyzw, joints), m, rad"),
        BoxField("v", 19, "estimated velocity (Pinocchio order), m/s, rad/s"),
        BoxField("qpos_true", nq_true, "ground truth (MuJoCo qpos), simulation only"),
        BoxField("has_truth", 1, "1 where qpos_true is the simulation's state"),
        BoxField("com_goal", 2, "COM task goal as glided (support-centred, heading axes), m"),
        BoxField("hand_goal", 3, "hand task goal as glided: base axes from the base (guide) or world (goal), m"),
        BoxField("hand_goal_world", 3, "the hand goal in the world, m"),
        BoxField("hand", 3, "estimated hand position in the world, m"),
        BoxField("com", 3, "estimated centre of mass in the world, m"),
        BoxField("contacts", 9, "estimated wheel contact points in the world, 3 x (x, y, z), m"),
        BoxField("gains", len(GAIN_KEYS), f"effective gains after the mode's scaling, {', '.join(GAIN_KEYS)}"),
        BoxField("com_error", 2, "COM task error, m"),
        BoxField("hand_error", 3, "hand task error, m"),
        BoxField("posture_error", 1, "posture task error norm, rad"),
        BoxField("wheel_load", 3, "wheel normal forces the controller's model predicts, N"),
        BoxField("wheel_load_true", 3, "wheel normal forces in the simulation, N (NaN on a real bus)"),
        BoxField("support_scale", 1, "the support guard's weight of the top level's (COM's) reference, 0..1"),
        BoxField("drive_state", n, "CiA 402 state per drive (hw_bridge.cia402.State value)"),
        BoxField("drive_fault", n, "latched fault code per drive (0 none, -1 feedback lost, else EMCY code)"),
        BoxField("tau", n, "commanded torque per drive, N m"),
        BoxField("saturated", n, "1 where the torque is at the drive's limit"),
        BoxField("enable", n, "1 where the drive is commanded on"),
        BoxField("hand_force", 3, "estimated pull on the hand, world axes, N"),
        BoxField("grip_force", 3, "the simulated grip's force on the hand, N"),
        BoxField("grip_point", 3, "the grip handle's position, m (NaN when released)"),
    )


class Snapshot(shared_box.Snapshot):
    """One consistent copy of the status: each field by name, a float for size 1, else an array."""

    def gain(self, key: str) -> float:
        """An effective gain by the intent's key, e.g. "com.kp"."""
        return float(self.gains[GAIN_KEYS.index(key)])


class StatusBox(SharedBox):
    """The status's box (see SharedBox): created (create=True) by the loop's process, which unlinks it on
    close; the UI's process attaches."""

    snapshot = Snapshot

    def __init__(self, nq_true: int, name: str | None = None, create: bool = False, track: bool = True) -> None:
        super().__init__(status_fields(nq_true), name, create, track)
