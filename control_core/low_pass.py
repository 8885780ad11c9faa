"""The weight of a first-order low pass run once a period: y += weight (x - y).

One definition for the 1 kHz path's filters (control_core.hand_force, control_core.tilt_rate):
the discrete pole exp(-2 pi f dt) of a cutoff f, validated below the Nyquist frequency.
"""

from __future__ import annotations

import math

from control_core.errors import ConfigError


def low_pass_weight(cutoff_hz: float, dt: float, what: str) -> float:
    """The weight (0, 1) for cutoff_hz (Hz) at period dt (s); ConfigError naming `what` outside (0, 0.5 / dt)."""
    if not (math.isfinite(cutoff_hz) and 0.0 < cutoff_hz < 0.5 / dt):
        raise ConfigError(what, cutoff_hz, f"a frequency in (0, {0.5 / dt:g}) Hz")
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)
