"""Builds Dreamer's MJCF from `Parameters`: the only writer of models/mjcf/.

Two wheel variants come from the same code path:
- "rollers": the simulation model; each omni wheel carries a double row of
  passive capsule rollers that touch the ground.
- "rigid": the controller's source; rollers removed and their mass and inertia
  folded exactly into the wheel, no contact geometry on the wheels. Pinocchio
  builds the controller model from it, and MuJoCo compiles it to check that both
  engines agree.

Conventions: the base frame's origin lies in the wheel-axle plane, x forward,
z up; every upper-body joint frame is parallel to its parent's (the source's
rpy are all zero).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from models.joints import ACTUATED_JOINTS, HOME_JOINTS
from models.parameters import Link, Parameters

WheelVariant = Literal["rollers", "rigid"]

_MATERIALS = {
    "chassis": "0.22 0.23 0.25 1",
    "hub": "0.6 0.62 0.65 1",
    "roller": "0.95 0.45 0.1 1",
    "torso": "0.12 0.35 0.7 1",
    "arm": "0.78 0.8 0.83 1",
    "hand": "0.9 0.75 0.6 1",
    "head": "0.95 0.95 0.95 1",
    "eye": "0.05 0.05 0.08 1",
}


def fmt(*values: float) -> str:
    """Numbers as MJCF text, exact enough that re-parsing changes nothing that matters."""
    return " ".join(f"{0.0 if v == 0 else v:.12g}" for v in values)


def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (3, 3)."""
    w = math.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def _frame_with_z(z_axis: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) whose third column is z_axis and first is x_hint made orthogonal."""
    z = z_axis / np.linalg.norm(z_axis)
    x = x_hint - z * (x_hint @ z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


@dataclass(frozen=True)
class WheelLayout:
    """Where wheel i sits, in the base frame (m), and its unit axle (radial)."""

    center: np.ndarray  # (3,)
    axle: np.ndarray  # (3,)
    rotation: np.ndarray  # (3, 3), wheel body frame in the base frame; its z is the axle


@dataclass(frozen=True)
class RollerLayout:
    """A roller in its wheel's frame: centre (3,) m and rotation (3, 3) whose z is its axis."""

    center: np.ndarray
    rotation: np.ndarray
    half_length: float  # m, of the capsule's cylindrical part


def wheel_layouts(p: Parameters) -> tuple[WheelLayout, ...]:
    """Each wheel's centre and radial axle (3,) m in the base frame, and its body frame, from p.base.wheel_angles."""
    out = []
    for a in p.base.wheel_angles:
        axle = np.array([math.cos(a), math.sin(a), 0.0])
        out.append(
            WheelLayout(
                center=p.base.wheel_center_radius * axle,
                axle=axle,
                rotation=_frame_with_z(axle, np.array([0.0, 0.0, 1.0])),
            )
        )
    return tuple(out)


def roller_layouts(p: Parameters) -> tuple[RollerLayout, ...]:
    """Rollers of one wheel, both rows; row 2 is turned by half a roller pitch.

    With 2 x n rollers the ground sees a roller every pi/n. A capsule whose axis
    sits at d = R - r from the wheel centre and whose cylinder has half-length
    h = d tan(pi / (4 n)) gives the same support height (d + r) at its middle
    and where the next row takes over, so the rolling radius ripples by only
    d (1/cos(pi/(4n)) - 1) (0.7 mm for Dreamer's numbers).
    """
    r = p.rollers
    n = r.per_row
    d = p.base.wheel_radius - r.radius
    half_length = d * math.tan(math.pi / (4 * n))
    out = []
    for row, side in enumerate((1.0, -1.0)):
        for k in range(n):
            beta = 2 * math.pi * k / n + row * math.pi / n
            radial = np.array([math.cos(beta), math.sin(beta), 0.0])
            tangent = np.array([-math.sin(beta), math.cos(beta), 0.0])
            out.append(
                RollerLayout(
                    center=d * radial + np.array([0.0, 0.0, side * r.row_offset]),
                    rotation=_frame_with_z(tangent, radial),
                    half_length=half_length,
                )
            )
    return tuple(out)


def rolling_radius_ripple(p: Parameters) -> float:
    """Peak-to-peak ripple (m) of the height of the wheel centre over a flat floor."""
    d = p.base.wheel_radius - p.rollers.radius
    return d * (1 / math.cos(math.pi / (4 * p.rollers.per_row)) - 1)


