"""Parking: a base that stood still (below ParkingSettings.speed for after_s) is held where it is by a weak
spring (kp), so a small model error cannot creep it away (on the ramp, gravity along the slope); moving
again (above unpark_speed), a hand led away from its goal (unpark_hand_error), a pull (the lead force) or
the base's law going off releases it.
"""

from __future__ import annotations

import math

import numpy as np

from control_core.tuning import ParkingSettings


class Parking:
    """Whether the base is parked, tick by tick."""

    def __init__(self, settings: ParkingSettings, dt: float) -> None:
        self.settings, self.dt = settings, dt
        self.parked = False
        self._still_s = 0.0

    def update(self, speed: float, hand_error: np.ndarray, pulled: bool, engaged: bool) -> bool:
        """One tick. speed: the base's horizontal speed, m/s; hand_error (3,) m: the hand task's of the last
        tick; pulled: the operator pulls harder than the lead force; engaged: the whole-body law drives an
        enabled base. True when the base parks at this tick (the core holds it where it is)."""
        s = self.settings
        self._still_s = self._still_s + self.dt if speed < s.speed else 0.0
        led = math.sqrt(hand_error.dot(hand_error)) > s.unpark_hand_error or pulled
        if self.parked and (speed > s.unpark_speed or led or not engaged):
            self.parked = False
        elif not self.parked and engaged and self._still_s >= s.after_s and not led:
            self.parked = True
            return True
        return False
