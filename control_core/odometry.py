"""The base's planar velocity from the three omni wheels and the gyro, robust to a wheel off the ground.

With the contacts of control_core.constraints, the base moves in its plane:
(vx, vy) in base axes and the yaw rate wz, and the wheel speeds are
qdot_w = B (vx, vy, wz) (B (3, 3), constant: the inverse of the wheel-to-twist
rows of UNbar_c). The gyro measures wz, so the three wheels over-determine
(vx, vy) by one: a least-squares fit leaves a residual wherever the wheels
disagree with each other and the gyro.

Why: a wheel that lifts (at the ramp's foot the rear wheels hop across the
kink) spins freely under its drive's torque, several times faster than its
neighbours. Taken as rolling, its speed reads as a base velocity several times
the real one, and the COM task's damping answers that with the torques that
spin it further. When the fit's
residual exceeds `residual_threshold`, each wheel is left out in turn (the two
others and the gyro give (vx, vy) exactly) and the estimate closest to the
last one is kept: one redundant equation can tell that a wheel slips but not
which, and a free wheel changes its speed far faster than the base can.
"""

from __future__ import annotations

import math

import numpy as np

from control_core.errors import ConfigError

# Wheel-speed residual (rad/s) beyond which a wheel counts as slipping. A wheel that slips by s
# leaves a residual of about s / 3 on each wheel (three wheels, one redundancy): 1 rad/s flags a
# slip of ~0.3 m/s at the 0.1 m radius. Lower is not better: at 0.3 rad/s slope-guide at 0.5 m/s
# and slope-goal at 0.45 m/s tipped (the estimate, chosen by its nearness to the last one, can
# hold on to a wrong branch when it is asked to choose often); at 1 rad/s both run through.
SLIP_RESIDUAL = 1.0


class WheelOdometry:
    """Wheel speeds consistent with the rolling contacts and the gyro's yaw rate."""

    def __init__(self, twist_to_wheels: np.ndarray, residual_threshold: float = SLIP_RESIDUAL) -> None:
        """twist_to_wheels: B (3, 3), wheel speeds (rad/s) from (vx, vy) m/s and wz rad/s."""
        b = np.asarray(twist_to_wheels, dtype=float)
        if b.shape != (3, 3) or not np.all(np.isfinite(b)):
            raise ConfigError("twist_to_wheels", b.shape, "a finite (3, 3) matrix")
        if not (math.isfinite(residual_threshold) and residual_threshold > 0):
            raise ConfigError("slip residual_threshold", residual_threshold, "a wheel speed > 0 rad/s")
        self._b = b.tolist()
        self._fit = np.linalg.pinv(b[:, :2]).tolist()  # (2, 3): least squares over three wheels
        # (vx, vy) from the two wheels other than i: the inverse of their (2, 2) rows.
        self._pairs = [(j, k, np.linalg.inv(b[[j, k], :2]).tolist()) for j, k in ((1, 2), (0, 2), (0, 1))]
        self.threshold = residual_threshold
        self.velocity = (0.0, 0.0)  # (vx, vy) m/s, base axes, the last estimate
        self.slipping: int | None = None  # the wheel left out of the last estimate

    def reset(self) -> None:
        """Forget the last estimate (the base was braked)."""
        self.velocity, self.slipping = (0.0, 0.0), None

    def wheel_speeds(self, measured: np.ndarray, yaw_rate: float) -> tuple[float, float, float]:
        """The wheel speeds (rad/s) of the estimated base motion, from the measured ones (3,) and the gyro's wz."""
        # Written out for three wheels: this runs every tick, and generators cost more than the arithmetic.
        (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = self._b
        q0, q1, q2 = measured.tolist()
        y = (q0 - b02 * yaw_rate, q1 - b12 * yaw_rate, q2 - b22 * yaw_rate)
        (f00, f01, f02), (f10, f11, f12) = self._fit
        vx, vy = f00 * y[0] + f01 * y[1] + f02 * y[2], f10 * y[0] + f11 * y[1] + f12 * y[2]
        residual = max(
            abs(y[0] - b00 * vx - b01 * vy), abs(y[1] - b10 * vx - b11 * vy), abs(y[2] - b20 * vx - b21 * vy)
        )
        self.slipping = None
        if residual > self.threshold:
            lx, ly = self.velocity
            best = math.inf
            for i, (j, k, ((a, c), (d, e))) in enumerate(self._pairs):
                cx, cy = a * y[j] + c * y[k], d * y[j] + e * y[k]
                distance = (cx - lx) ** 2 + (cy - ly) ** 2
                if distance < best:
                    best, vx, vy, self.slipping = distance, cx, cy, i
        if math.isfinite(vx + vy):  # never keep a NaN as the reference of the next choice
            self.velocity = (vx, vy)
        return (
            b00 * vx + b01 * vy + b02 * yaw_rate,
            b10 * vx + b11 * vy + b12 * yaw_rate,
            b20 * vx + b21 * vy + b22 * yaw_rate,
        )
