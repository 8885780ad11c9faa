"""Dreamer's parameters, loaded and validated from `dreamer_parameters.toml`.

Everything the model builder needs passes through here once, at load, so that
the builder can trust its inputs. Units are SI (m, kg, kg m^2, rad, N m).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.errors import ParameterError
from models.joints import ACTUATED_JOINTS

DEFAULT_PARAMETERS = Path(__file__).with_name("dreamer_parameters.toml")

# The source marks gaps in its inertia data with zeros; MuJoCo needs a positive
# definite inertia on every moving body, so such gaps get this isotropic value.
INERTIA_GAP_FILL = 1e-5  # kg m^2


@dataclass(frozen=True)
class Link:
    """A rigid link and, unless `axis` is None, the revolute joint that moves it.

    origin: (3,) m, joint (or fixed mount) position in the parent joint frame.
    axis: (3,) unit vector in the link frame, or None for a rigidly mounted link.
    lower, upper: rad, joint range; effort: N m, drive torque limit (0 if none).
    com: (3,) m, centre of mass in the link frame.
    inertia: (6,) kg m^2 about the COM, (ixx, iyy, izz, ixy, ixz, iyz).
    inertia_filled: True if the source gave zeros and INERTIA_GAP_FILL was used.
    """

    name: str
    parent: str
    origin: tuple[float, float, float]
    axis: tuple[float, float, float] | None
    lower: float
    upper: float
    effort: float
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float, float, float, float]
    inertia_filled: bool


@dataclass(frozen=True)
class Base:
    """The holonomic base (all but the triangle are assumptions).

    Wheel i sits at wheel_center_radius * (cos a_i, sin a_i, 0) in the base
    frame, whose origin lies in the wheel-axle plane; its axle is radial.
    """

    wheel_count: int
    wheel_center_radius: float  # m
    wheel_angles: tuple[float, ...]  # rad
    wheel_radius: float  # m
    chassis_mass: float  # kg
    wheel_mass: float  # kg, hub + rollers
    torso_mount_height: float  # m, pan plate above the axle plane
    wheel_torque_limit: float  # N m
    chassis_radius: float  # m
    chassis_half_height: float  # m
    chassis_center_z: float  # m
    chassis_com_z: float  # m
    chassis_com_xy: tuple[float, float]  # m, ballast offset
    column_radius: float  # m
    imu_z: float  # m


@dataclass(frozen=True)
class Rollers:
    """The passive rollers of one wheel: `rows` rows of `per_row` capsules of `radius`, each row `row_offset` from the
    wheel's mid-plane along the axle; mass, bearing damping and armature per roller; hub_radius: the hub's visual
    radius, whose disc gives the hub's inertia."""

    per_row: int
    rows: int
    radius: float  # m
    row_offset: float  # m
    mass: float  # kg, each
    damping: float  # N m s/rad
    armature: float  # kg m^2
    hub_radius: float  # m


@dataclass(frozen=True)
class Drives:
    """What a disabled drive does: the joints that hold on brakes, the arm's dynamic-braking damping, and the wheels'
    viscous losses (always present)."""

    braked_joints: tuple[str, ...]
    arm_dynamic_braking_damping: float  # N m s/rad
    wheel_viscous_damping: float  # N m s/rad


@dataclass(frozen=True)
class Contact:
    """Contact and equality softness: the rollers' sliding friction and MuJoCo solrefs (time constant s, damping ratio)
    of the floor contacts, the hip-thorax wire and a locked brake."""

    friction: float
    solref: tuple[float, float]  # (s, -)
    wire_solref: tuple[float, float]
    brake_solref: tuple[float, float]


@dataclass(frozen=True)
class Parameters:
    """All of Dreamer's numbers. Links are in kinematic order (parents first)."""

    base: Base
    torso: tuple[Link, ...]  # waist, hip, thorax
    arm: tuple[Link, ...]  # arm_j0 .. arm_j6, palm (rigid)
    head: tuple[Link, ...]  # rigid head chain
    rollers: Rollers
    drives: Drives
    contact: Contact
    hand_site: tuple[float, float, float]  # m, in the palm frame
    timestep: float  # s
    integrator: str
    cone: str
    noslip_iterations: int
    source: Path

    def torque_limits(self) -> dict[str, float]:
        """N m by joint name: the wheels' drive limit and each torso and arm joint's effort."""
        limits = {f"wheel_{i + 1}": self.base.wheel_torque_limit for i in range(self.base.wheel_count)}
        return limits | {link.name: link.effort for link in self.torso + self.arm if link.axis is not None}


def _get(table: dict, key: str, where: str):
    if key not in table:
        raise ParameterError(f"{where}.{key}" if where else key, None, "a required key is missing")
    return table[key]


def _table(table: dict, key: str, where: str) -> dict:
    value = _get(table, key, where)
    if not isinstance(value, dict):
        raise ParameterError(f"{where}.{key}" if where else key, value, "a table")
    return value


