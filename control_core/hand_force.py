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

import numpy as np

from control_core.constraints import ConstrainedDynamics
from control_core.kernels import kernels
from control_core.low_pass import low_pass_weight


class HandForceObserver:
    """F (3,) N, world axes, at the model's hand point; call update() once a tick after the constraints.

    The arithmetic, and the last period's terms it keeps, are compiled (control_core/_constraints.cpp's
    HandResidual): through numpy, its copies of M_r, its product for J* and its filter cost about 6 % of
    the control step (benchmarks/control_step.py's feedback, interleaved A/B)."""

    def __init__(self, constraints: ConstrainedDynamics, dt: float, cutoff_hz: float = 5.0, max_force: float = 150.0):
        self.cons = constraints
        self._kernel = kernels().HandResidual(
            constraints.n_act, dt, low_pass_weight(cutoff_hz, dt, "hand force cutoff_hz"), max_force
        )
        self.force = np.zeros(3)

    def reset(self) -> None:
        """Forget the estimate and the last period (after the law was off, or the wheels were braked)."""
        self._kernel.reset()
        self.force = np.zeros(3)

    def update(self, qdot_act: np.ndarray, tau_applied: np.ndarray) -> np.ndarray:
        """The estimate after the period that ended now: qdot_act (12,) rad/s, tau_applied (12,) N m over it.

        A singular hand metric, or anything not finite, keeps the last estimate."""
        dyn = self.cons.dyn
        force = np.empty(3)  # a new array each tick: the tick's report keeps it
        self._kernel.update(
            self.cons.reduction, dyn.frame_jacobian(dyn.cm.hand_frame)[:3], qdot_act, tau_applied, force
        )
        self.force = force
        return force
