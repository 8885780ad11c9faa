"""The EDS files: what canopen reads from them agrees with hw_bridge.pdo and PROTOCOL.md."""

from __future__ import annotations

import configparser
import re
from pathlib import Path

import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord
from canopen.objectdictionary import datatypes as dt

from hw_bridge.cia402 import DriveStateMachine
from hw_bridge.pdo import (
    DRIVE_EDS,
    DRIVE_RPDO1,
    DRIVE_RX_OBJECTS,
    DRIVE_TPDO1,
    DRIVE_TPDO2,
    DRIVE_TX_OBJECTS,
    IMU_EDS,
    IMU_TPDO1,
    IMU_TPDO2,
    IMU_TPDO3,
    IMU_TX_OBJECTS,
    QUAT_LSB,
    SYNC_COB_ID,
    PdoMapping,
    emcy_cob_id,
    rpdo_cob_id,
    tpdo_cob_id,
)
from hw_bridge.topology import load_topology

TYPES = {(8, False): dt.UNSIGNED8, (8, True): dt.INTEGER8, (16, False): dt.UNSIGNED16, (16, True): dt.INTEGER16}
TYPES |= {(32, False): dt.UNSIGNED32, (32, True): dt.INTEGER32}
# (EDS, RPDOs, TPDOs, objects a master may map into an RPDO / a TPDO)
DEVICES = {
    "drive": (DRIVE_EDS, (DRIVE_RPDO1,), (DRIVE_TPDO1, DRIVE_TPDO2), DRIVE_RX_OBJECTS, DRIVE_TX_OBJECTS),
    "imu": (IMU_EDS, (), (IMU_TPDO1, IMU_TPDO2, IMU_TPDO3), {}, IMU_TX_OBJECTS),
}
# Types and defaults of PROTOCOL.md and CiA 301 / 402: index -> (data type, access, default)
DRIVE_OBJECTS = {
    0x1000: (dt.UNSIGNED32, "ro", 0x00020192),
    0x1017: (dt.UNSIGNED16, "rw", 0),
    0x6007: (dt.INTEGER16, "rw", 3),
    0x603F: (dt.UNSIGNED16, "ro", 0),
    0x6040: (dt.UNSIGNED16, "rw", 0),
    0x6041: (dt.UNSIGNED16, "ro", 0x0250),  # Switch on disabled, voltage enabled, remote: after power-on
    0x605A: (dt.INTEGER16, "rw", DriveStateMachine().quick_stop_option_code),
    0x6060: (dt.INTEGER8, "rw", 10),
    0x6061: (dt.INTEGER8, "ro", 10),
    0x6064: (dt.INTEGER32, "ro", 0),
    0x606C: (dt.INTEGER32, "ro", 0),
    0x6071: (dt.INTEGER16, "rw", 0),
    0x6072: (dt.UNSIGNED16, "rw", 1000),
    0x6076: (dt.UNSIGNED32, "rw", 1000),
    0x6077: (dt.INTEGER16, "ro", 0),
}
devices = pytest.mark.parametrize("device", list(DEVICES))
nodes = pytest.mark.parametrize("node", [5, 0x7E])


@devices
@nodes
def test_pdo_objects_exist_with_their_types(device: str, node: int) -> None:
    path, rpdos, tpdos, rx, tx = DEVICES[device]
    od = canopen.import_od(str(path), node)
    for mappings, known, access in ((rpdos, rx, "rw"), (tpdos, tx, "ro")):
        for entry in (e for m in mappings for e in m.entries):
            var = od.get_variable(entry.index, entry.subindex)
            assert var is not None, entry
            assert (var.data_type, var.pdo_mappable, var.access_type) == (TYPES[entry.bits, entry.signed], True, access)
        for entry in known.values():
            assert od.get_variable(entry.index, entry.subindex).data_type == TYPES[entry.bits, entry.signed]
    # The mappable objects of the EDS are exactly those hw_bridge.pdo accepts in a mapping.
    mappable = {
        (v.index, v.subindex)
        for obj in od.values()
        for v in (obj.values() if isinstance(obj, ODRecord | ODArray) else [obj])
        if v.pdo_mappable
    }
    assert mappable == set(rx) | set(tx)


@devices
@nodes
def test_default_pdo_communication_and_mapping(device: str, node: int) -> None:
    path, rpdos, tpdos, rx, tx = DEVICES[device]
    od = canopen.import_od(str(path), node)
    info = od.device_information
    assert (info.nr_of_RXPDO, info.nr_of_TXPDO) == (len(rpdos), len(tpdos))
    assert 1_000_000 in info.allowed_baudrates
    for com, cob_id, mappings, known in ((0x1400, rpdo_cob_id, rpdos, rx), (0x1800, tpdo_cob_id, tpdos, tx)):
        for k, mapping in enumerate(mappings):
            assert od[com + k][1].default == cob_id(k + 1, node)
            assert od[com + k][2].default == 1  # synchronous, every SYNC
            entries = od[com + 0x200 + k]
            n = entries[0].default
            assert n == len(mapping.entries)
            values = [entries[s].default for s in range(1, n + 1)]
            assert tuple(values) == mapping.mapping_values()
            assert PdoMapping.from_mapping_values(mapping.name, values, known) == mapping
            assert all(entries[s].default == 0 and entries[s].writable for s in range(n + 1, 9))
        assert com + len(mappings) not in od
    assert od[0x1005].default == SYNC_COB_ID
    assert od[0x1014].default == emcy_cob_id(node)
    assert (od[0x1016][0].default, od[0x1016][1].data_type) == (1, dt.UNSIGNED32)
    assert od[0x1003][1].data_type == dt.UNSIGNED32
    assert [od[0x1018][s].data_type for s in range(1, 5)] == [dt.UNSIGNED32] * 4


