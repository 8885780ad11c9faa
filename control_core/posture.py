"""The posture self-motion controller (paper eqs. 30-44, sign of eq. 41 corrected).

In posture coordinates x_p, the part the higher tasks leave free is the range
of phi*_{p|t} = J*_{3|2,1} phi* J*_{3|2,1}^T; Phi = phi*_{p|t} phi*_{p|t}^+ is
its orthogonal projector. With X = -kp e - kv xdot_p and E = Phi X, the
commanded closed loop xddot_p = Phi v with

    v = (1/kv) (K_E E - kp xdot_p + Phi_dot X)

gives V = 1/2 E^T E the derivative
    Vdot = E^T Edot = E^T (Phi_dot X + Phi Xdot) = -E^T K_E E + E^T (I - Phi) Phi_dot X
and the last term vanishes because E^T = X^T Phi and Phi (I - Phi) = 0. So
Vdot = -E^T K_E E <= 0 for any time-varying projection. The extracted eq. (41)
has "- Phi_dot X", which leaves Vdot = 2 E^T Phi_dot X - E^T K_E E: no guarantee.

What the controller runs it on (control_core/_hierarchy.cpp): Phi spans only the directions the posture
level inverts exactly. Its damped inverse delivers a fraction (s / t s_max)^2 of what is asked in a
direction below its threshold, so with such a direction in Phi the level reaches something else than
Phi v and the argument fails; a direction enters Phi at PHI_ENTER times the threshold and leaves below it
(control_core.linalg), so an eigenvalue at the threshold does not switch Phi tick by tick. Phi_dot is
the backward difference of the last two ticks' Phi (none across a change of its rank).

The naive alternative (eq. 29) commands xddot_p = Phi X and ignores how Phi
turns; it is kept selectable (PostureMode.NAIVE: the posture task's own PD
reference, Task.reference) for the comparison the paper makes.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from control_core.errors import ConfigError
from control_core.kernels import kernels


class PostureMode(enum.Enum):
    """The posture level's law: SELF_MOTION (the Lyapunov-stable law of eqs. 30-44) or NAIVE (eq. 29, xddot_p = Phi X,
    for the paper's comparison)."""

    SELF_MOTION = "self_motion"
    NAIVE = "naive"


@dataclass(frozen=True)
class PostureGains:
    """kp (1/s^2), kv (1/s, > 0: the law divides by it), ke (1/s, the rate K_E = ke I of E's decay)."""

    kp: float
    kv: float
    ke: float

    def __post_init__(self) -> None:
        for name, value, low in (("kp", self.kp, 0.0), ("kv", self.kv, 1e-3), ("ke", self.ke, 0.0)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and low <= value <= 1e4):
                raise ConfigError(f"posture gain {name}", value, f"a finite number in [{low:g}, 1e4]")


def self_motion_acceleration(
    phi: np.ndarray, phi_dot: np.ndarray, error: np.ndarray, xdot: np.ndarray, gains: PostureGains
) -> np.ndarray:
    """v (dim,) of the self-motion law; the closed loop is xddot = Phi v.

    Compiled (control_core/_hierarchy.cpp), where the controller's posture level runs the same law
    on the projector it has just computed."""
    out = np.empty(len(error))
    kernels().self_motion(phi, phi_dot, error, xdot, gains.kp, gains.kv, gains.ke, out)
    return out
