"""Dreamer's constraints and the constrained actuated dynamics (docs/design.md section 3: eqs. 2-15).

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

The paper's projections (A the mass matrix, U (12, nv) the actuated selection):
  Lambda_c = (J_c A^-1 J_c^T)^-1,  Jbar_c = A^-1 J_c^T Lambda_c,  N_c = I - Jbar_c J_c,
  phi* = U N_c A^-1 (U N_c)^T,  UNbar_c = A^-1 (U N_c)^T phi*^+,
and the constrained dynamics A qddot + p = (U N_c)^T tau, p = N_c^T (b + g).

What the 1 kHz path computes instead. The 7 rows of J_c and the 12 of U
together are square and invertible, so the actuated velocities are a complete
set of coordinates of the constrained motion: qdot = G qdot_act with
[J_c; U] G = [0; I]. G is constant, because J_c is, and it is UNbar_c (both
are the unique right inverse of U that satisfies the constraints). With
qddot = G qddot_act and G^T J_c^T = 0, the dynamics reduce to
  M_r qddot_act + G^T (b + g) = tau,  M_r = G^T A G,
so phi* = M_r^-1, A^-1 p = G phi* G^T (b + g), and the constraint forces are
what is left of the full dynamics. That needs A, not A^-1, and one 12 x 12
inverse; `projections()` computes the paper's quantities, and the tests check
that both agree. With the wheels locked, the 9 upper-body joints are the
coordinates: G has zero wheel columns and phi* zero wheel rows and columns
(braked wheels' torques do nothing).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import pinocchio as pin

from control_core.dynamics import RobotDynamics
from control_core.kernels import kernels
from control_core.linalg import cross_rows, psd_pinv, spd_inverse

if TYPE_CHECKING:
    from control_core import _constraints, reference


class Projections(NamedTuple):
    """The paper's constraint projections at one state (eqs. 9-15), for checks off the 1 kHz path.

    lambda_c (rows, rows), jbar_c (nv, rows), null_c (nv, nv), un_c (12, nv), phi (12, 12), unbar_c (nv, 12).
    """

    lambda_c: np.ndarray
    jbar_c: np.ndarray
    null_c: np.ndarray
    un_c: np.ndarray
    phi: np.ndarray
    unbar_c: np.ndarray


class _LockState(NamedTuple):
    """Everything constant for one wheel-lock state."""

    jacobian: np.ndarray  # J_c (rows, nv)
    drift: np.ndarray  # Jdot_c qdot (rows,): zero
    unbar: np.ndarray  # G = UNbar_c (nv, 12)
    free_mask: np.ndarray  # (12,) 1.0 where the actuated coordinate moves, 0.0 where braked
    normal_rows: np.ndarray  # rows [2, 4, 6] of (J_c J_c^T)^-1 J_c (3, nv): constraint forces from residuals
    normal_act: np.ndarray  # their actuated columns (3, 12): how torques enter those forces directly


class ConstrainedDynamics:
    """J_c, G and the reduced dynamics of one tick (the robot's constants prebuilt)."""

    NORMAL_ROWS = np.array([2, 4, 6])  # the wheels' normal rows in J_c

    def __init__(self, dyn: RobotDynamics) -> None:
        self.dyn = dyn
        cm = dyn.cm
        nv = dyn.nv
        self.n_act = len(cm.actuated_v)
        self._actuated_v = np.asarray(cm.actuated_v)  # U selects these velocity rows
        rows = np.zeros((10, nv))
        rows[0, cm.hip_v], rows[0, cm.thorax_v] = 1.0, -1.0
        rows[1:7], self.contact_depth = _contact_geometry(cm)
        rows[np.arange(7, 10), [w.v_index for w in cm.wheels]] = 1.0  # braked wheels: zero spin
        self._states = {
            False: self._lock_state(rows[:7], np.arange(self.n_act)),
            True: self._lock_state(rows, np.arange(len(cm.wheels), self.n_act)),
        }
        # The base's planar twist (vx, vy in base axes, wz) from the wheel speeds (3, 3): rows 0, 1, 5 of
        # UNbar_c's wheel columns with the wheels free (the other base rows are zero: the contacts).
        self.wheels_to_planar_twist = self._states[False].unbar[[0, 1, 5], :3].copy()
        self.wheels_to_planar_twist.setflags(write=False)
        # The reduction runs compiled (control_core/_constraints.cpp, or its numpy reference: control_core.kernels);
        # its outputs are read-only views, valid until the next update: whoever keeps one across ticks copies it.
        self._reduction = kernels().Reduction(nv, self.n_act)
        views = self._reduction.views
        # A G (nv, 12); M_r (12, 12), SPD on the free block; phi* (12, 12); G^T (b + g) (12,);
        # w = phi* G^T (b + g) (12,): qddot_act = phi* tau - w; phi* G^T f (12,) of the external force.
        self._mass_unbar, self.reduced_mass, self.phi = views["mass_unbar"], views["reduced_mass"], views["phi"]
        self.reduced_bias, self.bias_acceleration = views["reduced_bias"], views["bias_acceleration"]
        self.external_acceleration = views["external_acceleration"]
        # (12, 3): w - phi* G^T f twice, then w: the task biases of the controller's three torque
        # columns (control_core.controller) in one product.
        self.bias_columns = views["bias_columns"]
        self.external = None
        self.set_wheels_locked(False)

    def _lock_state(self, jc: np.ndarray, free: np.ndarray) -> _LockState:
        nv = self.dyn.nv
        selection = np.zeros((len(free), nv))
        selection[np.arange(len(free)), self._actuated_v[free]] = 1.0
        square = np.vstack([jc, selection])  # (nv, nv) and invertible: the coordinates are complete
        unbar = np.zeros((nv, self.n_act))
        unbar[:, free] = np.linalg.solve(square, np.vstack([np.zeros((len(jc), len(free))), np.eye(len(free))]))
        left = np.linalg.solve(jc @ jc.T, jc)[self.NORMAL_ROWS]
        mask = np.zeros(self.n_act)
        mask[free] = 1.0
        left_act = np.ascontiguousarray(left[:, self._actuated_v])  # the kernel reads C-contiguous arrays
        state = _LockState(jc, np.zeros(len(jc)), unbar, mask, left, left_act)
        for array in state:
            array.setflags(write=False)
        return state

    def set_wheels_locked(self, locked: bool) -> None:
        """Braked wheels are three more constraints (their joint velocities are zero)."""
        self.wheels_locked = locked
        self._state = s = self._states[locked]
        self.jacobian, self.drift, self.unbar_c = s.jacobian, s.drift, s.unbar

    @property
    def normal(self) -> np.ndarray:
        """The ground normal (3,): the base z-axis."""
        return self.dyn.base_rotation()[:, 2]

    @property
    def reduction(self) -> _constraints.Reduction | reference.Reduction:
        """The reduction kernel holding this tick's terms, for the kernels that read them
        (control_core.hand_force's); Python reads them through this object's attributes."""
        return self._reduction

    def velocity_from_actuated(self, qdot_act: np.ndarray) -> np.ndarray:
        """qdot (nv,) consistent with the constraints from the actuated velocities (12,) (eq. 15)."""
        return self.unbar_c.dot(qdot_act)  # ndarray.dot: half of @'s dispatch at this size, every tick

    def update(self) -> None:
        """M_r, phi* (12, 12) and the reduced bias acceleration w = phi* G^T (b + g) (12,) at the dynamics' state.

        Any external force set before is dropped (set_external after this, each tick)."""
        s, dyn = self._state, self.dyn
        self._reduction.update(dyn.mass, dyn.bias, s.unbar, s.free_mask)
        self.external = None

    def set_external(self, generalized_force: np.ndarray) -> None:
        """A known external generalized force (nv,) N / N m this tick (e.g. J_hand^T F): its acceleration
        phi* G^T f (12,) is what it adds to qddot_act."""
        self.external = generalized_force
        self._reduction.set_external(generalized_force)

    def forward_dynamics(self, tau: np.ndarray, external: np.ndarray | None = None) -> np.ndarray:
        """qddot (nv,) of eq. (4) for actuated torques tau (12,), the external force set this tick and a
        further external generalized force (nv,): the model-exact integrator's law."""
        g = self.unbar_c
        drive = tau if external is None else tau + g.T @ external
        return g @ (self.phi @ drive - self.bias_acceleration + self.external_acceleration)

    def normal_forces(self, torques: np.ndarray) -> np.ndarray:
        """Wheel normal forces (3,) N that the model predicts under torques (12,), or (3, k) under (12, k).

        They are affine in the torques, f = base - k_act tau: with qddot = G (phi* tau - w + phi* G^T f)
        under an external force f, the constraint force J_c^T lambda is the residual
        U^T tau + f - (b + g) - A qddot, and the ground pushes along n with -lambda, so
        base = R (b + g) - R A G (w - phi* G^T f) - R f and k_act = R U^T - R A G phi*, R the normal rows
        of (J_c J_c^T)^-1 J_c.
        """
        s = self._state
        out = np.empty((3, *torques.shape[1:]))
        self._reduction.normal_forces(s.normal_rows, s.normal_act, torques, out)
        return out

    def projections(self) -> Projections:
        """The paper's projections at the dynamics' state, computed the paper's way from A^-1."""
        jc, a_inv = self.jacobian, np.linalg.inv(self.dyn.mass)
        lambda_c = spd_inverse(jc @ a_inv @ jc.T)
        jbar_c = a_inv @ jc.T @ lambda_c
        null_c = np.eye(self.dyn.nv) - jbar_c @ jc
        un_c = null_c[self._actuated_v]
        phi = un_c @ a_inv @ un_c.T
        phi = (phi + phi.T) / 2
        return Projections(lambda_c, jbar_c, null_c, un_c, phi, a_inv @ un_c.T @ psd_pinv(phi)[0])


def _contact_geometry(cm) -> tuple[np.ndarray, float]:
    """The 6 wheel rows of J_c (6, nv), from Pinocchio's frame Jacobians at the home configuration, and the
    distance (m) from the base origin down its z-axis to the plane the three wheels touch.

    At home the base frame is the world's, so these world-axes rows are the
    base-axes coefficients, the same at every configuration (module docstring).
    The rows put every contact point in one plane of the base: a model whose
    wheels disagree on it is refused (ValueError).
    """
    model = cm.model
    data = model.createData()
    q = cm.neutral()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    root = data.oMf[model.getFrameId("root")]
    n = root.rotation[:, 2]
    rows = np.zeros((6, model.nv))
    depths = []
    for i, wheel in enumerate(cm.wheels):
        frame = model.getFrameId(wheel.name)
        depths.append(wheel.radius - float(n @ (data.oMf[frame].translation - root.translation)))
        jac = pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)
        u = cross_rows(n, data.oMf[frame].rotation @ wheel.axle)
        u /= np.linalg.norm(u)
        delta = -wheel.radius * n
        rows[2 * i] = u @ jac[:3] - cross_rows(u, delta) @ jac[3:]
        rows[2 * i + 1] = n @ jac[:3]
    if max(depths) - min(depths) > 1e-9:
        raise ValueError(f"wheel contact depths {depths} m below the base origin: the wheels must touch one plane")
    return rows, depths[0]
