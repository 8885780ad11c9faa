"""The terrain's tilt rate for the COM task's damping (ComTask.tilt_rate), faded out over a lightly loaded wheel.

The IMU's roll and pitch rate runs through control_core.tilt_rate's pair of low passes (TiltSettings.cutoff_hz,
slow and fast). Led by the hand the rate follows the end of a slope change (the smaller of the two: the fast
one follows where the slope ends, the slow one keeps the wheels' roller ripple out); in goal mode the slow one
alone, since there the fast one disturbs the COM where the front wheel's pitch change ends going up. The rate
fades out as the smallest predicted wheel load falls from load_n[1] to load_n[0]: over a lifting wheel the
base tilts because it is tipping, and fed back, that tilt would drive the wheel further up. Where the support
guard holds the references back, the tilt term is held back as much.
"""

from __future__ import annotations

import numpy as np

from control_core.tilt_rate import TiltRate
from control_core.tuning import TiltSettings


class TiltCompensation:
    """The COM task's tilt rate (2,) rad/s, base axes, a tick."""

    def __init__(self, settings: TiltSettings, dt: float) -> None:
        self._rate = TiltRate(dt, *settings.cutoff_hz)
        self._low, self._high = settings.load_n

    def update(
        self, gyro_xy: np.ndarray, led_by_hand: bool, least_wheel_load: float, support_scale: float
    ) -> np.ndarray:
        """The rate after one more gyro reading (2,) rad/s. led_by_hand: follow the end of a slope change;
        least_wheel_load (N) and support_scale (0..1): the support guard's of the last tick."""
        tilt = self._rate.update(gyro_xy, follow_ends=led_by_hand)
        low, high = self._low, self._high
        fade = min(1.0, max(0.0, (least_wheel_load - low) / (high - low)))
        return (fade * support_scale) * tilt
