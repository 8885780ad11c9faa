"""Kinematics and dynamics of the controller model at one state, computed once per tick.

`update(q, v)` runs every Pinocchio pass the tick needs (the estimator needs
nothing of it to reconstruct the velocity: control_core.constraints).
All Jacobians are (rows, nv) in Pinocchio's velocity coordinates; frame
quantities are LOCAL_WORLD_ALIGNED (origin at the point, axes of the world).
"Drift" means the classical acceleration at zero joint acceleration: J_dot v.

The passes run in compiled code (control_core/_dynamics.cpp, Pinocchio's C++
API on a copy of the model built here) that writes every term into one block
of doubles; the accessors below are read-only numpy views of it, valid until
the next update. Only the base (the free flyer's origin), the hand, the
support centre and the IMU are tracked frames.
"""

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from control_core import _dynamics
from control_core.errors import ControlError
from models.controller_model import ControllerModel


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


_KINDS = {
    "JointModelFreeFlyer": _dynamics.FREE_FLYER,
    "JointModelRX": _dynamics.RX,
    "JointModelRY": _dynamics.RY,
    "JointModelRZ": _dynamics.RZ,
    "JointModelRevoluteUnaligned": _dynamics.REVOLUTE,
}


def _joint_rows(model: pin.Model) -> np.ndarray:
    """The model's joints after the universe as _dynamics.Workspace reads them (nj, 30)."""
    rows = []
    for i in range(1, model.njoints):
        joint = model.joints[i]
        kind = _KINDS.get(joint.shortname())
        if kind is None:
            raise ControlError(
                f"joint {model.names[i]!r} is a {joint.shortname()}: the compiled dynamics take {[*_KINDS]}"
            )
        axis = joint.extract().axis if kind == _dynamics.REVOLUTE else np.zeros(3)
        placement, inertia = model.jointPlacements[i], model.inertias[i]
        rotation, translation = placement.rotation.ravel(), placement.translation
        rows.append(
            [
                kind,
                model.parents[i],
                *rotation,
                *translation,
                *axis,
                inertia.mass,
                *inertia.lever,
                *inertia.inertia.ravel(),
            ]
        )
    return np.array(rows, dtype=float)


