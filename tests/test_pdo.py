"""PDO codecs, mappings, COB-IDs and SI scaling."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hw_bridge.errors import ProtocolError, TopologyError
from hw_bridge.pdo import (
    ACCEL_LSB,
    DRIVE_RPDO1,
    DRIVE_RX_OBJECTS,
    DRIVE_TPDO1,
    DRIVE_TPDO2,
    DRIVE_TPDO_FD,
    DRIVE_TX_OBJECTS,
    GYRO_LSB,
    IMU_TPDO1,
    IMU_TPDO2,
    IMU_TPDO3,
    IMU_TX_OBJECTS,
    QUAT_LSB,
    JointScaling,
    MappedObject,
    PdoCodec,
    PdoMapping,
    decode_i16,
    emcy_cob_id,
    encode_i16,
    heartbeat_cob_id,
    rpdo_cob_id,
    tpdo_cob_id,
)

MAPPINGS = {
    DRIVE_RPDO1: DRIVE_RX_OBJECTS,
    DRIVE_TPDO1: DRIVE_TX_OBJECTS,
    DRIVE_TPDO2: DRIVE_TX_OBJECTS,
    IMU_TPDO1: IMU_TX_OBJECTS,
    IMU_TPDO2: IMU_TX_OBJECTS,
    IMU_TPDO3: IMU_TX_OBJECTS,
}
# PROTOCOL.md, written out: (index, subindex, bits, signed) per entry and the payload length.
PROTOCOL = {
    DRIVE_RPDO1: ([(0x6040, 0, 16, False), (0x6071, 0, 16, True)], 4),
    DRIVE_TPDO1: ([(0x6064, 0, 32, True), (0x606C, 0, 32, True)], 8),
    DRIVE_TPDO2: ([(0x6041, 0, 16, False), (0x6077, 0, 16, True)], 4),
    IMU_TPDO1: ([(0x2100, s, 16, True) for s in (1, 2, 3, 4)], 8),
    IMU_TPDO2: ([(0x2101, s, 16, True) for s in (1, 2, 3)], 6),
    IMU_TPDO3: ([(0x2102, s, 16, True) for s in (1, 2, 3)], 6),
}
mappings = pytest.mark.parametrize("mapping", list(MAPPINGS), ids=lambda m: m.name)


def field_range(entry: MappedObject) -> tuple[int, int]:
    half = 1 << (entry.bits - 1)
    return (-half, half - 1) if entry.signed else (0, 2 * half - 1)


def payloads(mapping: PdoMapping) -> st.SearchStrategy[tuple[int, ...]]:
    return st.tuples(*(st.integers(*field_range(e)) for e in mapping.entries))


@mappings
def test_default_mappings_are_those_of_the_protocol(mapping: PdoMapping) -> None:
    entries, size = PROTOCOL[mapping]
    assert [(e.index, e.subindex, e.bits, e.signed) for e in mapping.entries] == entries
    assert mapping.size == PdoCodec(mapping).size == size


@mappings
@given(data=st.data())
def test_codec_round_trip(mapping: PdoMapping, data: st.DataObject) -> None:
    codec = PdoCodec(mapping)
    values = data.draw(payloads(mapping))
    frame = codec.pack(*values)
    # Little-endian fields back to back, encoded here without struct.
    fields = zip(mapping.entries, values, strict=True)
    expected = b"".join(v.to_bytes(e.bits // 8, "little", signed=e.signed) for e, v in fields)
    assert frame == expected
    assert codec.unpack(frame) == values
    assert codec.unpack(bytearray(frame)) == codec.unpack(memoryview(frame)) == values


@mappings
def test_codec_extremes(mapping: PdoMapping) -> None:
    codec = PdoCodec(mapping)
    for end in (0, 1):
        values = tuple(field_range(e)[end] for e in mapping.entries)
        assert codec.unpack(codec.pack(*values)) == values


@mappings
@given(data=st.data())
def test_unpack_wrong_length(mapping: PdoMapping, data: st.DataObject) -> None:
    frame = data.draw(st.binary(max_size=64).filter(lambda b: len(b) != mapping.size))
    with pytest.raises(ProtocolError) as err:
        PdoCodec(mapping).unpack(frame)
    assert mapping.name in str(err.value)
    assert (err.value.value, err.value.valid) == (len(frame), f"{mapping.size} bytes")


@mappings
@given(data=st.data())
def test_pack_out_of_range(mapping: PdoMapping, data: st.DataObject) -> None:
    values = list(data.draw(payloads(mapping)))
    i = data.draw(st.integers(0, len(values) - 1))
    lo, hi = field_range(mapping.entries[i])
    values[i] = data.draw(st.integers(max_value=lo - 1) | st.integers(min_value=hi + 1))
    with pytest.raises(ProtocolError) as err:
        PdoCodec(mapping).pack(*values)
    assert err.value.value == values[i]
    assert f"{lo}..{hi}" in err.value.valid
    assert mapping.entries[i].name in err.value.what


def test_pack_wrong_count_and_type() -> None:
    codec = PdoCodec(DRIVE_RPDO1)
    with pytest.raises(ProtocolError, match="2 values"):
        codec.pack(1)
    with pytest.raises(ProtocolError, match="target torque"):
        codec.pack(6, 1.5)
    assert codec.pack(np.uint16(6), np.int64(-1000)) == codec.pack(6, -1000)


@mappings
def test_mapping_values_round_trip(mapping: PdoMapping) -> None:
    values = mapping.mapping_values()
    assert values == tuple((i << 16) | (s << 8) | b for i, s, b, _ in PROTOCOL[mapping][0])
    assert PdoMapping.from_mapping_values(mapping.name, values, MAPPINGS[mapping]) == mapping


def test_from_mapping_values_rejects_unknown_objects() -> None:
    with pytest.raises(ProtocolError, match="0x60FF0020"):  # target velocity: not mappable here
        PdoMapping.from_mapping_values("RPDO1", [0x60400010, 0x60FF0020], DRIVE_RX_OBJECTS)
    with pytest.raises(ProtocolError, match="0x60640020"):  # a TPDO object in an RPDO
        PdoMapping.from_mapping_values("RPDO1", [0x60640020], DRIVE_RX_OBJECTS)
    with pytest.raises(ProtocolError, match="0x60400020"):  # known object, wrong length
        PdoMapping.from_mapping_values("RPDO1", [0x60400020], DRIVE_RX_OBJECTS)
    with pytest.raises(ProtocolError, match="size"):  # 10 bytes: no CAN frame has that length
        PdoMapping.from_mapping_values("TPDO1", [0x60640020, 0x606C0020, 0x60410010], DRIVE_TX_OBJECTS)
    fd = PdoMapping.from_mapping_values("TPDO1", [0x60640020, 0x606C0020, 0x60410010, 0x60770010], DRIVE_TX_OBJECTS)
    assert fd.size == 12 and fd.fd_only and fd.entries == DRIVE_TPDO_FD.entries, "12 bytes: a CAN FD frame"
    assert not DRIVE_TPDO1.fd_only
    with pytest.raises(ProtocolError, match="size"):  # nothing mapped
        PdoMapping.from_mapping_values("TPDO1", [], DRIVE_TX_OBJECTS)
    with pytest.raises(ProtocolError, match="bits"):
        MappedObject(0x2000, 0, 24, False, "u24")


def test_cob_ids() -> None:
    assert [rpdo_cob_id(k, 5) for k in (1, 2, 3, 4)] == [0x205, 0x305, 0x405, 0x505]
    assert [tpdo_cob_id(k, 5) for k in (1, 2, 3, 4)] == [0x185, 0x285, 0x385, 0x485]
    assert (emcy_cob_id(0x7F), heartbeat_cob_id(0x7F)) == (0xFF, 0x77F)
    for bad in ((0, 5), (5, 5), (1, 0), (1, 128)):
        with pytest.raises(ProtocolError):
            tpdo_cob_id(*bad)
        with pytest.raises(ProtocolError):
            rpdo_cob_id(*bad)


@st.composite
def scalings(draw: st.DrawFn) -> JointScaling:
    k = draw(st.integers(1, 12))
    return JointScaling(
        counts_per_rad=draw(st.lists(st.floats(10.0, 1e6), min_size=k, max_size=k)),
        rated_torque_nm=draw(st.lists(st.floats(0.1, 500.0), min_size=k, max_size=k)),
        direction=draw(st.lists(st.sampled_from([1.0, -1.0]), min_size=k, max_size=k)),
    )


@given(scaling=scalings(), data=st.data())
def test_si_round_trip(scaling: JointScaling, data: st.DataObject) -> None:
    k = len(scaling.direction)
    unit = st.lists(st.floats(-1.0, 1.0), min_size=k, max_size=k).map(np.array)
    rad = data.draw(unit) * (2**31 - 1) / scaling.counts_per_rad  # within the i32 range
    counts = scaling.counts(rad)
    # Half a count, plus the rounding of floats as large as the i32 range.
    half_count = 0.5 / scaling.counts_per_rad + 4 * np.spacing(np.abs(rad))
    assert np.all(np.abs(scaling.position_si(counts) - rad) <= half_count)
    assert np.all(np.abs(scaling.velocity_si(scaling.counts_per_s(rad)) - rad) <= half_count)
    big = np.abs(rad) * scaling.counts_per_rad >= 1
    assert np.all(np.sign(counts[big]) == np.sign(rad[big]) * scaling.direction[big])

    torque = data.draw(unit) * 32.767 * scaling.rated_torque_nm  # within the i16 range
    per_mille = scaling.per_mille(torque)
    lsb = scaling.rated_torque_nm / 1000
    assert np.all(np.abs(scaling.torque_si(per_mille) - torque) <= 0.5 * lsb + 4 * np.spacing(np.abs(torque)))
    big = np.abs(torque) >= lsb
    assert np.all(np.sign(per_mille[big]) == np.sign(torque[big]) * scaling.direction[big])
    ints = data.draw(st.lists(st.integers(-(2**15), 2**15 - 1), min_size=k, max_size=k).map(np.array))
    assert np.array_equal(scaling.per_mille(scaling.torque_si(ints)), ints)


def test_si_clips_and_vectorises() -> None:
    scaling = JointScaling(np.array([1000.0, 2000.0]), np.array([10.0, 20.0]), np.array([1.0, -1.0]))
    assert scaling.per_mille([1e9, 1e9]).tolist() == [32767, -32768]
    assert scaling.per_mille([np.nan, -np.inf]).tolist() == [0, 32767]
    assert scaling.counts([1e12, 1e12]).tolist() == [2**31 - 1, -(2**31)]
    assert scaling.position_si(np.ones((5, 2))).shape == (5, 2)  # a history of k joints
    assert scaling.torque_si([1000, 1000]).tolist() == [10.0, -20.0]
    assert not scaling.counts_per_rad.flags.writeable


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        (dict(counts_per_rad=[1.0, 0.0], rated_torque_nm=[1.0, 1.0], direction=[1, 1]), "counts_per_rad[1]"),
        (dict(counts_per_rad=[1.0, 1.0], rated_torque_nm=[np.nan, 1.0], direction=[1, 1]), "rated_torque_nm[0]"),
        (dict(counts_per_rad=[1.0, 1.0], rated_torque_nm=[1.0, 1.0], direction=[1, 0]), "direction[1]"),
        (dict(counts_per_rad=[1.0, 1.0], rated_torque_nm=[1.0], direction=[1, 1]), "rated_torque_nm.shape"),
    ],
)
def test_scaling_rejects_bad_joints(kwargs: dict, key: str) -> None:
    with pytest.raises(TopologyError) as err:
        JointScaling(**kwargs)
    assert err.value.key == key


@pytest.mark.parametrize("lsb", [QUAT_LSB, GYRO_LSB, ACCEL_LSB])
@given(data=st.data())
def test_imu_round_trip(lsb: float, data: st.DataObject) -> None:
    values = np.array(data.draw(st.lists(st.floats(-32767.0, 32767.0), min_size=1, max_size=4))) * lsb
    units = encode_i16(values, lsb)
    assert np.all(np.abs(decode_i16(units, lsb) - values) <= 0.5 * lsb + 4 * np.spacing(np.abs(values)))
    assert encode_i16([1e9, -1e9], lsb).tolist() == [32767, -32768]


def test_imu_units() -> None:
    assert encode_i16([1.0, 0.0, 0.0, 0.0], QUAT_LSB).tolist() == [16384, 0, 0, 0]
    assert encode_i16([9.81], ACCEL_LSB).tolist() == [981]
    assert encode_i16([-0.5], GYRO_LSB).tolist() == [-500]
