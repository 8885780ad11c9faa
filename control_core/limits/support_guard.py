"""The support guard: every wheel stays pressed on the ground, the higher levels kept first (led by the hand).

The model's wheel contacts are bilateral, so the law can ask the floor to pull a wheel down (hundreds of
newtons on the front wheel when the COM goal jumps on a slope), and the real robot would tip. The guard
keeps every predicted normal force above min_normal_force; with max_load_swing set (N), the references may
not take more than that off a wheel's load under the hold torque either: the omni wheels' rollers swing the
rear wheels' loads by up to +-150-200 N at walking speed, so a reference that unloads a wheel by as much
lifts it though the model still predicts a load.

Where the full law would break the floor, the guard goes down the levels (control_core.limits): each level
keeps the largest weight of its share that the wheels' loads, under the hold and the levels above at their
weights, allow. So the COM (the top level) keeps its correction as long as the floor allows it, and the
hand, the base and the posture give way first. Scaling all references by one weight instead holds the COM's
correction back as much as the base's acceleration: led over a 12 degree ramp's foot at 0.6 m/s from
1.8 m, or 15 degrees off its fall line, the COM then drifts off the support until the robot tips.

In goal mode (by_level False) the guard gives every level one weight: there the levels below the hand, the
heading and the posture, are what drive the base after a world goal, and cut first they leave the heading
unheld whenever the COM takes the wheels' whole margin.
"""

from __future__ import annotations

import math

import numpy as np

from control_core.constraints import ConstrainedDynamics
from control_core.limits import Limit
from control_core.tuning import SupportSettings


class SupportGuard(Limit):
    """settings: [support]; max_load_swing (N) or None and by_level, this tick's (update); least_wheel_load (N):
    the smallest wheel load the model predicts under the last tick's weighted torque (-inf for a non-finite one)."""

    def __init__(self, settings: SupportSettings) -> None:
        self.settings = settings
        self.min_normal_force = settings.min_normal_force
        self.max_load_swing: float | None = None
        self.by_level = True  # False: one weight for every level's share
        self.least_wheel_load = math.inf

    def update(self, led_by_hand: bool, by_level: bool, com_error: np.ndarray) -> None:
        """This tick's mode: led by the hand, the references take at most lead_load_swing off a wheel's hold
        load, and lead_swing_per_m more per metre the COM error (2,) m (the last tick's) is beyond
        lead_swing_free_m; else no swing limit. by_level: the mode's guard_by_level."""
        s = self.settings
        self.by_level = by_level
        self.max_load_swing = None
        if led_by_hand:
            off = math.sqrt(com_error.dot(com_error)) - s.lead_swing_free_m
            self.max_load_swing = s.lead_load_swing + s.lead_swing_per_m * max(0.0, off)

    def reset(self) -> None:
        """Forget the last tick's least load."""
        self.least_wheel_load = math.inf

    def weigh(self, cons: ConstrainedDynamics, cols: np.ndarray, shares: np.ndarray, weights: list[float]) -> None:
        """Lower the weights so that every wheel keeps its floor (the module says how)."""
        forces = cons.normal_forces(cols).tolist()  # per wheel: under the full torque, the hold, the hold w/o f
        hold = [fh for _, fh, _ in forces]
        floors = self.floors(hold)
        # In floats, one pass: the 1 kHz path's common case is a law that keeps every floor.
        least, shared = math.inf, 1.0  # shared: the one weight every level's share could take
        for (ff, fh, _), floor in zip(forces, floors, strict=True):
            if ff < floor and fh > ff:
                shared = min(shared, max(0.0, (fh - floor) / (fh - ff)))
            least = min(least, fh + 1.0 * (ff - fh))  # the load at weight 1, in the weighted loads' arithmetic
        # Python's min passes NaN over; a non-finite prediction is no load at all (the tilt term fades out).
        if not math.isfinite(sum(forces[0] + forces[1] + forces[2])):
            self.least_wheel_load = -math.inf
            return
        if shared < 1.0 and not self.by_level:
            weights[:] = [min(w, shared) for w in weights]
            least = min(fh + shared * (ff - fh) for ff, fh, _ in forces)
        elif shared < 1.0:
            # Each share's effect on the loads: normal_forces is affine (f = base - k tau), so -k share_k is
            # what the share adds at weight 1.
            loads = cons.normal_forces(np.column_stack((np.zeros(len(shares)), shares)))
            effects = (loads[:, 1:] - loads[:, :1]).T.tolist()  # per level: per wheel, N
            least = min(self.lexicographic(hold, floors, effects, weights))
        self.least_wheel_load = least

    def floors(self, hold: list[float]) -> list[float]:
        """Per wheel, the least load (N) the references may leave it: the floor, or with max_load_swing its
        hold load less the swing, whichever is higher."""
        f_min, swing = self.min_normal_force, self.max_load_swing
        return [f_min if swing is None else max(f_min, fh - swing) for fh in hold]

    @staticmethod
    def lexicographic(
        hold: list[float], floors: list[float], effects: list[list[float]], weights: list[float]
    ) -> list[float]:
        """Lower the weights in place, top level first, and return the loads (N) under them. hold: per wheel
        its load under the hold torque; floors: per wheel its least load; effects: per level, per wheel, the
        load its share adds at weight 1. A share that unloads a wheel already at its floor gets weight 0."""
        loads = list(hold)
        for k, effect in enumerate(effects):
            w = weights[k]
            for load, floor, e in zip(loads, floors, effect, strict=True):
                if e < 0.0 and w > 0.0:
                    w = 0.0 if load <= floor else min(w, (load - floor) / -e)
            weights[k] = w
            loads = [load + w * e for load, e in zip(loads, effect, strict=True)]
        return loads
