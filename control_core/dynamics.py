"""Kinematics and dynamics of the controller model at one state, computed once per tick.

Two phases, because the estimator needs the constraint terms (positions only)
to reconstruct the velocity before anything velocity-dependent is computed:
`set_configuration(q)` then `set_velocity(v)`.

All Jacobians are (rows, nv) in Pinocchio's velocity coordinates; frame
quantities are LOCAL_WORLD_ALIGNED (origin at the point, axes of the world).
"Drift" means the classical acceleration at zero joint acceleration: J_dot v.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from models.controller_model import ControllerModel

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Heading(NamedTuple):
    """The base's heading on the floor: h (2,) unit, J_psi (nv,), psi_dot (rad/s), drift psi_ddot (rad/s^2)."""

    h: np.ndarray
    jacobian: np.ndarray
    rate: float
    drift: float


class RobotDynamics:
    """Preallocated Pinocchio workspace for one controller model."""

    def __init__(self, cm: ControllerModel) -> None:
        self.cm = cm
        self.model = cm.model
        self.data = cm.model.createData()
        self.nv = cm.model.nv
        self._zero_a = np.zeros(self.nv)
        self._root_frame = self.model.getFrameId("root")
        self.q = pin.neutral(self.model)
        self.v = np.zeros(self.nv)
        self._lower = np.tril_indices(self.nv, -1)
        self.mass_inverse = np.zeros((self.nv, self.nv))  # A^-1 (nv, nv); the law needs only the inverse
        self.bias = np.zeros(self.nv)  # b + g (nv,), N / N m
        # Frame terms are asked for by several tasks and the constraints: computed once a tick.
        self._jacobians: dict[int, np.ndarray] = {}
        self._velocities: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._drifts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._heading: Heading | None = None

    # -- phase 1: positions ------------------------------------------------
    def set_configuration(self, q: np.ndarray) -> None:
        """Kinematics, Jacobians and A(q)^-1 at q (20,)."""
        m, d = self.model, self.data
        self.q = q
        self._jacobians: dict[int, np.ndarray] = {}
        self._velocities: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._drifts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._heading = None
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        pin.jacobianCenterOfMass(m, d, False)
        pin.computeMinverse(m, d, q)
        # Pinocchio fills the upper triangle only: mirror it.
        a_inv = d.Minv.copy()
        a_inv[self._lower] = a_inv.T[self._lower]
        self.mass_inverse = a_inv

    def base_rotation(self) -> np.ndarray:
        """World rotation (3, 3) of the base."""
        return self.data.oMf[self._root_frame].rotation

    def base_position(self) -> np.ndarray:
        return self.data.oMf[self._root_frame].translation

    def frame_position(self, frame: int) -> np.ndarray:
        return self.data.oMf[frame].translation

    def frame_jacobian(self, frame: int) -> np.ndarray:
        """(6, nv): linear rows then angular rows, at the frame origin, world axes (cached per tick)."""
        jac = self._jacobians.get(frame)
        if jac is None:
            jac = self._jacobians[frame] = pin.getFrameJacobian(self.model, self.data, frame, LWA)
        return jac

    def base_jacobian(self) -> np.ndarray:
        return self.frame_jacobian(self._root_frame)

    def com(self) -> np.ndarray:
        return self.data.com[0]

    def com_jacobian(self) -> np.ndarray:
        """(3, nv)."""
        return self.data.Jcom

    # -- phase 2: velocities -----------------------------------------------
    def set_velocity(self, v: np.ndarray) -> None:
        """b + g at (q, v), and the drift accelerations of frames and COM."""
        m, d = self.model, self.data
        self.v = v
        self._velocities, self._drifts = {}, {}
        self._heading = None
        self.bias = pin.nonLinearEffects(m, d, self.q, v).copy()
        pin.forwardKinematics(m, d, self.q, v, self._zero_a)
        pin.centerOfMass(m, d, pin.KinematicLevel.ACCELERATION, False)

    def frame_velocity(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Linear (3,) and angular (3,) velocity of a frame, world axes (cached per tick)."""
        return self._motion(self._velocities, pin.getFrameVelocity, frame)

    def frame_drift(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Classical linear (3,) and angular (3,) acceleration of a frame at zero joint acceleration (cached)."""
        return self._motion(self._drifts, pin.getFrameClassicalAcceleration, frame)

    def _motion(self, cache: dict, getter, frame: int) -> tuple[np.ndarray, np.ndarray]:
        out = cache.get(frame)
        if out is None:
            motion = getter(self.model, self.data, frame, LWA)
            out = cache[frame] = (motion.linear, motion.angular)
        return out

    def base_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        return self.frame_velocity(self._root_frame)

    def base_drift(self) -> tuple[np.ndarray, np.ndarray]:
        return self.frame_drift(self._root_frame)

    def com_drift(self) -> np.ndarray:
        return self.data.acom[0]

    def heading(self) -> Heading:
        """The base heading psi = atan2(R10, R00) and its rate terms (cached per tick).

        With the base x-axis r0 = (a, b, c) and r0_dot = w x r0: psi_dot = g . w,
        g = (-c a, -c b, rho^2) / rho^2, rho^2 = a^2 + b^2; the drift is
        psi_ddot = g_dot . w + g . alpha at zero joint acceleration.
        """
        if self._heading is None:
            rot = self.base_rotation()
            _, w = self.base_velocity()
            _, alpha = self.base_drift()
            a, b, c = rot[:, 0]
            wx, wy, wz = w
            da, db, dc = wy * c - wz * b, wz * a - wx * c, wx * b - wy * a  # w x r0
            rho2 = a * a + b * b
            drho2 = 2 * (a * da + b * db)
            g = np.array([-c * a, -c * b, rho2]) / rho2
            g_dot = np.array(
                [
                    -(dc * a + c * da) / rho2 + c * a * drho2 / rho2**2,
                    -(dc * b + c * db) / rho2 + c * b * drho2 / rho2**2,
                    0.0,
                ]
            )
            rho = math.sqrt(rho2)
            self._heading = Heading(
                np.array([a / rho, b / rho]), g @ self.base_jacobian()[3:], float(g @ w), float(g_dot @ w + g @ alpha)
            )
        return self._heading
