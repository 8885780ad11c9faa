"""Kinematics and dynamics of the controller model at one state, computed once per tick.

`update(q, v)` runs every Pinocchio pass the tick needs (the estimator needs
nothing of it to reconstruct the velocity: control_core.constraints).
All Jacobians are (rows, nv) in Pinocchio's velocity coordinates; frame
quantities are LOCAL_WORLD_ALIGNED (origin at the point, axes of the world).
"Drift" means the classical acceleration at zero joint acceleration: J_dot v.

The passes run in compiled code (control_core/_dynamics.cpp, Pinocchio's C++
API on a copy of the model built here; control_core.kernels can select its numpy
reference instead) that writes every term into one block of doubles; the
accessors below are read-only numpy views of it, valid until the next update.
Only the base (the free flyer's origin), the hand, the support centre and the
IMU are tracked frames.
"""

import math

import numpy as np
import pinocchio as pin

from control_core import _dynamics
from control_core.errors import ControlError
from control_core.kernels import kernels
from models.controller_model import ControllerModel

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
        self._ws = kernels().Workspace(
            _joint_rows(model), np.array(frames, dtype=float), np.array(model.gravity.linear), np.array(model.armature)
        )
        views = self._ws.views
        # A (nv, nv) kg / kg m^2 and b + g (nv,) N / N m.
        self.mass, self.bias = views["mass"], views["bias"]
        self._com, self._com_velocity, self._com_drift = views["com"], views["com_velocity"], views["com_drift"]
        self._com_jacobian = views["com_jacobian"]
        self._base_velocity = views["base_motion"][:3]  # then its angular velocity and drift (3 each)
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

    def base_velocity(self) -> np.ndarray:
        """The base origin's velocity (3,) m/s, world axes (not valid after update_positions: ControlError)."""
        self._check_motion()
        return self._base_velocity

    def _check_motion(self) -> None:
        if not self._motion_valid:
            raise ControlError("Jacobians and motion terms after update_positions(): call update(q, v) first")

    def task_state(self, kind: int, dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A compiled task's x (dim,), J (dim, nv) and drift (dim,), new arrays (kind: _dynamics.TASK_*)."""
        self._check_motion()
        nv = self.nv
        out = np.empty(dim * (nv + 2))  # J, x, drift: each C-contiguous, as the level loop reads them
        self._ws.task(kind, out)
        return out[dim * nv : dim * (nv + 1)], out[: dim * nv].reshape(dim, nv), out[dim * (nv + 1) :]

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
        """World position (3,) of the base origin, m."""
        return self._position

    def _frame(self, frame: int) -> tuple:
        terms = self._frames.get(frame)
        if terms is None:
            names = [self.model.frames[f].name for f in self._tracked]
            raise ControlError(f"frame {self.model.frames[frame].name!r} is not tracked: only {names} are")
        return terms

    def frame_position(self, frame: int) -> np.ndarray:
        """World position (3,) of a tracked frame's origin, m (ControlError for an untracked frame)."""
        return self._frame(frame)[0]

    def frame_jacobian(self, frame: int) -> np.ndarray:
        """(6, nv): linear rows then angular rows, at the frame origin, world axes."""
        self._check_motion()
        return self._frame(frame)[2]

    def com(self) -> np.ndarray:
        """The whole-robot COM (3,), world, m (valid after update_positions too)."""
        return self._com

    def com_jacobian(self) -> np.ndarray:
        """(3, nv)."""
        return self._com_jacobian

    def com_velocity(self) -> np.ndarray:
        """The COM's velocity (3,) m/s, world axes (stale after update_positions)."""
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
        """The COM's acceleration (3,) m/s^2 at zero joint acceleration, world axes (stale after update_positions)."""
        return self._com_drift
