"""The simulated world's side channel between the stand-in's process and the workstation's: what no bus carries.

A real robot is seen only through its buses; a simulated one also has ground truth to
show (the ghost, the true wheel loads) and a hand the operator's simulated grip pulls.
When the stand-in runs in its own process, two shared-memory boxes (hw_bridge.shared_box)
carry these, each with one writer:
- TruthBox, written by the stand-in after every period: the world's WorldTruth;
- PushBox, written by the workstation: the force on the hand, and the state the robot
  starts in (so that switching links keeps the robot where it was).
The workstation creates both (and unlinks them), the stand-in's process attaches.
"""

from __future__ import annotations

import numpy as np

from hw_bridge.shared_box import BoxField, SharedBox
from hw_bridge.sim_world import WorldTruth


def _state_fields(prefix: str, nq: int, nv: int) -> tuple[BoxField, ...]:
    return (
        BoxField(f"{prefix}time", 1, "simulation time, s"),
        BoxField(f"{prefix}qpos", nq, "MuJoCo qpos"),
        BoxField(f"{prefix}qvel", nv, "MuJoCo qvel"),
    )


class TruthBox(SharedBox):
    """The world's ground truth, for a scene of nq positions and nv velocities."""

    def __init__(self, nq: int, nv: int, name: str | None = None, create: bool = False, track: bool = True) -> None:
        fields = (
            *_state_fields("", nq, nv),
            BoxField("wheel_load", 3, "each wheel's normal force, N"),
            BoxField("hand_position", 3, "the hand site, world, m"),
            BoxField("hand_velocity", 3, "the hand site's velocity, world axes, m/s"),
            BoxField("wheel_slip", 3, "each wheel's slip along its rolling direction, m/s"),
            BoxField("biarticular_error", 1, "|q_thorax - q_hip|, rad"),
        )
        super().__init__(fields, name, create, track)

    def write(self, truth: WorldTruth) -> None:
        """Publish `truth` (the stand-in's side)."""
        view = self.view
        view("time")[0] = truth.time_s
        view("qpos")[:], view("qvel")[:] = truth.qpos, truth.qvel
        view("wheel_load")[:] = truth.wheel_load
        view("hand_position")[:], view("hand_velocity")[:] = truth.hand_position, truth.hand_velocity
        view("wheel_slip")[:], view("biarticular_error")[0] = truth.wheel_slip, truth.biarticular_error
        self.publish()

    def truth(self, timeout_s: float = 0.05) -> WorldTruth | None:
        """The latest truth, or None before the first (or without a consistent copy within timeout_s)."""
        s = self.read(timeout_s)
        if s is None:
            return None
        return WorldTruth(
            s.time, s.qpos, s.qvel, s.wheel_load, s.hand_position, s.hand_velocity, s.wheel_slip, s.biarticular_error
        )


class PushBox(SharedBox):
    """What the workstation does to the world: the hand force, and the state to start from (if has_start)."""

    def __init__(self, nq: int, nv: int, name: str | None = None, create: bool = False, track: bool = True) -> None:
        fields = (
            BoxField("hand_force", 3, "world force on the hand site, N"),
            BoxField("has_start", 1, "1 if the start state below is the robot's, 0: the scene's own start"),
            *_state_fields("start_", nq, nv),
        )
        super().__init__(fields, name, create, track)

    def set_start(self, truth: WorldTruth | None) -> None:
        """The state the stand-in starts in (None: the scene's start); before the stand-in attaches."""
        self.view("has_start")[0] = truth is not None
        if truth is not None:
            self.view("start_time")[0] = truth.time_s
            self.view("start_qpos")[:], self.view("start_qvel")[:] = truth.qpos, truth.qvel
        self.publish()

    def start(self) -> WorldTruth | None:
        """The start state the workstation set, or None."""
        s = self.read()
        if s is None or not s.has_start:
            return None
        nothing = np.zeros(3)  # only the state is carried over
        return WorldTruth(s.start_time, s.start_qpos, s.start_qvel, nothing, nothing, nothing, nothing, 0.0)

    def set_hand_force(self, force: np.ndarray) -> None:
        """The force (3,) N on the hand from now on."""
        self.view("hand_force")[:] = force
        self.publish()

    def hand_force(self) -> np.ndarray | None:
        """The force on the hand, or None if no consistent copy came within the read's timeout."""
        s = self.read(0.0)
        return None if s is None else s.hand_force
