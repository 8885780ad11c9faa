"""The bus topology: which CAN bus carries which node, at what bit rate, and the drives' scaling.

Loaded from TOML: a preset shipped in `hw_bridge/topologies/` (`PRESETS`) or any file of the
same layout. Every value is checked at construction, so the master and the stand-in can trust a
`Topology`; each error is a TopologyError naming the dotted key (e.g. "joints.hip.node_id").
Whether the buses can carry the cyclic traffic is a separate check: `hw_bridge.bus_load`.

Layout (all tables required except `[defaults.joint]`; unknown keys are errors):

    [topology]      name, control_rate_hz, master_heartbeat_ms, heartbeat_consumer_ms, feedback_timeout_cycles
    [buses.NAME]    interface, channel, bitrate, fd, data_bitrate (only when fd = true)
    [defaults.joint] any joint key, used where a [joints.NAME] table leaves it out
    [joints.NAME]   bus, node_id, counts_per_rad, rated_torque_nm, torque_limit_nm, direction  (all 12 joints)
    [imu]           bus, node_id, noise_quat, noise_gyro, noise_accel
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
import types
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import get_type_hints

from hw_bridge.errors import TopologyError
from hw_bridge.pdo import I16_MAX, MASTER_NODE_ID  # 0x6071 target torque is i16 per mille of rated torque
from hw_bridge.unix_can import INTERFACE as UNIX_INTERFACE
from models.joints import ACTUATED_JOINTS
from models.parameters import Parameters, load_parameters

PRESET_DIR = Path(__file__).with_name("topologies")
PRESETS = ("sim", "vcan", "real")

_NODE_IDS = "an int 1..127 other than 0x7F (the master's heartbeat id)"
_U16_MAX = 0xFFFF  # 0x1016 consumer and 0x1017 producer times are u16 ms


def model_torque_limits(params: Parameters) -> dict[str, float]:
    """N m, each actuated joint's drive limit in the model (the motors' ctrlrange), not the passive thorax's."""
    limits = params.torque_limits()
    return {joint: limits[joint] for joint in ACTUATED_JOINTS}


@functools.cache
def _default_limits() -> dict[str, float]:
    # Every JointSpec checks against the shipped model: read its parameters once.
    return model_torque_limits(load_parameters())


def _require(ok: bool, key: str, value: object, valid: str) -> None:
    if not ok:
        raise TopologyError(key, value, valid)


@dataclass(frozen=True)
class BusSpec:
    """One CAN bus as python-can opens it.

    interface: python-can interface name ("virtual", "socketcan", ...); channel: e.g. "can0".
    bitrate: bit/s, nominal (arbitration) rate. fd: PDOs travel as CAN FD frames with bit-rate switch.
    data_bitrate: bit/s of the FD data phase (>= bitrate) when fd, else None.
    """

    name: str
    interface: str
    channel: str
    bitrate: int
    fd: bool
    data_bitrate: int | None = None

    def __post_init__(self) -> None:
        key = f"buses.{self.name}"
        _require(bool(self.name), "buses", self.name, "a non-empty bus name")
        _require(bool(self.interface), f"{key}.interface", self.interface, "a python-can interface name")
        _require(bool(self.channel), f"{key}.channel", self.channel, "a non-empty channel")
        _require(self.bitrate > 0, f"{key}.bitrate", self.bitrate, "an int > 0 (bit/s)")
        if self.fd:
            _require(
                self.data_bitrate is not None and self.data_bitrate >= self.bitrate,
                f"{key}.data_bitrate",
                self.data_bitrate,
                f"an int >= bitrate {self.bitrate} (bit/s) when fd = true",
            )
        else:
            _require(self.data_bitrate is None, f"{key}.data_bitrate", self.data_bitrate, "absent when fd = false")


