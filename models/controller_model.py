"""The controller's model: Pinocchio, built from the rigid-wheel MJCF.

Pinocchio reads the same generated source as MuJoCo (rollers folded into the
wheels). It does not import MJCF equalities, so the hip-thorax wire is not in
this model: the controller adds J_biart itself. Joint names follow docs/design.md
section 2; frames `hand` and `imu` come from the MJCF sites.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from models.errors import ModelError
from models.joints import ACTUATED_JOINTS, ARM_JOINTS, HOME_JOINTS, WHEEL_JOINTS
from models.parameters import DEFAULT_PARAMETERS, load_parameters
from models.paths import MJCF_DIR, ROBOT_FILES


@dataclass(frozen=True)
class Wheel:
    """An omni wheel as the rolling constraint sees it.

    joint_id: Pinocchio joint index; v_index: its velocity index.
    center: (3,) m, wheel centre in the joint frame (the joint origin, zeros).
    axle: (3,) unit axle in the joint frame; positive spin is about +axle.
    radius: m, rolling radius.
    """

    name: str
    joint_id: int
    v_index: int
    center: np.ndarray
    axle: np.ndarray
    radius: float


@dataclass(frozen=True)
class ControllerModel:
    """Pinocchio model of Dreamer with the indices the controller needs.

    nq = 20, nv = 19: free flyer (7 / 6), wheels (3), waist, hip, thorax, arm (7).
    actuated_v: (12,) velocity indices in ACTUATED_JOINTS order.
    torque_limits: (12,) N m, the drives' limits in the same order.
    support_frame: the centroid of the three wheel contact points, a frame of the
    base (each contact point, wheel centre - r n with n the base z-axis, is fixed
    in the base frame, whatever the wheels' spin).
    """

    model: pin.Model
    wheels: tuple[Wheel, ...]
    hand_frame: int
    imu_frame: int
    support_frame: int
    actuated_joints: tuple[str, ...]
    actuated_v: np.ndarray
    hip_v: int
    thorax_v: int
    torque_limits: np.ndarray
    source: Path

    def v_index(self, joint: str) -> int:
        """The first index of a joint in v (nv,)."""
        return int(self.model.idx_vs[self.model.getJointId(joint)])

    def q_index(self, joint: str) -> int:
        """The first index of a joint in q (nq,)."""
        return int(self.model.idx_qs[self.model.getJointId(joint)])

    def neutral(self) -> np.ndarray:
        """Home configuration q (20,): base at the origin on the floor, joints at HOME_JOINTS (the MJCF keyframe)."""
        q = pin.neutral(self.model)
        q[2] = self.wheels[0].radius
        for joint, value in HOME_JOINTS.items():
            q[self.q_index(joint)] = value
        return q


def build_controller_model(source: Path | None = None, parameters: Path = DEFAULT_PARAMETERS) -> ControllerModel:
    """Load the rigid-wheel MJCF into Pinocchio and collect the controller's indices."""
    source = source or MJCF_DIR / ROBOT_FILES["rigid"]
    if not source.exists():
        raise ModelError(f"controller model source {source} is missing: run `python -m models.build`")
    model = pin.buildModelFromMJCF(str(source))
    names = list(model.names)
    expected = ["universe", "root", *WHEEL_JOINTS, "waist", "hip", "thorax", *ARM_JOINTS]
    if names != expected:
        raise ModelError(f"controller model joints {names}: expected {expected}")
    p = load_parameters(parameters)
    wheels = tuple(
        Wheel(
            name=name,
            joint_id=model.getJointId(name),
            v_index=int(model.idx_vs[model.getJointId(name)]),
            center=np.zeros(3),
            axle=np.array([0.0, 0.0, 1.0]),  # the builder puts each wheel's axle on its joint z
            radius=p.base.wheel_radius,
        )
        for name in WHEEL_JOINTS
    )
    limits = p.torque_limits()
    for frame in ("hand", "imu"):
        if not model.existFrame(frame):
            raise ModelError(f"controller model has no frame {frame!r}")
    root = model.getJointId("root")
    if any(model.parents[w.joint_id] != root for w in wheels):
        raise ModelError("controller model: every wheel joint must hang from the root joint")
    centroid = np.mean([model.jointPlacements[w.joint_id].translation for w in wheels], axis=0)
    centroid[2] -= np.mean([w.radius for w in wheels])
    support_frame = model.addFrame(
        pin.Frame("support_centre", root, model.getFrameId("root"), pin.SE3(np.eye(3), centroid), pin.OP_FRAME)
    )
    return ControllerModel(
        model=model,
        wheels=wheels,
        hand_frame=model.getFrameId("hand"),
        imu_frame=model.getFrameId("imu"),
        support_frame=support_frame,
        actuated_joints=ACTUATED_JOINTS,
        actuated_v=np.array([model.idx_vs[model.getJointId(j)] for j in ACTUATED_JOINTS]),
        hip_v=int(model.idx_vs[model.getJointId("hip")]),
        thorax_v=int(model.idx_vs[model.getJointId("thorax")]),
        torque_limits=np.array([limits[j] for j in ACTUATED_JOINTS]),
        source=source,
    )
