"""The bridge-less backend: the control loop talks to SimWorld in-process, no CAN.

It passes exactly the bus-level quantities a CAN master would (BusFeedback,
DriveCommand), so swapping it for the CAN bridge changes nothing in
control_core. write() plays the SYNC: it applies the cycle's commands and
advances the physics one control period; read() returns the feedback sampled
after that step.
"""

from __future__ import annotations

from control_core.backend import Backend, BusFeedback, DriveCommand
from hw_bridge.sim_world import SimWorld


class DirectBackend(Backend):
    """The Backend on a SimWorld in-process: write() steps the physics one control period, read() gives its feedback."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self._feedback = world.feedback()

    def read(self) -> BusFeedback:
        """The feedback sampled after the last write()'s step (at construction, before any)."""
        return self._feedback

    def write(self, command: DriveCommand) -> None:
        """Apply the enables and torques, step the physics one control period and sample the feedback."""
        self.world.set_enabled(command.enable)
        self.world.step(command.torque)
        self._feedback = self.world.feedback()