@dataclass(frozen=True)
class JointSpec:
    """One drive: where it sits on the bus and how its units map to the joint's.

    counts_per_rad: encoder counts per rad at the joint output (position 0x6064, velocity 0x606C).
    rated_torque_nm: N m, the drive's rated torque 0x6076 (sent as u32 mN m); torques travel in per mille of it.
    torque_limit_nm: N m, the drive's own limit 0x6072; at most the model's limit for the joint.
    direction: +1 or -1, the drive's positive sense relative to the joint axis.
    """

    name: str
    bus: str
    node_id: int
    counts_per_rad: float
    rated_torque_nm: float
    torque_limit_nm: float
    direction: int

    def __post_init__(self) -> None:
        key = f"joints.{self.name}"
        _require(self.name in ACTUATED_JOINTS, "joints", self.name, f"one of {', '.join(ACTUATED_JOINTS)}")
        _check_node_id(f"{key}.node_id", self.node_id)
        _require(self.counts_per_rad > 0, f"{key}.counts_per_rad", self.counts_per_rad, "a number > 0")
        _require(
            0 < round(1000 * self.rated_torque_nm) <= 0xFFFF_FFFF,
            f"{key}.rated_torque_nm",
            self.rated_torque_nm,
            "a number > 0 N m that fits a u32 in mN m",
        )
        model_limit = _default_limits()[self.name]
        _require(
            0 < self.torque_limit_nm <= model_limit,
            f"{key}.torque_limit_nm",
            self.torque_limit_nm,
            f"0 < limit <= {model_limit:g} N m (the model's limit for {self.name})",
        )
        # 0x6072 is a u16, and a target torque at the limit must still fit the i16 of 0x6071.
        _require(
            1000 * self.torque_limit_nm / self.rated_torque_nm <= I16_MAX,
            f"{key}.torque_limit_nm",
            self.torque_limit_nm,
            f"<= 32.767 x rated_torque_nm = {I16_MAX * self.rated_torque_nm / 1000:g} N m (i16 per mille)",
        )
        _require(self.direction in (1, -1), f"{key}.direction", self.direction, "+1 or -1")


@dataclass(frozen=True)
class ImuSpec:
    """The IMU node and the noise the simulated IMU adds (standard deviations, >= 0).

    noise_quat: per quaternion component (unitless); noise_gyro: rad/s; noise_accel: m/s^2.
    """

    bus: str
    node_id: int
    noise_quat: float
    noise_gyro: float
    noise_accel: float

    def __post_init__(self) -> None:
        _check_node_id("imu.node_id", self.node_id)
        for name in ("noise_quat", "noise_gyro", "noise_accel"):
            value = getattr(self, name)
            _require(value >= 0, f"imu.{name}", value, "a standard deviation >= 0")


def _check_node_id(key: str, node_id: int) -> None:
    _require(1 <= node_id <= 127 and node_id != MASTER_NODE_ID, key, node_id, _NODE_IDS)


