"""Kinematics and dynamics of the controller model at one state, computed once per tick.

`update(q, v)` runs every Pinocchio pass the tick needs (the estimator needs
nothing of it to reconstruct the velocity: control_core.constraints).
All Jacobians are (rows, nv) in Pinocchio's velocity coordinates; frame
quantities are LOCAL_WORLD_ALIGNED (origin at the point, axes of the world).
"Drift" means the classical acceleration at zero joint acceleration: J_dot v.
"""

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
        # A (nv, nv) kg / kg m^2 and b + g (nv,) N / N m: views of Pinocchio's data, valid until the next update.
        self.mass = np.zeros((self.nv, self.nv))
        self.bias = np.zeros(self.nv)
        # Frame terms are asked for by several tasks and the constraints: computed once a tick.
        self._jacobians: dict[int, np.ndarray] = {}
        self._velocities: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._drifts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._heading: Heading | None = None

    def update(self, q: np.ndarray, v: np.ndarray) -> None:
        """Kinematics, Jacobians, A, b + g and the drifts at q (nq,), v (nv,)."""
        m, d = self.model, self.data
        self.q, self.v = q, v
        self._jacobians, self._velocities, self._drifts = {}, {}, {}
        self._heading = None
        # One pass for A (both triangles), b + g, the joint Jacobians, the COM and its Jacobian;
        # a second-order pass at zero acceleration for the drifts.
        pin.computeAllTerms(m, d, q, v)
        pin.forwardKinematics(m, d, q, v, self._zero_a)
        pin.updateFramePlacements(m, d)
        pin.centerOfMass(m, d, pin.KinematicLevel.ACCELERATION, False)
        self.mass, self.bias = d.M, d.nle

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
        """The base heading psi = atan2(R10, R00) and its rate terms (computed once a tick).

        With the base x-axis r0 = (a, b, c) and r0_dot = w x r0: psi_dot = g . w,
        g = (-c a, -c b, rho^2) / rho^2, rho^2 = a^2 + b^2; the drift is
        psi_ddot = g_dot . w + g . alpha at zero joint acceleration.
        """
        if self._heading is None:
            # Scalar arithmetic on floats: a handful of numpy calls on 3-vectors would cost more.
            a, b, c = self.base_rotation()[:, 0].tolist()
            _, w = self.base_velocity()
            _, alpha = self.base_drift()
            wx, wy, wz = w.tolist()
            ax, ay, az = alpha.tolist()
            da, db, dc = wy * c - wz * b, wz * a - wx * c, wx * b - wy * a  # w x r0
            rho2 = a * a + b * b
            k = 2 * (a * da + b * db) / rho2  # rho2_dot / rho2
            gx, gy = -c * a / rho2, -c * b / rho2  # g = (gx, gy, 1)
            gx_dot = -(dc * a + c * da) / rho2 - gx * k
            gy_dot = -(dc * b + c * db) / rho2 - gy * k
            rho = math.sqrt(rho2)
            self._heading = Heading(
                np.array([a / rho, b / rho]),
                np.array([gx, gy, 1.0]) @ self.base_jacobian()[3:],
                gx * wx + gy * wy + wz,
                gx_dot * wx + gy_dot * wy + gx * ax + gy * ay + az,
            )
        return self._heading