def _number(table: dict, key: str, where: str) -> float:
    value = _get(table, key, where)
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ParameterError(f"{where}.{key}", value, "a finite number")
    return float(value)


def _positive(table: dict, key: str, where: str) -> float:
    value = _get(table, key, where)
    if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ParameterError(f"{where}.{key}", value, "a finite number > 0")
    return float(value)


def _nonneg(table: dict, key: str, where: str) -> float:
    value = _get(table, key, where)
    if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ParameterError(f"{where}.{key}", value, "a finite number >= 0")
    return float(value)


def _count(table: dict, key: str, where: str, least: int) -> int:
    value = _get(table, key, where)
    if not isinstance(value, int) or isinstance(value, bool) or value < least:
        raise ParameterError(f"{where}.{key}", value, f"a whole number >= {least}")
    return value


def _vector(table: dict, key: str, where: str, n: int) -> tuple[float, ...]:
    value = _get(table, key, where)
    if (
        not isinstance(value, list)
        or len(value) != n
        or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in value)
    ):
        raise ParameterError(f"{where}.{key}", value, f"a list of {n} finite numbers")
    return tuple(float(x) for x in value)


def _inertia(raw: tuple[float, ...], where: str) -> tuple[tuple[float, ...], bool]:
    if not any(raw):
        return (INERTIA_GAP_FILL,) * 3 + (0.0,) * 3, True
    ixx, iyy, izz, ixy, ixz, iyz = raw
    tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    eig = np.linalg.eigvalsh(tensor)
    # A physical body's principal moments obey the triangle inequality.
    if eig[0] <= 0 or eig[0] + eig[1] < eig[2] * (1 - 1e-9):
        raise ParameterError(f"{where}.inertia", raw, "positive principal moments with A + B >= C")
    return raw, False


# The source names parents by its own link names; ours follow docs/design.md section 2.
_PARENT_NAMES = {"pan_plate": "base", "j3_elbow": "arm_j3"} | {f"j{i}": f"arm_j{i}" for i in range(7)}


def _link(name: str, table: dict, where: str, *, jointed: bool) -> Link:
    origin = _vector(table, "origin", where, 3)
    axis = None
    lower = upper = effort = 0.0
    if jointed:
        axis_raw = np.array(_vector(table, "axis", where, 3))
        norm = float(np.linalg.norm(axis_raw))
        if abs(norm - 1.0) > 1e-9:
            raise ParameterError(f"{where}.axis", list(axis_raw), "a unit vector")
        axis = tuple(float(x) for x in axis_raw)
        lower = _number(table, "lower", where)
        upper = _number(table, "upper", where)
        if not lower < upper:
            raise ParameterError(f"{where}.lower/upper", (lower, upper), "lower < upper")
        effort = _nonneg(table, "effort", where) if "effort" in table else 0.0
    inertia, filled = _inertia(_vector(table, "inertia", where, 6), where)
    return Link(
        name=name,
        parent=_PARENT_NAMES.get(str(_get(table, "parent", where)), str(table["parent"])),
        origin=origin,  # type: ignore[arg-type]
        axis=axis,  # type: ignore[arg-type]
        lower=lower,
        upper=upper,
        effort=effort,
        mass=_positive(table, "mass", where),
        com=_vector(table, "com", where, 3),  # type: ignore[arg-type]
        inertia=inertia,  # type: ignore[arg-type]
        inertia_filled=filled,
    )


