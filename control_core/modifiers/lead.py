"""Led by the hand: the base's velocity goal is the admittance times the operator's horizontal pull.

Rolling with the pull alone, the robot stalls where the floor's slope changes under it (a 60 N pull does not
get it past the ramp's foot), so the base level damps its translation toward this goal. A pull above
LeadSettings.force also counts as leading: it releases a parked base (control_core.modifiers.parking).
"""

from __future__ import annotations

import math

import numpy as np

from control_core.tuning import LeadSettings


class LeadAdmittance:
    """The base's velocity goal (3,) m/s, m/s, rad/s from the estimated pull on the hand."""

    def __init__(self, settings: LeadSettings) -> None:
        self.settings = settings

    def update(self, force: np.ndarray) -> tuple[np.ndarray, bool]:
        """(velocity goal (3,), pulled: the horizontal pull is above the lead force) for the pull force (3,) N."""
        fx, fy, _ = force.tolist()
        admittance = self.settings.admittance
        return np.array([admittance * fx, admittance * fy, 0.0]), math.hypot(fx, fy) > self.settings.force
