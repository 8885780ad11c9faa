"""Led by the hand: the base's velocity goal is the admittance times the operator's horizontal pull, held
within reach of the base's velocity.

Rolling with the pull alone, the robot stalls where the floor's slope changes under it (a 60 N pull does not
get it past the ramp's foot), so the base level damps its translation toward this goal. The damping asks an
acceleration of damping x (goal - velocity); the goal is kept within LeadSettings.max_accel / damping of the
base's velocity, so the lead never asks more than max_accel of the base, and its speed is at most max_speed
(above the fastest lead), so a velocity estimate that runs away (the wheels off the ground) does not drag it
along. A base that accelerates at a shifts the centre of pressure by a h / g (h: the COM's height, about
0.64 m); the wheels' triangle leaves 0.12 m from its middle to an edge, so at about 1.8 m/s^2 a wheel lifts.
Unbounded, a 60 N push asks for 1.2 m/s, and when it ends the damping (2/s) stops the base at 2.4 m/s^2. A
pull above LeadSettings.force also counts as leading: it releases a parked base
(control_core.modifiers.parking).

A hard pull turns the base: the base level holds its heading (control_core.modes) against the pull's moment (the
hand is ahead of the base and to its right), but held against a hard pull across the body the wheels take
that moment and the arm its twist. A 60 N pull sideways on the hand then flings the arm onto its stops and
tips the robot; let through, it turns the robot and the robot comes to rest upright. So the
heading yields a fraction of what turns it (control_core.tasks.BaseTask.relax_heading): none up to
heading_yield_force[0] of horizontal pull, all of it from heading_yield_force[1], linearly between, so the
torque does not jump as the pull grows. A lead pulls that hard too where the base lags its hand (the grid's
leads peak at 42-118 N, starting, stopping and at the ramp's foot), and its heading then gives way as well:
over the envelope's leads that unloads the wheels less on slope8 and more on slope12 at 0.6 m/s
(docs/design.md).
"""

from __future__ import annotations

import math

import numpy as np

from control_core.tuning import LeadSettings


class LeadAdmittance:
    """The base's velocity goal (3,) m/s, m/s, rad/s from the estimated pull on the hand."""

    def __init__(self, settings: LeadSettings) -> None:
        self.settings = settings

    def update(self, force: np.ndarray, velocity: tuple[float, float], damping: float) -> tuple[np.ndarray, bool]:
        """(velocity goal (3,), pulled: the horizontal pull is above the lead force) for the pull force (3,) N, the
        base's horizontal velocity (m/s) and the base level's damping (1/s)."""
        s = self.settings
        fx, fy, _ = force.tolist()
        vx, vy = velocity
        dx, dy = s.admittance * fx - vx, s.admittance * fy - vy
        reach = s.max_accel / damping if damping > 0.0 else math.inf
        gap = math.hypot(dx, dy)
        if gap > reach:
            dx, dy = dx * (reach / gap), dy * (reach / gap)
        gx, gy = vx + dx, vy + dy
        speed = math.hypot(gx, gy)
        if speed > s.max_speed:  # an estimate that runs away (wheels off the ground) does not take the goal along
            gx, gy = gx * (s.max_speed / speed), gy * (s.max_speed / speed)
        return np.array([gx, gy, 0.0]), math.hypot(fx, fy) > s.force

    def heading_yield(self, force: np.ndarray) -> float:
        """The fraction (0: held, 1: free) of what turns the base that its heading lets through, for the pull force
        (3,) N."""
        low, high = self.settings.heading_yield_force
        fx, fy, _ = force.tolist()
        return min(1.0, max(0.0, (math.hypot(fx, fy) - low) / (high - low)))
