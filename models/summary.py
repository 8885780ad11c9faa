"""A printable summary of the model: masses by part, joints and limits, sizes, scenes."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco

import models
from models.controller_model import build_controller_model
from models.joints import ACTUATED_JOINTS, ARM_JOINTS, WHEEL_JOINTS


@dataclass(frozen=True)
class JointRow:
    """One joint of the summary: its range (rad, None if unlimited) and drive torque limit (N m)."""

    name: str
    lower: float | None  # rad, None if unlimited
    upper: float | None
    effort: float | None  # N m, None if not actuated
    actuated: bool


@dataclass(frozen=True)
class ModelSummary:
    """The model in numbers: mass by part, the joints, each model's (nq, nv), and each scene's MJCF path."""

    part_masses: dict[str, float]  # kg
    total_mass: float  # kg
    joints: tuple[JointRow, ...]
    sizes: dict[str, tuple[int, int]]  # engine/variant -> (nq, nv)
    scenes: dict[str, str]  # name -> MJCF path


def _part(body_name: str) -> str:
    if body_name == "base":
        return "chassis"
    if body_name.startswith("wheel_"):
        return "wheels (hubs + rollers)"
    if body_name in ("waist_link", "hip_link", "thorax_link"):
        return "torso"
    if body_name.startswith("arm_"):
        return "arm"
    if body_name == "palm":
        return "hand"
    return "head"


def model_summary() -> ModelSummary:
    """The summary of the generated models: masses and joints of the roller (simulation) MJCF, sizes of it, of the
    rigid-wheel MJCF and of the controller's Pinocchio model."""
    sim = mujoco.MjModel.from_xml_path(str(models.robot_path("rollers")))
    rigid = mujoco.MjModel.from_xml_path(str(models.robot_path("rigid")))
    controller = build_controller_model().model
    parts: dict[str, float] = {}
    for b in range(1, sim.nbody):
        name = _part(sim.body(b).name)
        parts[name] = parts.get(name, 0.0) + float(sim.body_mass[b])
    joints = []
    for name in [*WHEEL_JOINTS, "waist", "hip", "thorax", *ARM_JOINTS]:
        j = sim.joint(name)
        limited = bool(sim.jnt_limited[j.id])
        effort = None
        if name in ACTUATED_JOINTS:
            effort = float(sim.actuator_ctrlrange[sim.actuator(name).id, 1])
        joints.append(
            JointRow(
                name=name,
                lower=float(sim.jnt_range[j.id, 0]) if limited else None,
                upper=float(sim.jnt_range[j.id, 1]) if limited else None,
                effort=effort,
                actuated=name in ACTUATED_JOINTS,
            )
        )
    return ModelSummary(
        part_masses=parts,
        total_mass=sum(parts.values()),
        joints=tuple(joints),
        sizes={
            "MuJoCo, rollers (simulation)": (sim.nq, sim.nv),
            "MuJoCo, rigid wheels": (rigid.nq, rigid.nv),
            "Pinocchio (controller)": (controller.nq, controller.nv),
        },
        scenes={name: str(models.scene_path(name)) for name in models.SCENE_NAMES},
    )


def format_summary(s: ModelSummary) -> str:
    """The summary as printable text."""
    lines = ["Dreamer model", "", "Mass by part (kg):"]
    lines += [f"  {part:<26}{mass:8.3f}" for part, mass in s.part_masses.items()]
    lines += [f"  {'total':<26}{s.total_mass:8.3f}", "", "Joints (rad, N m):"]
    for j in s.joints:
        limits = "unlimited" if j.lower is None else f"[{j.lower:+.4f}, {j.upper:+.4f}]"
        drive = f"drive +-{j.effort:g}" if j.actuated else "passive (wire: thorax = hip)"
        lines.append(f"  {j.name:<8}{limits:<20}{drive}")
    lines += ["", "Sizes (nq, nv):"]
    lines += [f"  {name:<32}{nq:3d} {nv:3d}" for name, (nq, nv) in s.sizes.items()]
    lines += ["", "Scenes:"]
    lines += [f"  {name:<8}{path}" for name, path in s.scenes.items()]
    return "\n".join(lines)