@dataclass(frozen=True)
class Topology:
    """The whole bus layout. joints: all 12 of ACTUATED_JOINTS, in that order.

    control_rate_hz: Hz, the SYNC rate. master_heartbeat_ms: the master's heartbeat producer period;
    heartbeat_consumer_ms: the drives' consumer time for it (0x1016), after which they quick stop.
    feedback_timeout_cycles: control cycles without a drive's TPDOs before the master declares it faulted.
    """

    name: str
    control_rate_hz: float
    buses: tuple[BusSpec, ...]
    joints: tuple[JointSpec, ...]
    imu: ImuSpec
    master_heartbeat_ms: int
    heartbeat_consumer_ms: int
    feedback_timeout_cycles: int

    def __post_init__(self) -> None:
        _require(bool(self.name), "topology.name", self.name, "a non-empty name")
        _require(1 <= self.control_rate_hz <= 4000, "topology.control_rate_hz", self.control_rate_hz, "1..4000 Hz")
        _require(
            0 < self.master_heartbeat_ms <= _U16_MAX,
            "topology.master_heartbeat_ms",
            self.master_heartbeat_ms,
            "an int 1..65535 (ms)",
        )
        _require(
            self.master_heartbeat_ms < self.heartbeat_consumer_ms <= _U16_MAX,
            "topology.heartbeat_consumer_ms",
            self.heartbeat_consumer_ms,
            f"an int > master_heartbeat_ms = {self.master_heartbeat_ms} and <= 65535 (ms)",
        )
        _require(
            self.feedback_timeout_cycles >= 1, "topology.feedback_timeout_cycles", self.feedback_timeout_cycles, ">= 1"
        )
        _require(len(self.buses) > 0, "buses", self.buses, "at least one bus")
        for attr in ("name", "channel"):
            seen: set[str] = set()
            for b in self.buses:
                value = getattr(b, attr)
                _require(value not in seen, f"buses.{b.name}.{attr}", value, f"a {attr} no other bus uses")
                seen.add(value)
        names = tuple(j.name for j in self.joints)
        _require(names == ACTUATED_JOINTS, "joints", names, f"each of {', '.join(ACTUATED_JOINTS)} once, in order")
        bus_names = tuple(b.name for b in self.buses)
        taken: dict[tuple[str, int], str] = {}
        for key, bus, node_id in (
            *((f"joints.{j.name}", j.bus, j.node_id) for j in self.joints),
            ("imu", self.imu.bus, self.imu.node_id),
        ):
            _require(bus in bus_names, f"{key}.bus", bus, f"one of the buses {', '.join(bus_names)}")
            other = taken.setdefault((bus, node_id), key)
            _require(other == key, f"{key}.node_id", node_id, f"a node id unique on bus {bus!r} ({other} has it)")

    @property
    def period_s(self) -> float:
        """s, the control (SYNC) period."""
        return 1.0 / self.control_rate_hz

    def bus(self, name: str) -> BusSpec:
        """The bus of that name; TopologyError if there is none."""
        for b in self.buses:
            if b.name == name:
                return b
        raise TopologyError("buses", name, f"one of {', '.join(b.name for b in self.buses)}")

    def joints_on(self, bus_name: str) -> tuple[JointSpec, ...]:
        """The drives on a bus, in ACTUATED_JOINTS order."""
        self.bus(bus_name)  # an unknown name is an error, not an empty bus
        return tuple(j for j in self.joints if j.bus == bus_name)

    def joint_index(self, name: str) -> int:
        """Index of a joint in `joints` (= in ACTUATED_JOINTS)."""
        _require(name in ACTUATED_JOINTS, "joints", name, f"one of {', '.join(ACTUATED_JOINTS)}")
        return ACTUATED_JOINTS.index(name)

    def joint(self, name: str) -> JointSpec:
        """The JointSpec of an actuated joint; TopologyError for a name not in ACTUATED_JOINTS."""
        return self.joints[self.joint_index(name)]

    @property
    def across_processes(self) -> bool:
        """Whether its buses are dreamer_unix channels: the stand-in hosts them in its own process."""
        return any(b.interface == UNIX_INTERFACE for b in self.buses)

    def in_one_process(self) -> Topology:
        """The same buses with every dreamer_unix channel on python-can's virtual interface instead (same channel
        names): for a stand-in served in this process, deterministically (scenarios, tests)."""
        buses = tuple(
            dataclasses.replace(b, interface="virtual") if b.interface == UNIX_INTERFACE else b for b in self.buses
        )
        return dataclasses.replace(self, buses=buses)


# --- loading ---------------------------------------------------------------------------------


def _typed(value: object, kind: object, key: str) -> object:
    """The TOML value as the field's type; bool is not an int here, and ints pass as floats."""
    if isinstance(kind, types.UnionType):  # only `X | None`; TOML has no null, so X it is
        (kind,) = (k for k in kind.__args__ if k is not type(None))
    if kind is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        _require(ok, key, value, "a finite number")
        return float(value)  # type: ignore[arg-type]
    if kind is int:
        _require(isinstance(value, int) and not isinstance(value, bool), key, value, "an integer")
        return value
    names = {str: "a string", bool: "true or false"}
    _require(isinstance(value, kind), key, value, names[kind])  # type: ignore[arg-type, index]
    return value


