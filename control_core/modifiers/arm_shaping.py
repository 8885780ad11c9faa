"""Arm shaping: after enabling, the arm is shaped to the nominal posture first, and the hand task joins once
the posture is within ShapingSettings.posture_shaped (rad, norm) of it, or after max_s.

A limp arm hangs nearly straight, and a hand task engaged from there reaches with the shoulder and waist
instead of bending the elbow: the arm stays straight against its elbow limit, far from nominal, and the
posture, the lowest level, cannot bend it out. On a slope the COM task leans the torso, so "shaped" is also a
posture that has come to rest (below posture_at_rest, rad/s) at_rest_after_s after its goal reached the
nominal.
"""

from __future__ import annotations

import math

import numpy as np

from control_core.tuning import ShapingSettings


class ArmShaping:
    """Whether the arm is being shaped, tick by tick; a new enable starts it again (restart)."""

    def __init__(self, settings: ShapingSettings, dt: float) -> None:
        self.settings, self.dt = settings, dt
        self.shaping = True  # the arm is being shaped (no hand task yet)
        self.shaping_s = 0.0  # time spent shaping
        self.near = False  # at the last update: the posture within posture_shaped of the nominal
        self._glided_s = 0.0  # how long the posture goal has been at the nominal

    def restart(self) -> None:
        """Shape the arm again at the next enable."""
        self.shaping, self.shaping_s = True, 0.0

    def update(self, error: np.ndarray, rate: np.ndarray, goal_at_nominal: bool) -> bool:
        """One tick while shaping: error (9,) rad and rate (9,) rad/s of the posture from its nominal;
        goal_at_nominal: the posture goal has reached it. True when the shaping ends at this tick."""
        s = self.settings
        self.shaping_s += self.dt
        self._glided_s = self._glided_s + self.dt if goal_at_nominal else 0.0
        self.near = math.sqrt(error @ error) < s.posture_shaped
        shaped = self._glided_s > 0 and (
            self.near or (self._glided_s >= s.at_rest_after_s and math.sqrt(rate @ rate) < s.posture_at_rest)
        )
        if shaped or self.shaping_s >= s.max_s:
            self.shaping = False
            return True
        return False