@devices
def test_canopen_reads_the_same_mapping(device: str) -> None:
    """canopen's own PDO parser, on the EDS defaults, sees the mappings of hw_bridge.pdo."""
    path, rpdos, tpdos, _, _ = DEVICES[device]
    node = canopen.RemoteNode(9, str(path))
    canopen.Network().add_node(node)  # never connected: PdoMap.read subscribes its COB-ID
    for maps, mappings, cob_id in ((node.rpdo, rpdos, rpdo_cob_id), (node.tpdo, tpdos, tpdo_cob_id)):
        maps.read(from_od=True)
        assert len(maps.map) == len(mappings)
        for k, mapping in enumerate(mappings, start=1):
            assert maps[k].cob_id == cob_id(k, 9)
            assert [(v.index, v.subindex, v.length) for v in maps[k].map] == [
                (e.index, e.subindex, e.bits) for e in mapping.entries
            ]


def test_drive_defaults() -> None:
    od = canopen.import_od(str(DRIVE_EDS), 5)
    for index, (data_type, access, default) in DRIVE_OBJECTS.items():
        assert (od[index].data_type, od[index].access_type, od[index].default) == (data_type, access, default), index
    assert od[0x6502].default & (1 << 9)  # supports cyclic synchronous torque
    machine = DriveStateMachine()
    machine.tick(stopped=True)  # the drive's initialisation at power-on
    assert od[0x6041].default == machine.statusword


def test_imu_defaults() -> None:
    od = canopen.import_od(str(IMU_EDS), 5)
    assert od[0x1000].default == 0
    assert [od[0x2100][s].default for s in range(1, 5)] == [round(1 / QUAT_LSB), 0, 0, 0]  # identity
    assert [od[i][0].default for i in (0x2100, 0x2101, 0x2102)] == [4, 3, 3]


def test_drive_eds_serves_a_local_node() -> None:
    node = canopen.LocalNode(5, canopen.import_od(str(DRIVE_EDS), 5))
    assert (list(node.rpdo.map), list(node.tpdo.map)) == ([1], [1, 2])
    assert node.sdo[0x6060].raw == 10  # served from the EDS default until written
    node.sdo[0x1A00][1].raw = 0x60410010
    assert node.data_store[0x1A00][1] == (0x60410010).to_bytes(4, "little")


@pytest.mark.parametrize("path", [DRIVE_EDS, IMU_EDS], ids=lambda p: p.name)
def test_cia306_structure(path: Path) -> None:
    """What canopen does not check: every object listed once, SubNumber and SupportedObjects consistent."""
    eds = configparser.RawConfigParser()
    eds.optionxform = str
    eds.read(path)
    listed = []
    for section in ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects"):
        n = int(eds[section]["SupportedObjects"])
        assert sorted(eds[section]) == sorted(["SupportedObjects", *map(str, range(1, n + 1))])
        listed += [int(eds[section][str(i)], 0) for i in range(1, n + 1)]
    objects = [int(s, 16) for s in eds.sections() if re.fullmatch(r"[0-9A-F]{4}", s)]
    assert sorted(listed) == sorted(objects)
    assert {0x1000, 0x1001, 0x1018} <= set(listed)
    for index in objects:
        subs = [s for s in eds.sections() if re.fullmatch(rf"{index:04X}sub[0-9A-F]+", s)]
        assert int(eds[f"{index:04X}"].get("SubNumber", "0")) == len(subs)
        for s in subs or [f"{index:04X}"]:
            assert eds[s]["AccessType"] in ("ro", "rw", "const")
            assert int(eds[s]["DataType"], 0) in TYPES.values()


def test_the_heartbeat_times_of_the_presets_are_documented() -> None:
    """PROTOCOL.md's table and the drive EDS's comments state what the master writes to 0x1016."""
    protocol = (Path(DRIVE_EDS).parents[1] / "PROTOCOL.md").read_text()
    comments = configparser.ConfigParser()
    comments.read(DRIVE_EDS)
    eds_text = " ".join(v for k, v in comments["Comments"].items() if k.startswith("line"))
    for name in ("sim", "vcan", "real"):
        t = load_topology(name)
        row = next(line for line in protocol.splitlines() if line.startswith("|") and f"`{name}`" in line)
        assert f"| {t.master_heartbeat_ms} ms | {t.heartbeat_consumer_ms} ms |" in row, name
        assert f"{t.heartbeat_consumer_ms} ms" in eds_text and f"{t.master_heartbeat_ms} ms" in eds_text, name
