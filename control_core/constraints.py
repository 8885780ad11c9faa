"""Dreamer's constraints and the constrained actuated dynamics (DESIGN.md section 4, eqs. 2-15).

Rows of J_c (7, nv), J_c qdot = 0:
- 0: the hip-thorax wire, e_hip^T - e_thorax^T (eq. 8);
- per wheel i, with n the ground normal (the base z-axis, from the IMU) and
  delta_i = -R n the contact point relative to the wheel centre:
  rolling row u_i^T (J_v - [delta_i]x J_w), u_i = n x a_i (no slip along the
  rolling direction; the rollers leave the axle direction free), and normal
  row n^T J_v (the wheel stays on the ground). Order: roll_1, normal_1, roll_2, ...
Optionally, while the base is disabled, three more rows lock the braked wheels.

J_c is constant. n, a_i, u_i and delta_i are all fixed in the base frame (a
wheel spins about its axle), the wheel centres are points of the base, and
Pinocchio's free-flyer velocity is the base twist in base axes. So
u . v_contact = u_B . (v_b + w_b x p_i,B) + qdot_i u_B . (a_i,B x delta_i,B) and
n . v_centre = z . (v_b + w_b x c_i,B): fixed coefficients. Hence
Jdot_c qdot = 0 too. (tests/test_control_jacobians.py checks the rows against
the material contact-point velocity by finite differences at random states.)

The projections (A the mass matrix, U (12, nv) the actuated selection):
  Lambda_c = (J_c A^-1 J_c^T)^-1,  Jbar_c = A^-1 J_c^T Lambda_c,  N_c = I - Jbar_c J_c,
  phi* = U N_c A^-1 (U N_c)^T,  UNbar_c = A^-1 (U N_c)^T phi*^+,
and the constrained dynamics A qddot + p = (U N_c)^T tau with
  p = N_c^T (b + g) + J_c^T Lambda_c Jdot_c qdot = N_c^T (b + g).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from control_core.dynamics import RobotDynamics
from control_core.linalg import cross_rows, psd_pinv, spd_inverse


class ConstrainedDynamics:
    """J_c and the constrained projections of one tick (preallocated)."""

    NORMAL_ROWS = np.array([2, 4, 6])  # the wheels' normal rows in J_c

    def __init__(self, dyn: RobotDynamics) -> None:
        self.dyn = dyn
        cm = dyn.cm
        nv = dyn.nv
        self.n_act = len(cm.actuated_v)
        self._actuated_v = cm.actuated_v  # U selects these velocity rows
        rows = np.zeros((10, nv))
        rows[0, cm.hip_v], rows[0, cm.thorax_v] = 1.0, -1.0
        rows[1:7] = _contact_rows(cm)
        rows[np.arange(7, 10), [w.v_index for w in cm.wheels]] = 1.0  # braked wheels: zero spin
        rows.setflags(write=False)
        # J_c and its drift (zero: J_c is constant) with the wheels free and locked.
        self._terms = {False: (rows[:7], np.zeros(7)), True: (rows, np.zeros(10))}
        for _, drift in self._terms.values():
            drift.setflags(write=False)
        self._identity = np.eye(nv)
        self.wheels_locked = False
        self.jacobian, self.drift = self._terms[False]  # J_c (rows, nv), Jdot_c qdot (rows,)

    def set_wheels_locked(self, locked: bool) -> None:
        """Braked wheels are three more constraints (their joint velocities are zero)."""
        self.wheels_locked = locked
        self.jacobian, self.drift = self._terms[locked]

    @property
    def normal(self) -> np.ndarray:
        """The ground normal (3,): the base z-axis."""
        return self.dyn.base_rotation()[:, 2]

    # -- phase 1 -------------------------------------------------------------
    def update_configuration(self) -> None:
        """The projections at the dynamics' configuration."""
        self._project()

    def _project(self) -> None:
        a_inv = self.dyn.mass_inverse
        jc = self.jacobian
        a_inv_jct = a_inv @ jc.T
        self.lambda_c = spd_inverse(jc @ a_inv_jct)
        self.jbar_c = a_inv_jct @ self.lambda_c
        self.null_c = self._identity - self.jbar_c @ jc  # N_c
        self.un_c = self.null_c[self._actuated_v]  # U N_c (12, nv)
        a_inv_unct = a_inv @ self.un_c.T
        phi = self.un_c @ a_inv_unct
        self.phi = (phi + phi.T) / 2
        if self.wheels_locked:
            # Braked wheels' torques do nothing: phi* loses their three directions.
            self.phi_inv, _ = psd_pinv(self.phi)
        else:
            self.phi_inv = spd_inverse(self.phi)
        self.unbar_c = a_inv_unct @ self.phi_inv  # (nv, 12)

    def velocity_from_actuated(self, qdot_act: np.ndarray) -> np.ndarray:
        """qdot (nv,) consistent with the constraints from the actuated velocities (12,) (eq. 15)."""
        return self.unbar_c @ qdot_act

    # -- phase 2 -------------------------------------------------------------
    def update_velocity(self) -> None:
        """The constrained bias p = N_c^T (b + g) at the dynamics' velocity."""
        self.bias = self.null_c.T @ self.dyn.bias

    def forward_dynamics(self, tau: np.ndarray) -> np.ndarray:
        """qddot (nv,) of eq. (4) for actuated torques tau (12,): the model-exact integrator's law."""
        return self.dyn.mass_inverse @ (self.un_c.T @ tau - self.bias)


def _contact_rows(cm) -> np.ndarray:
    """The 6 wheel rows of J_c (6, nv), from Pinocchio's frame Jacobians at the home configuration.

    At home the base frame is the world's, so these world-axes rows are the
    base-axes coefficients, the same at every configuration (module docstring).
    """
    model = cm.model
    data = model.createData()
    q = cm.neutral()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    n = data.oMf[model.getFrameId("root")].rotation[:, 2]
    rows = np.zeros((6, model.nv))
    for i, wheel in enumerate(cm.wheels):
        frame = model.getFrameId(wheel.name)
        jac = pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)
        u = cross_rows(n, data.oMf[frame].rotation @ wheel.axle)
        u /= np.linalg.norm(u)
        delta = -wheel.radius * n
        rows[2 * i] = u @ jac[:3] - cross_rows(u, delta) @ jac[3:]
        rows[2 * i + 1] = n @ jac[:3]
    return rows