def _build(cls: type, table: object, where: str, defaults: dict | None = None, default_where: str = "", **fixed):
    """cls from a TOML table whose keys are cls's fields less `fixed`; a missing key may come from defaults."""
    _require(isinstance(table, dict), where, table, "a table")
    hints = get_type_hints(cls)
    keys = tuple(f.name for f in fields(cls) if f.name not in fixed)
    defaults = defaults or {}
    for source, origin in ((table, where), (defaults, default_where)):
        for k in source:  # type: ignore[union-attr]
            _require(k in keys, f"{origin}.{k}", source[k], f"one of the keys {', '.join(keys)}")  # type: ignore[index]
    values = {}
    for f in fields(cls):
        if f.name in fixed:
            continue
        if f.name in table:  # type: ignore[operator]
            values[f.name] = _typed(table[f.name], hints[f.name], f"{where}.{f.name}")  # type: ignore[index]
        elif f.name in defaults:
            values[f.name] = _typed(defaults[f.name], hints[f.name], f"{default_where}.{f.name}")
        else:
            _require(f.default is not MISSING, f"{where}.{f.name}", None, "a required key")
    return cls(**fixed, **values)


def _section(raw: dict, key: str, valid: str) -> dict:
    _require(isinstance(raw.get(key), dict), key, raw.get(key), valid)
    return raw[key]


def topology_from_dict(raw: dict) -> Topology:
    """A Topology from parsed TOML (the layout in this module's docstring)."""
    for key in raw:
        _require(key in ("topology", "buses", "joints", "imu", "defaults"), key, raw[key],
                 "one of the tables topology, buses, joints, imu, defaults")  # fmt: skip
    defaults = raw.get("defaults", {})
    _require(isinstance(defaults, dict), "defaults", defaults, "a table")
    for key in defaults:
        _require(key == "joint", f"defaults.{key}", defaults[key], "only [defaults.joint]")
    joint_defaults = _section(defaults, "joint", "a table") if "joint" in defaults else {}

    buses_t = _section(raw, "buses", "a [buses.NAME] table per bus")
    buses = tuple(_build(BusSpec, t, f"buses.{name}", name=name) for name, t in buses_t.items())
    joints_t = _section(raw, "joints", "a [joints.NAME] table per actuated joint")
    for name in joints_t:
        _require(name in ACTUATED_JOINTS, f"joints.{name}", joints_t[name], f"one of {', '.join(ACTUATED_JOINTS)}")
    joints = []
    for name in ACTUATED_JOINTS:
        _require(name in joints_t, f"joints.{name}", None, f"a [joints.{name}] table")
        joints.append(_build(JointSpec, joints_t[name], f"joints.{name}", joint_defaults, "defaults.joint", name=name))
    imu = _build(ImuSpec, _section(raw, "imu", "an [imu] table"), "imu")
    return _build(
        Topology,
        _section(raw, "topology", "a [topology] table"),
        "topology",
        buses=buses,
        joints=tuple(joints),
        imu=imu,
    )


def preset_path(name: str) -> Path:
    """The TOML file of a preset topology; TopologyError for a name not in PRESETS."""
    _require(name in PRESETS, "topology", name, f"one of the presets {', '.join(PRESETS)}")
    return PRESET_DIR / f"{name}.toml"


def load_topology(source: str | Path) -> Topology:
    """A preset name (PRESETS) or a TOML file's path, read and validated; TopologyError otherwise.

    This does not check bus load: `hw_bridge.bus_load.check_bus_load` (or `load_checked_topology`) does.
    """
    path = preset_path(source) if isinstance(source, str) and source in PRESETS else Path(source)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise TopologyError(str(path), None, f"a preset ({', '.join(PRESETS)}) or a readable file ({exc})") from exc
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:  # TOML is UTF-8
        raise TopologyError(str(path), None, f"valid TOML ({exc})") from exc
    return topology_from_dict(raw)