def load_parameters(path: Path | str = DEFAULT_PARAMETERS) -> Parameters:
    """Read and validate a parameters file; raise ParameterError naming the bad value."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:  # TOML is UTF-8
        raise ParameterError(str(path), None, f"a readable TOML file ({exc})") from exc

    b, ch = _table(raw, "base", ""), _table(raw, "chassis", "")
    count = _get(b, "wheel_count", "base")
    if not (isinstance(count, int) and count == 3):
        raise ParameterError("base.wheel_count", count, "3 (the controller assumes three wheels)")
    angles = _vector(b, "wheel_angles_deg", "base", count)
    if _get(b, "wheel_axle", "base") != "radial":
        raise ParameterError("base.wheel_axle", b["wheel_axle"], '"radial"')
    base = Base(
        wheel_count=count,
        wheel_center_radius=_positive(b, "wheel_center_radius", "base"),
        wheel_angles=tuple(math.radians(a) for a in angles),
        wheel_radius=_positive(b, "wheel_radius", "base"),
        chassis_mass=_positive(b, "chassis_mass", "base"),
        wheel_mass=_positive(b, "wheel_mass", "base"),
        torso_mount_height=_positive(b, "torso_mount_height", "base"),
        wheel_torque_limit=_positive(b, "wheel_torque_limit", "base"),
        chassis_radius=_positive(ch, "radius", "chassis"),
        chassis_half_height=_positive(ch, "half_height", "chassis"),
        chassis_center_z=_number(ch, "center_z", "chassis"),
        chassis_com_z=_number(ch, "com_z", "chassis"),
        chassis_com_xy=_vector(ch, "com_xy", "chassis", 2),  # type: ignore[arg-type]
        column_radius=_positive(ch, "column_radius", "chassis"),
        imu_z=_number(ch, "imu_z", "chassis"),
    )
    if base.chassis_center_z - base.chassis_half_height <= -base.wheel_radius:
        raise ParameterError("chassis.center_z", base.chassis_center_z, "a chassis bottom above the ground")

    torso_t = _table(raw, "torso", "")
    torso = tuple(_link(n, _table(torso_t, n, "torso"), f"torso.{n}", jointed=True) for n in ("waist", "hip", "thorax"))
    arm_t = _table(raw, "right_arm", "")
    arm_names = ("j0", "j1", "j2", "j3_elbow", "j4", "j5", "j6")
    arm = (
        *(
            _link(f"arm_j{i}", _table(arm_t, n, "right_arm"), f"right_arm.{n}", jointed=True)
            for i, n in enumerate(arm_names)
        ),
        _link("palm", _table(arm_t, "palm", "right_arm"), "right_arm.palm", jointed=False),
    )
    head_t = _table(raw, "head", "")
    head = tuple(_link(n, _table(head_t, n, "head"), f"head.{n}", jointed=False) for n in head_t)

    r = _table(raw, "rollers", "")
    rollers = Rollers(
        per_row=_count(r, "per_row", "rollers", 1),
        rows=_count(r, "rows", "rollers", 1),
        radius=_positive(r, "radius", "rollers"),
        row_offset=_nonneg(r, "row_offset", "rollers"),
        mass=_positive(r, "mass", "rollers"),
        damping=_nonneg(r, "damping", "rollers"),
        armature=_nonneg(r, "armature", "rollers"),
        hub_radius=_positive(r, "hub_radius", "rollers"),
    )
    if rollers.rows != 2:
        raise ParameterError("rollers.rows", rollers.rows, "2 (a double row)")
    if rollers.radius >= base.wheel_radius:
        raise ParameterError("rollers.radius", rollers.radius, f"< wheel_radius {base.wheel_radius}")
    if rollers.mass * rollers.rows * rollers.per_row >= base.wheel_mass:
        raise ParameterError("rollers.mass", rollers.mass, "rollers lighter than the wheel in all")

    d = _table(raw, "drives", "")
    braked = _get(d, "braked_joints", "drives")
    if not isinstance(braked, list) or not all(j in ACTUATED_JOINTS for j in braked):
        raise ParameterError("drives.braked_joints", braked, f"a list of joints among {', '.join(ACTUATED_JOINTS)}")
    drives = Drives(
        braked_joints=tuple(braked),
        arm_dynamic_braking_damping=_nonneg(d, "arm_dynamic_braking_damping", "drives"),
        wheel_viscous_damping=_nonneg(d, "wheel_viscous_damping", "drives"),
    )
    c = _table(raw, "contact", "")
    contact = Contact(
        friction=_positive(c, "friction", "contact"),
        solref=_vector(c, "solref", "contact", 2),  # type: ignore[arg-type]
        wire_solref=_vector(c, "wire_solref", "contact", 2),  # type: ignore[arg-type]
        brake_solref=_vector(c, "brake_solref", "contact", 2),  # type: ignore[arg-type]
    )
    s = _table(raw, "simulation", "")
    timestep = _positive(s, "timestep", "simulation")
    integrator = str(_get(s, "integrator", "simulation"))
    if integrator not in ("Euler", "implicit", "implicitfast", "RK4"):
        raise ParameterError("simulation.integrator", integrator, "Euler, implicit, implicitfast, RK4")
    cone = str(_get(s, "cone", "simulation"))
    if cone not in ("pyramidal", "elliptic"):
        raise ParameterError("simulation.cone", cone, "pyramidal or elliptic")
    noslip = _count(s, "noslip_iterations", "simulation", 0)
    for key, ref in (("solref", contact.solref), ("wire_solref", contact.wire_solref)):
        # MuJoCo needs a time constant of at least two steps to stay stable.
        if ref[0] < 2 * timestep:
            raise ParameterError(f"contact.{key}", list(ref), f"time constant >= 2 * timestep = {2 * timestep}")
    return Parameters(
        base=base,
        torso=torso,
        arm=arm,
        head=head,
        rollers=rollers,
        drives=drives,
        contact=contact,
        hand_site=_vector(_table(raw, "sites", ""), "hand", "sites", 3),  # type: ignore[arg-type]
        timestep=timestep,
        integrator=integrator,
        cone=cone,
        noslip_iterations=noslip,
        source=path,
    )