def _roller_inertia(p: Parameters, half_length: float) -> np.ndarray:
    """Diagonal inertia (3,) kg m^2 of a roller about its COM, axis along z.

    Approximated as a solid capsule (a sphere stretched by a cylinder); only its
    order of magnitude matters for the rollers' own spin.
    """
    m, r = p.rollers.mass, p.rollers.radius
    axial = 0.4 * m * r**2
    transverse = axial + m * half_length**2 / 3
    return np.array([transverse, transverse, axial])


def _hub_inertia(p: Parameters, hub_mass: float) -> np.ndarray:
    r, t = p.rollers.hub_radius, 2 * p.rollers.row_offset + 2 * p.rollers.radius
    return np.array([hub_mass * (r**2 / 4 + t**2 / 12)] * 2 + [hub_mass * r**2 / 2])


def folded_wheel_inertia(p: Parameters) -> tuple[float, np.ndarray, np.ndarray]:
    """Hub plus all rollers as one rigid body: mass (kg), COM (3,) m, inertia (3, 3) about it."""
    hub_mass = p.base.wheel_mass - p.rollers.mass * len(roller_layouts(p))
    bodies = [(hub_mass, np.zeros(3), np.diag(_hub_inertia(p, hub_mass)))]
    for roller in roller_layouts(p):
        local = np.diag(_roller_inertia(p, roller.half_length))
        bodies.append((p.rollers.mass, roller.center, roller.rotation @ local @ roller.rotation.T))
    mass = sum(m for m, _, _ in bodies)
    com = sum(m * c for m, c, _ in bodies) / mass
    inertia = np.zeros((3, 3))
    for m, c, i in bodies:
        r = c - com
        inertia += i + m * (r @ r * np.eye(3) - np.outer(r, r))
    return mass, com, inertia


def _full_inertia(i: np.ndarray) -> str:
    return fmt(i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2])


def _sub(parent: ET.Element, tag: str, **attrs: str) -> ET.Element:
    return ET.SubElement(parent, tag, {k.rstrip("_"): v for k, v in attrs.items()})


def _visual(body: ET.Element, material: str, **attrs: str) -> None:
    _sub(body, "geom", class_="visual", material=material, **attrs)


def _add_wheel(base: ET.Element, p: Parameters, index: int, layout: WheelLayout, variant: WheelVariant) -> None:
    name = f"wheel_{index + 1}"
    body = _sub(
        base, "body", name=f"{name}_link", pos=fmt(*layout.center),
        quat=fmt(*_quat_from_matrix(layout.rotation)),
    )  # fmt: skip
    _sub(body, "joint", name=name, type="hinge", axis="0 0 1", damping=fmt(p.drives.wheel_viscous_damping))
    hub_mass = p.base.wheel_mass - p.rollers.mass * len(roller_layouts(p))
    half_width = p.rollers.row_offset + p.rollers.radius
    _visual(body, "hub", type="cylinder", size=fmt(p.rollers.hub_radius, half_width * 0.8))
    _visual(body, "chassis", type="box", size=fmt(p.rollers.hub_radius * 0.9, 0.012, half_width * 0.85))
    if variant == "rigid":
        mass, com, inertia = folded_wheel_inertia(p)
        _sub(body, "inertial", pos=fmt(*com), mass=fmt(mass), fullinertia=_full_inertia(inertia))
        # The rim as one visual torus-like cylinder; contacts are the constraint code's job.
        _visual(body, "roller", type="cylinder", size=fmt(p.base.wheel_radius, half_width), rgba="0.95 0.45 0.1 0.35")
        return
    _sub(body, "inertial", pos="0 0 0", mass=fmt(hub_mass), diaginertia=fmt(*_hub_inertia(p, hub_mass)))
    for k, roller in enumerate(roller_layouts(p)):
        rb = _sub(
            body, "body", name=f"{name}_roller_{k}", pos=fmt(*roller.center),
            quat=fmt(*_quat_from_matrix(roller.rotation)),
        )  # fmt: skip
        _sub(
            rb, "joint", name=f"{name}_roller_{k}", type="hinge", axis="0 0 1",
            damping=fmt(p.rollers.damping), armature=fmt(p.rollers.armature),
        )  # fmt: skip
        _sub(
            rb,
            "inertial",
            pos="0 0 0",
            mass=fmt(p.rollers.mass),
            diaginertia=fmt(*_roller_inertia(p, roller.half_length)),
        )
        _sub(rb, "geom", class_="roller", type="capsule", size=fmt(p.rollers.radius, roller.half_length))


