"""The operator's force on the hand, estimated from what the drives did and how the robot moved.

In the actuated coordinates (control_core.constraints) the constrained dynamics
with a force F (3,) N at the hand point read
  M_r qddot_act + G^T (b + g) = tau + J*_h^T F,  J*_h = J_hand G (3, 12).
Over one period, with the torque the drives report having applied, the residual
  r = M_r (qdot_act,k - qdot_act,k-1) / dt + G^T (b + g) - tau_applied
is what forces outside the model did. Read as a force at the hand, the one
place an operator touches the robot, through the dynamically consistent
inverse: F = Lambda*_h J*_h phi* r, Lambda*_h = (J*_h phi* J*_h^T)^-1. It is
low-passed (first order, cutoff_hz) because the residual also carries what a
hand force does not explain (roller bumps, drive friction) and the
differentiated encoder rates, and clipped at max_force.

Why: an operator leading the robot pulls with tens of newtons at about 1 m
height. The whole-body model does not know the pull, so the COM task met it
as an unexplained disturbance: ~4 mm of COM error at constant speed and
spikes where the pull changed (the ramp's foot). With the estimate in the
model, the levels predict the pull's effect and compensate it (the
controller: the base level still lets it move the robot).
"""

from __future__ import annotations

import math

import numpy as np

from control_core._constraints import residual_force
from control_core.constraints import ConstrainedDynamics
from control_core.errors import ConfigError
from control_core.low_pass import low_pass_weight


class HandForceObserver:
    """F (3,) N, world axes, at the model's hand point; call update() once a tick after the constraints."""

    def __init__(self, constraints: ConstrainedDynamics, dt: float, cutoff_hz: float = 5.0, max_force: float = 150.0):
        if not (math.isfinite(max_force) and max_force > 0.0):
            raise ConfigError("hand force max_force", max_force, "a force > 0 N")
        self.cons = constraints
        self.dt = dt
        self.max_force = max_force
        self._weight = low_pass_weight(cutoff_hz, dt, "hand force cutoff_hz")
        self.force = np.zeros(3)
        self._raw = np.zeros(3)  # the unfiltered estimate of the last period
        self._previous: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        """Forget the estimate and the last period (after the law was off, or the wheels were braked)."""
        self.force = np.zeros(3)
        self._previous = None

    def update(self, qdot_act: np.ndarray, tau_applied: np.ndarray) -> np.ndarray:
        """The estimate after the period that ended now: qdot_act (12,) rad/s, tau_applied (12,) N m over it."""
        cons = self.cons
        if self._previous is not None:
            mass, bias, hand, qdot_before = self._previous
            raw = self._raw
            # False for a singular hand metric or anything not finite: the last estimate is kept.
            if residual_force(mass, bias, hand, cons.phi, qdot_act, qdot_before, self.dt, tau_applied, raw):
                # In floats: three entries cost less than four numpy calls.
                w, top, last = self._weight, self.max_force, self.force.tolist()
                self.force = np.array(
                    [min(max(f + w * (r - f), -top), top) for f, r in zip(last, raw.tolist(), strict=True)]
                )
        dyn = cons.dyn
        hand = dyn.frame_jacobian(dyn.cm.hand_frame)[:3].dot(cons.unbar_c)  # ndarray.dot: half of @'s dispatch
        # Copies: the reduction's outputs are views that the next tick overwrites.
        self._previous = (cons.reduced_mass.copy(), cons.reduced_bias.copy(), hand, qdot_act.copy())
        return self.force
