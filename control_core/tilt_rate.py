"""The terrain's tilt rate from the IMU gyro, for the COM task's damping (ComTask.tilt_rate).

Where the floor's slope changes under the wheels, the base rolls or pitches at a rate the
contact model holds at zero. The gyro reads it, and also the base's rocking on its omni
wheels' rollers (7-16 Hz at walking speed), which is not the terrain's. One low pass cannot
tell them apart without lag: at 1 Hz it leaves the rocking out, but lags the end of a slope
change by ~0.2 s (at the ramp's foot, led down at 0.7 m/s, it still read 0.15 rad/s after the
base had levelled, and the damping drove the COM 10 mm ahead of the support); at 10 Hz it
follows the end, but passes the rocking into the torques (three times the torque chatter, and
through the CAN bridge's one-cycle delay a run in which both rear wheels lifted). (A second-order
Butterworth at 3-5 Hz, less lag for as much attenuation, did worse than either: its phase lag
falls in the balance loop's band, and a wheel lifted at 0.35 m/s.)

So two first-order low passes run side by side, and per axis the rate is the one of smaller
magnitude, zero where they disagree in sign (a "minmod"): through a steady slope change the
two agree; where it ends, the fast one drops and is taken; rocking around a steady rate only
ever lowers it (its mean too: 0.2 rad/s with 0.1 rad/s of 10 Hz rocking reads 0.17 on
average), and around zero no more of it passes than through the slow one, and none where the
two disagree in sign. control_core/controller.toml's [tilt] gives the core's cutoffs (1 and 20 Hz), and
control_core.modifiers.tilt why it asks for the pair led by the hand only.
"""

from __future__ import annotations

import numpy as np

from control_core.errors import ConfigError
from control_core.low_pass import low_pass_weight


class TiltRate:
    """Roll and pitch rate (2,) rad/s, base axes, from the gyro's first two components."""

    def __init__(self, dt: float, slow_hz: float, fast_hz: float) -> None:
        self._slow_weight = low_pass_weight(slow_hz, dt, "tilt rate slow_hz")
        self._fast_weight = low_pass_weight(fast_hz, dt, "tilt rate fast_hz")
        if not slow_hz < fast_hz:
            raise ConfigError("tilt rate slow_hz", slow_hz, f"below fast_hz = {fast_hz:g} Hz")
        # In floats: at two entries numpy's calls cost more than the arithmetic (1 kHz path).
        self._slow = (0.0, 0.0)
        self._fast = (0.0, 0.0)

    def update(self, gyro_xy: np.ndarray, follow_ends: bool = True) -> np.ndarray:
        """The rate (2,) rad/s after one more gyro reading (2,) rad/s; a new array.

        follow_ends: False gives the slow low pass alone (both keep running, so either can be
        asked for at the next tick)."""
        g0, g1 = gyro_xy.tolist()
        (s0, s1), (f0, f1), ws, wf = self._slow, self._fast, self._slow_weight, self._fast_weight
        s0, s1 = s0 + ws * (g0 - s0), s1 + ws * (g1 - s1)
        f0, f1 = f0 + wf * (g0 - f0), f1 + wf * (g1 - f1)
        self._slow, self._fast = (s0, s1), (f0, f1)
        if not follow_ends:
            return np.array((s0, s1))
        return np.array((_minmod(s0, f0), _minmod(s1, f1)))


def _minmod(a: float, b: float) -> float:
    """The one of a, b smaller in magnitude; zero where their signs differ."""
    if a * b <= 0.0:
        return 0.0
    return a if abs(a) < abs(b) else b