def _inertial(body: ET.Element, link: Link) -> None:
    ixx, iyy, izz, ixy, ixz, iyz = link.inertia
    _sub(body, "inertial", pos=fmt(*link.com), mass=fmt(link.mass), fullinertia=fmt(ixx, iyy, izz, ixy, ixz, iyz))


def _segment(body: ET.Element, material: str, start: np.ndarray, end: np.ndarray, radius: float) -> None:
    if np.linalg.norm(end - start) > 1e-6:
        _visual(body, material, type="capsule", fromto=fmt(*start, *end), size=fmt(radius))


def _add_upper_body(base: ET.Element, p: Parameters) -> dict[str, ET.Element]:
    """The torso, arm and head chains; returns the bodies by link name."""
    bodies: dict[str, ET.Element] = {"base": base}
    links = p.torso + p.arm + p.head
    children: dict[str, list[Link]] = {}
    for link in links:
        children.setdefault(link.parent, []).append(link)
    mount = np.array([0.0, 0.0, p.base.torso_mount_height])
    material = {**dict.fromkeys(("waist", "hip", "thorax"), "torso"), "palm": "hand"}
    for link in links:
        parent = bodies[link.parent]
        origin = np.array(link.origin) + (mount if link.parent == "base" else 0.0)
        body_name = f"{link.name}_link" if link.axis is not None else link.name
        body = _sub(parent, "body", name=body_name, pos=fmt(*origin))
        bodies[link.name] = body
        if link.inertia_filled:
            body.append(
                ET.Comment(" ASSUMPTION: the source gives zero inertia here (a gap); filled with 1e-5 kg m^2. ")
            )
        if link.axis is not None:
            _sub(body, "joint", name=link.name, type="hinge", axis=fmt(*link.axis), range=fmt(link.lower, link.upper))
        _inertial(body, link)
        mat = material.get(link.name, "head" if link in p.head else "arm")
        # A capsule to each child joint makes the chain read as limbs.
        for child in children.get(link.name, []):
            _segment(body, mat, np.zeros(3), np.array(child.origin), 0.045 if mat == "torso" else 0.035)
    thorax, hip, waist = bodies["thorax"], bodies["hip"], bodies["waist"]
    _visual(waist, "torso", type="cylinder", size="0.09 0.04", pos="0 0 -0.05")
    _visual(hip, "torso", type="box", size="0.07 0.1 0.05", pos="0 0 0.05")
    _visual(thorax, "torso", type="box", size="0.1 0.15 0.13", pos="0.0 0.0 0.15")
    _visual(bodies["palm"], "hand", type="box", size="0.025 0.045 0.05", pos="0 0 -0.05")
    _visual(bodies["palm"], "hand", type="capsule", fromto="0.03 0 -0.03 0.04 0 -0.08", size="0.012")
    head = bodies[p.head[-1].name]
    _visual(head, "head", type="sphere", size="0.11", pos="0.02 0 0.06")
    for y in (-0.04, 0.04):
        _visual(head, "eye", type="sphere", size="0.022", pos=fmt(0.115, y, 0.075))
    _sub(bodies["palm"], "site", name="hand", pos=fmt(*p.hand_site), size="0.015", rgba="1 0.2 0.2 1")
    return bodies


