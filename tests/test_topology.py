"""The bus topology: presets, lookups and every validation rule of a topology file."""

from __future__ import annotations

import copy
import math
import tomllib

import pytest

from hw_bridge.errors import TopologyError
from hw_bridge.topology import PRESETS, load_topology, model_torque_limits, preset_path
from models.joints import ACTUATED_JOINTS
from models.parameters import load_parameters


def dump_toml(raw: dict) -> str:
    """Enough TOML for topology files: nested tables of scalars."""

    def value(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        return f'"{v}"' if isinstance(v, str) else repr(v)

    def table(path: str, t: dict) -> list[str]:
        lines = [f"[{path}]"] if path and any(not isinstance(v, dict) for v in t.values()) else []
        lines += [f"{k} = {value(v)}" for k, v in t.items() if not isinstance(v, dict)]
        for k, v in t.items():
            if isinstance(v, dict):
                lines += table(f"{path}.{k}" if path else k, v)
        return lines

    return "\n".join(table("", raw)) + "\n"


def sim_raw() -> dict:
    return copy.deepcopy(tomllib.loads(preset_path("sim").read_text()))


def write(tmp_path, raw: dict):
    path = tmp_path / "topology.toml"
    path.write_text(dump_toml(raw))
    return path


def test_the_dumper_round_trips_a_preset(tmp_path):
    assert load_topology(write(tmp_path, sim_raw())) == load_topology("sim")


@pytest.mark.parametrize("name", PRESETS)
def test_presets_load_with_the_real_layout(name):
    t = load_topology(name)
    assert t.name == name and t.control_rate_hz == 1000 and t.period_s == pytest.approx(1e-3)
    heartbeat = (20, 60) if name == "real" else (50, 500)  # simulated drives get slack (sim.toml)
    assert (t.master_heartbeat_ms, t.heartbeat_consumer_ms, t.feedback_timeout_cycles) == (*heartbeat, 3)
    assert tuple(j.name for j in t.joints) == ACTUATED_JOINTS
    on = {b.name: tuple(j.name for j in t.joints_on(b.name)) for b in t.buses}
    assert on == {
        "base": ("wheel_1", "wheel_2", "wheel_3"),
        "torso": ("waist", "hip", "arm_j0", "arm_j1"),
        "upper_arm": ("arm_j2", "arm_j3", "arm_j4"),
        "wrist": ("arm_j5", "arm_j6"),
    }
    assert t.imu.bus == "base" and t.imu.node_id == 0x40
    assert (t.imu.noise_quat, t.imu.noise_gyro, t.imu.noise_accel) == (0.0, 0.0, 0.0)
    for b in t.buses:
        assert (b.bitrate, b.fd, b.data_bitrate) == (1_000_000, True, 5_000_000)
    limits = model_torque_limits(load_parameters())
    for j in t.joints:
        assert j.torque_limit_nm == limits[j.name]
        assert 1000 <= 1000 * j.torque_limit_nm / j.rated_torque_nm <= 3000
        assert j.counts_per_rad == pytest.approx(2**18 / (2 * math.pi))
        assert t.joint(j.name) is j and t.joints[t.joint_index(j.name)] is j


def test_presets_differ_only_in_interface_and_channel():
    sim, vcan, real = (load_topology(name) for name in PRESETS)
    channels = ("dreamer_base", "dreamer_torso", "dreamer_upper_arm", "dreamer_wrist")
    assert [(b.interface, b.channel) for b in sim.buses] == [("dreamer_unix", c) for c in channels]
    assert sim.across_processes and not vcan.across_processes and not real.across_processes
    one = sim.in_one_process()
    assert [(b.interface, b.channel) for b in one.buses] == [("virtual", c) for c in channels]
    assert not one.across_processes and one.joints == sim.joints and vcan.in_one_process() == vcan
    assert [(b.interface, b.channel) for b in vcan.buses] == [("socketcan", f"vcan{i}") for i in range(4)]
    assert [(b.interface, b.channel) for b in real.buses] == [("socketcan", f"can{i}") for i in range(4)]

    def shape(t):
        buses = tuple((b.name, b.bitrate, b.fd, b.data_bitrate) for b in t.buses)
        return buses, t.joints, t.imu, t.control_rate_hz, t.feedback_timeout_cycles

    assert shape(sim) == shape(vcan) == shape(real)
    assert sim.heartbeat_consumer_ms == vcan.heartbeat_consumer_ms > real.heartbeat_consumer_ms


def test_model_torque_limits_follow_the_parameters():
    limits = model_torque_limits(load_parameters())
    assert tuple(limits) == ACTUATED_JOINTS and "thorax" not in limits
    assert limits["wheel_1"] == 30.0 and limits["hip"] == 200.0 and limits["arm_j4"] == 4.0


def test_lookups_reject_unknown_names():
    t = load_topology("sim")
    with pytest.raises(TopologyError, match="buses"):
        t.bus("arm")
    with pytest.raises(TopologyError, match="buses"):
        t.joints_on("arm")
    with pytest.raises(TopologyError, match="joints"):
        t.joint_index("thorax")


def _set(path: str, value):
    """An edit of sim_raw(): set (or, with value None, delete) the dotted key."""

    def edit(raw: dict) -> None:
        *head, last = path.split(".")
        table = raw
        for k in head:
            table = table.setdefault(k, {})
        if value is None:
            del table[last]
        else:
            table[last] = value

    return edit


def _duplicate_channel(raw: dict) -> None:
    raw["buses"]["wrist"]["channel"] = raw["buses"]["base"]["channel"]


BAD = {
    "duplicate node id": (_set("joints.hip.node_id", 4), "joints.hip.node_id"),
    "imu on a drive's node id": (_set("imu.node_id", 2), "imu.node_id"),
    "unknown bus": (_set("joints.arm_j3.bus", "arm"), "joints.arm_j3.bus"),
    "imu on an unknown bus": (_set("imu.bus", "head"), "imu.bus"),
    "node id 0": (_set("joints.waist.node_id", 0), "joints.waist.node_id"),
    "node id 128": (_set("joints.waist.node_id", 128), "joints.waist.node_id"),
    "node id 0x7F": (_set("joints.waist.node_id", 0x7F), "joints.waist.node_id"),
    "torque limit above the model's": (_set("joints.hip.torque_limit_nm", 250.0), "joints.hip.torque_limit_nm"),
    "torque limit 0": (_set("joints.hip.torque_limit_nm", 0.0), "joints.hip.torque_limit_nm"),
    "per mille beyond an i16": (_set("joints.hip.rated_torque_nm", 0.005), "joints.hip.torque_limit_nm"),
    "rated torque 0": (_set("joints.hip.rated_torque_nm", 0.0), "joints.hip.rated_torque_nm"),
    "counts_per_rad 0": (_set("joints.arm_j0.counts_per_rad", 0.0), "joints.arm_j0.counts_per_rad"),
    "direction 2": (_set("joints.arm_j0.direction", 2), "joints.arm_j0.direction"),
    "missing joint": (_set("joints.arm_j6", None), "joints.arm_j6"),
    "unknown joint": (_set("joints.arm_j7", {"bus": "wrist", "node_id": 13}), "joints.arm_j7"),
    "missing key": (_set("joints.hip.node_id", None), "joints.hip.node_id"),
    "missing table": (_set("imu", None), "imu"),
    "unknown key typo": (_set("joints.hip.torque_limt_nm", 100.0), "joints.hip.torque_limt_nm"),
    "unknown key in defaults": (_set("defaults.joint.counts_per_radian", 1.0), "defaults.joint.counts_per_radian"),
    "unknown top-level table": (_set("bus.base.fd", True), "bus"),
    "fd without data_bitrate": (_set("buses.torso.data_bitrate", None), "buses.torso.data_bitrate"),
    "data_bitrate below bitrate": (_set("buses.torso.data_bitrate", 500_000), "buses.torso.data_bitrate"),
    "data_bitrate without fd": (_set("buses.torso.fd", False), "buses.torso.data_bitrate"),
    "bitrate 0": (_set("buses.wrist.bitrate", 0), "buses.wrist.bitrate"),
    "duplicate channel": (_duplicate_channel, "buses.wrist.channel"),
    "wrong type: string node id": (_set("joints.hip.node_id", "5"), "joints.hip.node_id"),
    "wrong type: bool node id": (_set("joints.hip.node_id", True), "joints.hip.node_id"),
    "wrong type: float bitrate": (_set("buses.base.bitrate", 1e6), "buses.base.bitrate"),
    "wrong type: fd string": (_set("buses.base.fd", "yes"), "buses.base.fd"),
    "wrong type in defaults": (_set("defaults.joint.counts_per_rad", "many"), "defaults.joint.counts_per_rad"),
    "negative imu noise": (_set("imu.noise_gyro", -1e-3), "imu.noise_gyro"),
    "control rate 0": (_set("topology.control_rate_hz", 0.0), "topology.control_rate_hz"),
    "control rate 5 kHz": (_set("topology.control_rate_hz", 5000.0), "topology.control_rate_hz"),
    "consumer <= producer": (_set("topology.heartbeat_consumer_ms", 20), "topology.heartbeat_consumer_ms"),
    "heartbeat 0": (_set("topology.master_heartbeat_ms", 0), "topology.master_heartbeat_ms"),
    "feedback timeout 0": (_set("topology.feedback_timeout_cycles", 0), "topology.feedback_timeout_cycles"),
}


@pytest.mark.parametrize("edit, key", BAD.values(), ids=BAD.keys())
def test_each_rule_names_its_key(tmp_path, edit, key):
    raw = sim_raw()
    edit(raw)
    with pytest.raises(TopologyError) as info:
        load_topology(write(tmp_path, raw))
    assert info.value.key == key
    assert str(info.value).startswith(f"{key} = ")


def test_a_joint_value_overrides_the_defaults(tmp_path):
    raw = sim_raw()
    raw["joints"]["hip"]["direction"] = -1
    t = load_topology(write(tmp_path, raw))
    assert t.joint("hip").direction == -1 and t.joint("waist").direction == 1


def test_a_missing_or_broken_file_names_the_path(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(TopologyError, match=r"nope\.toml"):
        load_topology(missing)
    with pytest.raises(TopologyError, match="nope"):
        load_topology("nope")
    broken = tmp_path / "broken.toml"
    broken.write_text("[topology\n")
    with pytest.raises(TopologyError, match=r"broken\.toml.*valid TOML"):
        load_topology(broken)
    latin = tmp_path / "latin.toml"
    latin.write_bytes('[topology]\nname = "Dreamer Küche"\n'.encode("latin-1"))  # TOML is UTF-8
    with pytest.raises(TopologyError, match=r"latin\.toml.*valid TOML"):
        load_topology(latin)
