"""Kinematics and dynamics of the controller model at one state, computed once per tick.

`update(q, v)` runs every Pinocchio pass the tick needs (the estimator needs
nothing of it to reconstruct the velocity: control_core.constraints).
All Jacobians are (rows, nv) in Pinocchio's velocity coordinates; frame
quantities are LOCAL_WORLD_ALIGNED (origin at the point, axes of the world).
"Drift" means the classical acceleration at zero joint acceleration: J_dot v.

The base's own motion is read once a tick into plain floats (BaseMotion): the
tasks' 3-vector arithmetic on it costs less in Python floats than in numpy
calls, and the base, being the free flyer, needs no Pinocchio pass for its
twist or its drift.
"""

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from control_core.errors import ControlError
from models.controller_model import ControllerModel

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Heading(NamedTuple):
    """The base's heading on the floor: h (2 floats) unit, psi_dot (rad/s), drift psi_ddot (rad/s^2), and
    J_psi's free-flyer angular columns 3..5 (3 floats; the only nonzero ones of J_psi (nv,))."""

    h: tuple[float, float]
    rate: float
    drift: float
    angular_columns: tuple[float, float, float]


Vec3 = tuple[float, float, float]


class BaseMotion(NamedTuple):
    """The base at one tick, world axes, in floats.

    rotation: the rows of R (3 x 3); position p (m); velocity v (m/s) of its origin and
    angular velocity w (rad/s); drift: its origin's classical acceleration at zero joint
    acceleration, w x v (m/s^2). (Pinocchio's free-flyer velocity is the twist in base axes,
    and with no parent joint its spatial acceleration at zero qddot is zero, so the angular
    drift is zero and the linear one is the classical term alone.)
    """

    rotation: list[list[float]]
    position: list[float]
    velocity: Vec3
    angular: Vec3
    drift: Vec3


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
        self._rotation = np.eye(3)
        zero = (0.0, 0.0, 0.0)
        # None only after update_positions(): the tick's motion terms are then not valid.
        self.base: BaseMotion | None = BaseMotion(self._rotation.tolist(), [0.0, 0.0, 0.0], zero, zero, zero)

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
        placement = d.oMf[self._root_frame]
        self._rotation = placement.rotation
        rot = (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._rotation.tolist()
        lx, ly, lz, ax, ay, az = v[:6].tolist()
        vx, vy, vz = r00 * lx + r01 * ly + r02 * lz, r10 * lx + r11 * ly + r12 * lz, r20 * lx + r21 * ly + r22 * lz
        wx, wy, wz = r00 * ax + r01 * ay + r02 * az, r10 * ax + r11 * ay + r12 * az, r20 * ax + r21 * ay + r22 * az
        self.base = BaseMotion(
            rot,
            placement.translation.tolist(),
            (vx, vy, vz),
            (wx, wy, wz),
            (wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx),
        )

    def update_positions(self, q: np.ndarray) -> None:
        """Placements and the COM alone at q (nq,), for coordinates (Task.coordinate): a fraction of
        update()'s cost. Everything else (Jacobians, velocities, A, the base's motion) is left
        as it was: do not evaluate tasks after this."""
        m, d = self.model, self.data
        self.q = q
        self._jacobians, self._velocities, self._drifts = {}, {}, {}
        self._heading, self.base = None, None
        pin.centerOfMass(m, d, q, False)  # the forward kinematics, then the COM
        pin.updateFramePlacements(m, d)
        self._rotation = d.oMf[self._root_frame].rotation

    def motion(self) -> BaseMotion:
        """The base's motion this tick (not valid after update_positions: ControlError)."""
        self._check_motion()
        return self.base

    def _check_motion(self) -> None:
        if self.base is None:
            raise ControlError("Jacobians and motion terms after update_positions(): call update(q, v) first")

    def base_rotation(self) -> np.ndarray:
        """World rotation (3, 3) of the base."""
        return self._rotation

    def heading_direction(self) -> tuple[float, float]:
        """h (2 floats): the base x-axis projected on the floor, unit; from the placements alone
        (valid after update_positions too; heading() adds the rate terms)."""
        a, b, _ = self._rotation[:, 0].tolist()
        rho = math.hypot(a, b)
        return a / rho, b / rho

    def base_position(self) -> np.ndarray:
        return self.data.oMf[self._root_frame].translation

    def frame_position(self, frame: int) -> np.ndarray:
        return self.data.oMf[frame].translation

    def frame_jacobian(self, frame: int) -> np.ndarray:
        """(6, nv): linear rows then angular rows, at the frame origin, world axes (cached per tick)."""
        jac = self._jacobians.get(frame)
        if jac is None:
            self._check_motion()
            jac = self._jacobians[frame] = pin.getFrameJacobian(self.model, self.data, frame, LWA)
        return jac

    def com(self) -> np.ndarray:
        return self.data.com[0]

    def com_jacobian(self) -> np.ndarray:
        """(3, nv)."""
        return self.data.Jcom

    def com_velocity(self) -> np.ndarray:
        return self.data.vcom[0]

    def frame_velocity(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Linear (3,) and angular (3,) velocity of a frame, world axes (cached per tick)."""
        return self._motion(self._velocities, pin.getFrameVelocity, frame)

    def frame_drift(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Classical linear (3,) and angular (3,) acceleration of a frame at zero joint acceleration (cached)."""
        return self._motion(self._drifts, pin.getFrameClassicalAcceleration, frame)

    def _motion(self, cache: dict, getter, frame: int) -> tuple[np.ndarray, np.ndarray]:
        out = cache.get(frame)
        if out is None:
            self._check_motion()
            motion = getter(self.model, self.data, frame, LWA)
            out = cache[frame] = (motion.linear, motion.angular)
        return out

    def com_drift(self) -> np.ndarray:
        return self.data.acom[0]

    def heading(self) -> Heading:
        """The base heading psi = atan2(R10, R00) and its rate terms (computed once a tick).

        With the base x-axis r0 = (a, b, c) and r0_dot = w x r0: psi_dot = g . w,
        g = (-c a, -c b, rho^2) / rho^2, rho^2 = a^2 + b^2; the drift is
        psi_ddot = g_dot . w at zero joint acceleration (the base's angular drift is zero),
        and J_psi = g^T J_w is g^T R on the free flyer's angular columns.
        """
        if self._heading is None:
            self._check_motion()
            base = self.base
            (a, r01, r02), (b, r11, r12), (c, r21, r22) = base.rotation
            wx, wy, wz = base.angular
            da, db, dc = wy * c - wz * b, wz * a - wx * c, wx * b - wy * a  # w x r0
            rho2 = a * a + b * b
            k = 2 * (a * da + b * db) / rho2  # rho2_dot / rho2
            gx, gy = -c * a / rho2, -c * b / rho2  # g = (gx, gy, 1)
            gx_dot = -(dc * a + c * da) / rho2 - gx * k
            gy_dot = -(dc * b + c * db) / rho2 - gy * k
            rho = math.sqrt(rho2)
            columns = (gx * a + gy * b + c, gx * r01 + gy * r11 + r21, gx * r02 + gy * r12 + r22)
            self._heading = Heading((a / rho, b / rho), gx * wx + gy * wy + wz, gx_dot * wx + gy_dot * wy, columns)
        return self._heading
