"""The torque pipeline: the law's torque on its way to the drives, stage by stage, each tick.

1. fault timer: a law that gives no finite torque for TorqueSettings.fault_hold_s disables every drive (until
   then the controller holds its last torque, as for a malformed feedback cycle);
2. enable mask: a disabled drive gets zero torque (its brake and dynamic braking hold it);
3. traction: a wheel the odometry finds slipping (control_core.odometry: lifted, it spins freely under the
   law's torque) is instead damped toward the speed of the estimated base motion (traction_damping) until
   traction_hold_s after its slip was last found, so it lands rolling, not spinning (a wheel spinning at
   metres per second of slip kicks the base when it lands);
4. enable ramp: after enabling, the upper body's torque ramps in over ramp_s;
5. crossfade: after a change of law (hand or posture mode, the force feed-forward switched), the torque
   blends from the last one sent over crossfade_s: the new law's torque differs even at zero error (other
   projections).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from control_core.controller import ControlOutput
from control_core.tuning import TorqueSettings
from models.joints import BASE, N_ACTUATED, UPPER_BODY


class WheelSlip(NamedTuple):
    """The wheels as the odometry sees them: velocity (12,) rad/s, the encoders' (actuated order); rolling (12,)
    rad/s, the estimated actuated rates (the wheels' at what the estimated base motion turns them); slipping:
    the wheel found slipping this tick, or None."""

    velocity: np.ndarray
    rolling: np.ndarray
    slipping: int | None


class TorquePipeline:
    """From the law's output to the commanded torque (12,) N m; dt: the tick, s; torque_limits (12,) N m."""

    def __init__(self, settings: TorqueSettings, dt: float, torque_limits: np.ndarray) -> None:
        self.settings, self.dt = settings, dt
        self._wheel_limits = torque_limits[BASE]
        self.ramp = 0.0  # 0..1, the upper body's torque ramp
        self.last_tau = np.zeros(N_ACTUATED)
        self._invalid_s = 0.0
        self._fade_from = np.zeros(N_ACTUATED)
        self._fade_left = 0.0
        self._traction_s = np.zeros(3)  # per wheel: how long its traction damping still holds

    def advance_ramp(self, active: bool) -> None:
        """The ramp's step at the start of a tick: up while the whole-body law runs, back to zero when it stops."""
        self.ramp = min(self.ramp + self.dt / self.settings.ramp_s, 1.0) if active else 0.0

    @property
    def ramped(self) -> bool:
        """The upper body's torque ramp is complete."""
        return self.ramp >= 1.0

    def start_crossfade(self) -> None:
        """Blend from the last torque sent, over crossfade_s."""
        self._fade_from = self.last_tau.copy()
        self._fade_left = self.settings.crossfade_s

    def run(self, out: ControlOutput, enable: np.ndarray, wheels: WheelSlip | None) -> np.ndarray:
        """The commanded torque (12,) for the law's output; enable (12,) bool is cleared in place by the fault
        timer. wheels: None for a malformed cycle (which holds the last torque, traction's included)."""
        self._invalid_s = 0.0 if out.valid else self._invalid_s + self.dt
        if self._invalid_s >= self.settings.fault_hold_s:
            enable[:] = False
        tau = np.where(enable, out.tau, 0.0)
        if wheels is not None:
            self._traction(wheels, tau, enable)
        if self.ramp < 1.0:
            tau[UPPER_BODY] *= self.ramp
        if self._fade_left > 0:
            weight = self._fade_left / self.settings.crossfade_s
            tau = np.where(enable, weight * self._fade_from + (1.0 - weight) * tau, 0.0)
            self._fade_left -= self.dt
        self.last_tau = tau
        return tau

    def _traction(self, wheels: WheelSlip, tau: np.ndarray, enable: np.ndarray) -> None:
        """Damp a slipping wheel toward the estimated base motion's speed, in place."""
        if wheels.slipping is not None:
            self._traction_s[wheels.slipping] = self.settings.traction_hold_s
        if np.count_nonzero(self._traction_s):
            held = (self._traction_s > 0) & enable[BASE]
            damping = -self.settings.traction_damping * (wheels.velocity[BASE] - wheels.rolling[BASE])
            limit = self._wheel_limits
            tau[BASE] = np.where(held, np.clip(damping, -limit, limit), tau[BASE])
            self._traction_s = np.maximum(self._traction_s - self.dt, 0.0)