class RobotDynamics:
    """The tick's model terms for one controller model (control_core/_dynamics.cpp computes them)."""

    def __init__(self, cm: ControllerModel) -> None:
        self.cm = cm
        self.model = model = cm.model
        self.nv = model.nv
        self._tracked = (model.getFrameId("root"), cm.hand_frame, cm.support_frame, cm.imu_frame)
        placements = [(model.frames[f].parentJoint, model.frames[f].placement) for f in self._tracked]
        frames = [[joint, *placement.rotation.ravel(), *placement.translation] for joint, placement in placements]
        self._ws = _dynamics.Workspace(
            _joint_rows(model), np.array(frames, dtype=float), np.array(model.gravity.linear), np.array(model.armature)
        )
        block = np.frombuffer(self._ws, dtype=float)
        views = {
            name: block[offset : offset + rows * cols].reshape((rows, cols) if cols > 1 else (rows,))
            for name, (offset, rows, cols) in self._ws.layout.items()
        }
        # A (nv, nv) kg / kg m^2 and b + g (nv,) N / N m.
        self.mass, self.bias = views["mass"], views["bias"]
        self._com, self._com_velocity, self._com_drift = views["com"], views["com_velocity"], views["com_drift"]
        self._com_jacobian = views["com_jacobian"]
        self._base, self._heading = views["base"], views["heading"]
        # Per tracked frame: position (3,), rotation (3, 3), jacobian (6, nv), velocity and drift as
        # (linear (3,), angular (3,)).
        self._frames = {
            frame: (
                views[f"position{k}"],
                views[f"rotation{k}"],
                views[f"jacobian{k}"],
                (views[f"velocity{k}"][:3], views[f"velocity{k}"][3:]),
                (views[f"drift{k}"][:3], views[f"drift{k}"][3:]),
            )
            for k, frame in enumerate(self._tracked)
        }
        self._rotation = views["rotation0"]
        self._position = views["position0"]
        self.q = pin.neutral(model)
        self.v = np.zeros(self.nv)
        self._motion_valid = True  # False after update_positions(): the tick's motion terms are stale
        self._ws.update(self.q, self.v)

    def update(self, q: np.ndarray, v: np.ndarray) -> None:
        """Kinematics, Jacobians, A, b + g and the drifts at q (nq,), v (nv,)."""
        self.q, self.v = q, v
        self._ws.update(q, v)
        self._motion_valid = True

    def update_positions(self, q: np.ndarray) -> None:
        """Placements and the COM alone at q (nq,), for coordinates (Task.coordinate): a fraction of
        update()'s cost. Everything else (Jacobians, velocities, A, the base's motion) is left
        as it was: do not evaluate tasks after this."""
        self.q = q
        self._ws.update_positions(q)
        self._motion_valid = False

    @property
    def base(self) -> BaseMotion | None:
        """The base's motion this tick in floats; None after update_positions()."""
        if not self._motion_valid:
            return None
        b = self._base.tolist()
        return BaseMotion([b[0:3], b[3:6], b[6:9]], b[9:12], tuple(b[12:15]), tuple(b[15:18]), tuple(b[18:21]))

    def motion(self) -> BaseMotion:
        """The base's motion this tick (not valid after update_positions: ControlError)."""
        self._check_motion()
        return self.base

    def _check_motion(self) -> None:
        if not self._motion_valid:
            raise ControlError("Jacobians and motion terms after update_positions(): call update(q, v) first")

    def task_state(self, kind: int, dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A compiled task's x (dim,), J (dim, nv) and drift (dim,), new arrays (kind: _dynamics.TASK_*)."""
        self._check_motion()
        out = np.empty((dim, self.nv + 2))
        self._ws.task(kind, out)
        return out[:, 0], out[:, 1:-1], out[:, -1]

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
        return self._position

    def _frame(self, frame: int) -> tuple:
        terms = self._frames.get(frame)
        if terms is None:
            names = [self.model.frames[f].name for f in self._tracked]
            raise ControlError(f"frame {self.model.frames[frame].name!r} is not tracked: only {names} are")
        return terms

    def frame_position(self, frame: int) -> np.ndarray:
        return self._frame(frame)[0]

    def frame_jacobian(self, frame: int) -> np.ndarray:
        """(6, nv): linear rows then angular rows, at the frame origin, world axes."""
        self._check_motion()
        return self._frame(frame)[2]

    def com(self) -> np.ndarray:
        return self._com

    def com_jacobian(self) -> np.ndarray:
        """(3, nv)."""
        return self._com_jacobian

    def com_velocity(self) -> np.ndarray:
        return self._com_velocity

    def frame_velocity(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Linear (3,) and angular (3,) velocity of a frame, world axes."""
        self._check_motion()
        return self._frame(frame)[3]

    def frame_drift(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Classical linear (3,) and angular (3,) acceleration of a frame at zero joint acceleration."""
        self._check_motion()
        return self._frame(frame)[4]

    def com_drift(self) -> np.ndarray:
        return self._com_drift

    def heading(self) -> Heading:
        """The base heading psi = atan2(R10, R00) and its rate terms.

        With the base x-axis r0 = (a, b, c) and r0_dot = w x r0: psi_dot = g . w,
        g = (-c a, -c b, rho^2) / rho^2, rho^2 = a^2 + b^2; the drift is
        psi_ddot = g_dot . w at zero joint acceleration (the base's angular drift is zero),
        and J_psi = g^T J_w is g^T R on the free flyer's angular columns.
        """
        self._check_motion()
        h0, h1, rate, drift, g3, g4, g5 = self._heading.tolist()
        return Heading((h0, h1), rate, drift, (g3, g4, g5))
