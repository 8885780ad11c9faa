"""The support guard: every wheel stays pressed on the ground.

The model's wheel contacts are bilateral, so the law can ask the floor to pull a wheel down (hundreds of
newtons on the front wheel when the COM goal jumps on a slope), and the real robot would tip. The guard
takes the largest weight of the references that keeps every predicted normal force above min_normal_force.
With max_load_swing set (N), the references may not take more than that off a wheel's load under the hold
torque either: the omni wheels' rollers swing the rear wheels' loads by up to +-150-200 N at walking speed,
so a reference that unloads a wheel by as much lifts it though the model still predicts a load.
"""

from __future__ import annotations

import math

import numpy as np

from control_core.constraints import ConstrainedDynamics
from control_core.limits import Limit


class SupportGuard(Limit):
    """min_normal_force (N); max_load_swing (N) or None, set by the core each tick; least_wheel_load (N): the
    smallest wheel load the model predicts under the last tick's blended torque (-inf for a non-finite one)."""

    def __init__(self, min_normal_force: float) -> None:
        self.min_normal_force = min_normal_force
        self.max_load_swing: float | None = None
        self.least_wheel_load = math.inf

    def reset(self) -> None:
        """Forget the last tick's least load."""
        self.least_wheel_load = math.inf

    def scale(self, cons: ConstrainedDynamics, cols: np.ndarray) -> float:
        """The weight that keeps every wheel loaded, from the model's normal forces under the three columns."""
        return self.weight(cons.normal_forces(cols).tolist())

    def weight(self, forces: list[list[float]]) -> float:
        """forces: per wheel, its predicted normal force (N) under the full torque, the hold torque and the hold
        without the external force. The largest weight in [0, 1]; sets least_wheel_load."""
        scale, least = 1.0, math.inf
        f_min, swing = self.min_normal_force, self.max_load_swing
        for ff, fh, _ in forces:
            floor = f_min if swing is None else max(f_min, fh - swing)
            if ff < floor and fh > ff:
                scale = min(scale, max(0.0, (fh - floor) / (fh - ff)))
        for ff, fh, _ in forces:
            least = min(least, fh + scale * (ff - fh))
        # Python's min passes NaN over; a non-finite prediction is no load at all (the tilt term fades out).
        self.least_wheel_load = least if math.isfinite(sum(forces[0] + forces[1] + forces[2])) else -math.inf
        return scale
