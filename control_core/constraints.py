"""Dreamer's constraints and the constrained actuated dynamics (DESIGN.md section 4, eqs. 2-15).

Rows of J_c (7, nv), J_c qdot = 0:
- 0: the hip-thorax wire, e_hip^T - e_thorax^T (eq. 8);
- per wheel i, with n the ground normal (the base z-axis, from the IMU) and
  delta_i = -R n the contact point relative to the wheel centre:
  rolling row u_i^T (J_v - [delta_i]x J_w), u_i = n x a_i (no slip along the
  rolling direction; the rollers leave the axle direction free), and normal
  row n^T J_v (the wheel stays on the ground). Order: roll_1, normal_1, roll_2, ...
Optionally, while the base is disabled, three more rows lock the braked wheels.

The projections (A the mass matrix, U (12, nv) the actuated selection):
  Lambda_c = (J_c A^-1 J_c^T)^-1,  Jbar_c = A^-1 J_c^T Lambda_c,  N_c = I - Jbar_c J_c,
  phi* = U N_c A^-1 (U N_c)^T,  UNbar_c = A^-1 (U N_c)^T phi*^+,
and the constrained dynamics A qddot + p = (U N_c)^T tau with
  p = N_c^T (b + g) + J_c^T Lambda_c Jdot_c qdot.
"""

from __future__ import annotations

import numpy as np

from control_core.dynamics import RobotDynamics
from control_core.linalg import cross3, cross_rows, psd_pinv, spd_inverse


class ConstrainedDynamics:
    """J_c, its drift and the constrained projections of one tick (preallocated)."""

    NORMAL_ROWS = np.array([2, 4, 6])  # the wheels' normal rows in J_c

    def __init__(self, dyn: RobotDynamics) -> None:
        self.dyn = dyn
        cm = dyn.cm
        nv = dyn.nv
        self.n_act = len(cm.actuated_v)
        self.selection = np.zeros((self.n_act, nv))  # U (12, nv)
        self.selection[np.arange(self.n_act), cm.actuated_v] = 1.0
        self._wheel_v = np.array([w.v_index for w in cm.wheels])
        self._biart = np.zeros(nv)
        self._biart[cm.hip_v], self._biart[cm.thorax_v] = 1.0, -1.0
        self._radii = np.array([w.radius for w in cm.wheels])
        self._lock_rows = np.zeros((3, nv))
        self._lock_rows[np.arange(3), self._wheel_v] = 1.0
        self.wheels_locked = False
        self.jacobian = np.zeros((7, nv))  # J_c
        self.drift = np.zeros(7)  # Jdot_c qdot
        self.normal = np.array([0.0, 0.0, 1.0])
        self.phi_rank = self.n_act

    @property
    def rows(self) -> int:
        return 10 if self.wheels_locked else 7

    def set_wheels_locked(self, locked: bool) -> None:
        """Braked wheels are three more constraints (their joint velocities are zero)."""
        self.wheels_locked = locked

    # -- phase 1 -------------------------------------------------------------
    def update_configuration(self) -> None:
        """J_c and the projections at the dynamics' configuration (all wheels at once)."""
        d = self.dyn
        n = d.base_rotation()[:, 2]
        self.normal = n
        _, axles, jac = d.wheel_block()
        jv, jw = jac[:, :3], jac[:, 3:]
        delta = -self._radii[:, None] * n  # (3, 3): contact point from each centre
        u_raw = cross_rows(n, axles)
        self._u_norm = np.sqrt(np.einsum("ij,ij->i", u_raw, u_raw))
        u = u_raw / self._u_norm[:, None]
        self._u, self._delta = u, delta
        jc = np.empty((self.rows, d.nv))
        jc[0] = self._biart
        # u . (J_v - [delta]x J_w) = u . J_v - (u x delta) . J_w
        jc[1:7:2] = np.einsum("ij,ijk->ik", u, jv) - np.einsum("ij,ijk->ik", cross_rows(u, delta), jw)
        jc[2:7:2] = np.einsum("j,ijk->ik", n, jv)
        if self.wheels_locked:
            jc[7:] = self._lock_rows
        self.jacobian = jc
        self._project()

    def _project(self) -> None:
        a_inv = self.dyn.mass_inverse
        jc = self.jacobian
        a_inv_jct = a_inv @ jc.T
        self.lambda_c = spd_inverse(jc @ a_inv_jct)
        self.jbar_c = a_inv_jct @ self.lambda_c
        self.null_c = np.eye(self.dyn.nv) - self.jbar_c @ jc  # N_c
        self.un_c = self.selection @ self.null_c  # U N_c (12, nv)
        a_inv_unct = a_inv @ self.un_c.T
        phi = self.un_c @ a_inv_unct
        self.phi = (phi + phi.T) / 2
        if self.wheels_locked:
            # Braked wheels' torques do nothing: phi* loses their three directions.
            self.phi_inv, self.phi_rank = psd_pinv(self.phi)
        else:
            self.phi_inv, self.phi_rank = spd_inverse(self.phi), self.n_act
        self.unbar_c = a_inv_unct @ self.phi_inv  # (nv, 12)

    def velocity_from_actuated(self, qdot_act: np.ndarray) -> np.ndarray:
        """qdot (nv,) consistent with the constraints from the actuated velocities (12,) (eq. 15)."""
        return self.unbar_c @ qdot_act

    # -- phase 2 -------------------------------------------------------------
    def update_velocity(self) -> None:
        """Jdot_c qdot and the constrained bias p at the dynamics' velocity.

        The contact point is not a material point: u, n and delta turn with the
        base (n, a fixed in it), so besides the material drift of the point the
        derivative has u_dot . v_c and omega_w x delta_dot terms.
        """
        d = self.dyn
        n, u, delta = self.normal, self._u, self._delta
        _, w_base = d.base_velocity()
        _, axles, _ = d.wheel_block()
        v_centre, w_wheel, a_centre, alpha = d.wheel_motion()
        n_dot = cross3(w_base, n)
        axle_dot = cross_rows(w_base, axles)  # the axle turns with the base, not with the spin
        u_raw_dot = cross_rows(n_dot, axles) + cross_rows(n, axle_dot)
        u_dot = (u_raw_dot - u * np.einsum("ij,ij->i", u, u_raw_dot)[:, None]) / self._u_norm[:, None]
        delta_dot = -self._radii[:, None] * n_dot
        v_contact = v_centre + cross_rows(w_wheel, delta)
        a_contact = a_centre + cross_rows(alpha, delta) + cross_rows(w_wheel, delta_dot)
        drift = np.zeros(self.rows)
        drift[1:7:2] = np.einsum("ij,ij->i", u_dot, v_contact) + np.einsum("ij,ij->i", u, a_contact)
        drift[2:7:2] = v_centre @ n_dot + a_centre @ n
        self.drift = drift
        self.bias = self.null_c.T @ d.bias + self.jacobian.T @ (self.lambda_c @ drift)

    def forward_dynamics(self, tau: np.ndarray) -> np.ndarray:
        """qddot (nv,) of eq. (4) for actuated torques tau (12,): the model-exact integrator's law."""
        return self.dyn.mass_inverse @ (self.un_c.T @ tau - self.bias)
