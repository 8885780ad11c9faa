"""Conversions between MuJoCo (qpos, qvel) and Pinocchio (q, v).

The free joint differs in both engines:
- position: MuJoCo quaternion (w, x, y, z), Pinocchio (x, y, z, w);
- velocity: MuJoCo = [world linear velocity of the body origin, body angular
  velocity], Pinocchio = [body linear, body angular], so v_pin = diag(R^T, I) v_mj.
Hinges are matched by name; MuJoCo joints that Pinocchio lacks (the rollers)
are left untouched when writing back.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np
import pinocchio as pin

from models.errors import ModelError
from models.joints import ACTUATED_JOINTS


class ActuatedAddresses(NamedTuple):
    """Where the 12 actuated joints (ACTUATED_JOINTS order) live in a MuJoCo model:
    qpos (12,), qvel (12,) and actuator (12,) indices."""

    qpos: np.ndarray
    qvel: np.ndarray
    actuator: np.ndarray


def actuated_addresses(model: mujoco.MjModel) -> ActuatedAddresses:
    """Where the 12 actuated joints, and their actuators of the same names, live in `model`."""
    joints = [model.joint(j) for j in ACTUATED_JOINTS]
    return ActuatedAddresses(
        np.array([model.jnt_qposadr[j.id] for j in joints]),
        np.array([model.jnt_dofadr[j.id] for j in joints]),
        np.array([model.actuator(j).id for j in ACTUATED_JOINTS]),
    )


def _quat_wxyz_to_matrix(quat: np.ndarray) -> np.ndarray:
    w, x, y, z = quat
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


class StateMap:
    """Index maps between one MuJoCo model and one Pinocchio model of the same robot."""

    def __init__(self, mj_model: mujoco.MjModel, pin_model: pin.Model, root: str = "root") -> None:
        root_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, root)
        if root_id < 0 or mj_model.jnt_type[root_id] != mujoco.mjtJoint.mjJNT_FREE:
            raise ModelError(f"MuJoCo model has no free joint named {root!r}")
        self.mj_root_q = int(mj_model.jnt_qposadr[root_id])
        self.mj_root_v = int(mj_model.jnt_dofadr[root_id])
        if pin_model.names[1] != root or pin_model.nq - pin_model.nv != 1:
            raise ModelError(f"Pinocchio model's first joint is {pin_model.names[1]!r}, expected free {root!r}")
        self.nq, self.nv = pin_model.nq, pin_model.nv
        mj_q, mj_v, pin_q, pin_v = [], [], [], []
        for jid in range(2, pin_model.njoints):
            name = pin_model.names[jid]
            mid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if mid < 0:
                raise ModelError(f"joint {name!r} is in Pinocchio's model but not in MuJoCo's")
            mj_q.append(mj_model.jnt_qposadr[mid])
            mj_v.append(mj_model.jnt_dofadr[mid])
            pin_q.append(pin_model.idx_qs[jid])
            pin_v.append(pin_model.idx_vs[jid])
        self.mj_hinge_q, self.mj_hinge_v = np.array(mj_q), np.array(mj_v)
        self.pin_hinge_q, self.pin_hinge_v = np.array(pin_q), np.array(pin_v)

    def q_to_pin(self, qpos: np.ndarray) -> np.ndarray:
        """Pinocchio q (nq,) from MuJoCo qpos."""
        q = np.empty(self.nq)
        r = self.mj_root_q
        q[0:3] = qpos[r : r + 3]
        q[3:6] = qpos[r + 4 : r + 7]
        q[6] = qpos[r + 3]
        q[self.pin_hinge_q] = qpos[self.mj_hinge_q]
        return q

    def v_to_pin(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Pinocchio v (nv,) from MuJoCo qpos and qvel."""
        v = np.empty(self.nv)
        rot = _quat_wxyz_to_matrix(qpos[self.mj_root_q + 3 : self.mj_root_q + 7])
        r = self.mj_root_v
        v[0:3] = rot.T @ qvel[r : r + 3]
        v[3:6] = qvel[r + 3 : r + 6]
        v[self.pin_hinge_v] = qvel[self.mj_hinge_v]
        return v

    def q_to_mj(self, q: np.ndarray, qpos: np.ndarray) -> None:
        """Write Pinocchio q into MuJoCo qpos in place (other joints untouched)."""
        r = self.mj_root_q
        qpos[r : r + 3] = q[0:3]
        qpos[r + 3] = q[6]
        qpos[r + 4 : r + 7] = q[3:6]
        qpos[self.mj_hinge_q] = q[self.pin_hinge_q]

    def v_to_mj(self, q: np.ndarray, v: np.ndarray, qvel: np.ndarray) -> None:
        """Write Pinocchio v (at configuration q) into MuJoCo qvel in place."""
        rot = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
        r = self.mj_root_v
        qvel[r : r + 3] = rot @ v[0:3]
        qvel[r + 3 : r + 6] = v[3:6]
        qvel[self.mj_hinge_v] = v[self.pin_hinge_v]

    def velocity_jacobian(self, q: np.ndarray) -> np.ndarray:
        """T (nv, nv) with v_mj = T v_pin on the joints both models share."""
        t = np.eye(self.nv)
        t[0:3, 0:3] = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
        return t