def build_robot(p: Parameters, variant: WheelVariant) -> ET.Element:
    """The robot as a complete <mujoco> element, with a "home" keyframe (no terrain)."""
    root = ET.Element("mujoco", model=f"dreamer_{variant}")
    root.append(ET.Comment(f" GENERATED by `python -m models.build` from {p.source.name}; do not edit. "))
    _sub(root, "compiler", angle="radian", autolimits="true", inertiafromgeom="false")
    _sub(root, "option", timestep=fmt(p.timestep), integrator=p.integrator, cone=p.cone,
         noslip_iterations=str(p.noslip_iterations))  # fmt: skip
    defaults = _sub(root, "default")
    vis = _sub(defaults, "default", class_="visual")
    _sub(vis, "geom", contype="0", conaffinity="0", group="1", density="0")
    roller = _sub(defaults, "default", class_="roller")
    # Rollers collide with the terrain only (conaffinity 0: not with each other).
    _sub(roller, "geom", contype="1", conaffinity="0", condim="3", group="0",
         friction=fmt(p.contact.friction, 0.005, 0.0001), solref=fmt(*p.contact.solref), material="roller")  # fmt: skip
    asset = _sub(root, "asset")
    for name, rgba in _MATERIALS.items():
        _sub(asset, "material", name=name, rgba=rgba)

    world = _sub(root, "worldbody")
    b = p.base
    base = _sub(world, "body", name="base", pos=fmt(0, 0, b.wheel_radius))
    base.append(ET.Comment(
        f" ASSUMPTION: no public description of Dreamer's base exists. Only the wheel triangle"
        f" (centre radius {b.wheel_center_radius} m, Trikey) is published; chassis mass {b.chassis_mass} kg"
        f" and shape, wheel radius {b.wheel_radius} m, wheel mass {b.wheel_mass} kg, torso mount height"
        f" {b.torso_mount_height} m, wheel torque limit {b.wheel_torque_limit} N m and the rollers are assumed. "
    ))  # fmt: skip
    _sub(base, "freejoint", name="root")
    ixx = b.chassis_mass * (3 * b.chassis_radius**2 + (2 * b.chassis_half_height) ** 2) / 12
    _sub(base, "inertial", pos=fmt(*b.chassis_com_xy, b.chassis_com_z), mass=fmt(b.chassis_mass),
         diaginertia=fmt(ixx, ixx, b.chassis_mass * b.chassis_radius**2 / 2))  # fmt: skip
    # The chassis disc collides with the terrain, so that tipping shows as a contact.
    _sub(base, "geom", name="chassis", type="cylinder", size=fmt(b.chassis_radius, b.chassis_half_height),
         pos=fmt(0, 0, b.chassis_center_z), material="chassis", contype="1", conaffinity="0", condim="3")  # fmt: skip
    _segment(
        base, "chassis", np.array([0, 0, b.chassis_center_z]), np.array([0, 0, b.torso_mount_height]), b.column_radius
    )
    _visual(base, "hub", type="cylinder", size=fmt(0.12, 0.01), pos=fmt(0, 0, b.torso_mount_height))
    _sub(base, "site", name="imu", pos=fmt(0, 0, b.imu_z), size="0.02", rgba="0.2 1 0.2 1")
    for i, layout in enumerate(wheel_layouts(p)):
        _add_wheel(base, p, i, layout, variant)
    _add_upper_body(base, p)

    equality = _sub(root, "equality")
    # The steel wire: thorax = hip, as a stiff joint equality (Pinocchio ignores it;
    # the controller adds J_biart itself).
    _sub(equality, "joint", name="biarticular_wire", joint1="thorax", joint2="hip", polycoef="0 1 0 0 0",
         solref=fmt(*p.contact.wire_solref), solimp="0.999 0.9999 0.001")  # fmt: skip
    # Brakes: one joint lock each, off here; models.brakes engages them at run time.
    for joint in p.drives.braked_joints:
        _sub(equality, "joint", name=f"brake_{joint}", joint1=joint, polycoef="0 0 0 0 0", active="false",
             solref=fmt(*p.contact.brake_solref), solimp="0.999 0.9999 0.001")  # fmt: skip

    actuator = _sub(root, "actuator")
    limits = p.torque_limits()
    for joint in ACTUATED_JOINTS:
        _sub(actuator, "motor", name=joint, joint=joint, ctrlrange=fmt(-limits[joint], limits[joint]))

    sensor = _sub(root, "sensor")
    _sub(sensor, "framequat", name="imu_quat", objtype="site", objname="imu")
    _sub(sensor, "gyro", name="imu_gyro", site="imu")
    _sub(sensor, "accelerometer", name="imu_accel", site="imu")
    _add_home_key(root)
    return root


def _add_home_key(root: ET.Element) -> None:
    # The keyframe needs every qpos entry in MuJoCo's order: let MuJoCo say it.
    model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    qpos = model.qpos0.copy()
    for joint, value in HOME_JOINTS.items():
        qpos[model.jnt_qposadr[model.joint(joint).id]] = value
    _sub(_sub(root, "keyframe"), "key", name="home", qpos=fmt(*qpos))


def to_text(root: ET.Element) -> str:
    """The MJCF text of an element tree, indented two spaces, with a final newline (indents `root` in place)."""
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"
