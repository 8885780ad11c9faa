"""PDO codecs on precompiled `struct.Struct` (canopen's PdoMap is too slow for the 1 kHz path), the default
mappings and COB-IDs of hw_bridge/PROTOCOL.md, and the bus-unit <-> SI conversions.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from hw_bridge.errors import ProtocolError, TopologyError

if TYPE_CHECKING:
    from hw_bridge.topology import JointSpec

DRIVE_EDS = Path(__file__).parent / "eds" / "dreamer_drive.eds"
IMU_EDS = Path(__file__).parent / "eds" / "dreamer_imu.eds"

MASTER_NODE_ID = 0x7F
SYNC_COB_ID = 0x080
EMCY_COB_BASE = 0x080
HEARTBEAT_COB_BASE = 0x700
_PDO_NUMBERS = range(1, 5)  # the pre-defined connection set has COB-IDs for PDOs 1..4
_NODE_IDS = range(1, 128)

_FORMATS = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h", (32, False): "I", (32, True): "i"}


def _check_node(node: int) -> None:
    if node not in _NODE_IDS:
        raise ProtocolError("node id", node, "1..127")


def rpdo_cob_id(k: int, node: int) -> int:
    """COB-ID of RPDO k (1..4) of `node`: 0x200, 0x300, 0x400, 0x500 + node."""
    if k not in _PDO_NUMBERS:
        raise ProtocolError("RPDO number", k, "1..4")
    _check_node(node)
    return 0x100 * (k + 1) + node


def tpdo_cob_id(k: int, node: int) -> int:
    """COB-ID of TPDO k (1..4) of `node`: 0x180, 0x280, 0x380, 0x480 + node."""
    if k not in _PDO_NUMBERS:
        raise ProtocolError("TPDO number", k, "1..4")
    _check_node(node)
    return 0x100 * k + 0x80 + node


def emcy_cob_id(node: int) -> int:
    """COB-ID of the EMCY messages of `node`: 0x80 + node."""
    _check_node(node)
    return EMCY_COB_BASE + node


def heartbeat_cob_id(node: int) -> int:
    """COB-ID of the heartbeat (NMT error control) of `node`: 0x700 + node."""
    _check_node(node)
    return HEARTBEAT_COB_BASE + node


@dataclass(frozen=True)
class MappedObject:
    """An object that can be mapped into a PDO: index (u16), subindex (u8), bits (8, 16 or 32), signed."""

    index: int
    subindex: int
    bits: int
    signed: bool
    name: str

    def __post_init__(self) -> None:
        if not (0 <= self.index <= 0xFFFF and 0 <= self.subindex <= 0xFF):
            raise ProtocolError(f"{self.name} address", (self.index, self.subindex), "index u16, subindex u8")
        if self.bits not in (8, 16, 32):
            raise ProtocolError(f"{self.name} bits", self.bits, "8, 16 or 32")

    @property
    def range(self) -> tuple[int, int]:
        """The smallest and largest value of the field."""
        return (-(1 << (self.bits - 1)), (1 << (self.bits - 1)) - 1) if self.signed else (0, (1 << self.bits) - 1)

    @property
    def mapping_value(self) -> int:
        """The u32 mapping entry (0x16xx / 0x1Axx sub-entry): index << 16 | subindex << 8 | bits."""
        return (self.index << 16) | (self.subindex << 8) | self.bits


FD_PAYLOADS = (12, 16, 20, 24, 32, 48, 64)  # the CAN FD frame lengths beyond a classical frame's 8 bytes


@dataclass(frozen=True)
class PdoMapping:
    """The objects of one PDO, in frame order: 1..8 bytes (any CAN frame), or a CAN FD frame's length beyond
    (12, 16, 20, 24, 32, 48 or 64 bytes: CANopen FD, only on an FD bus)."""

    name: str
    entries: tuple[MappedObject, ...]

    def __post_init__(self) -> None:
        if not (0 < self.size <= 8 or self.size in FD_PAYLOADS):
            raise ProtocolError(f"{self.name} size", self.size, f"1..8 bytes, or on CAN FD {FD_PAYLOADS} bytes")

    @property
    def fd_only(self) -> bool:
        """Whether only a CAN FD frame carries it (over 8 bytes)."""
        return self.size > 8

    @property
    def size(self) -> int:
        """Payload length, bytes."""
        return sum(e.bits for e in self.entries) // 8

    def mapping_values(self) -> tuple[int, ...]:
        """The mapping sub-entries 1..n as u32 (sub-entry 0 is their count, len(entries))."""
        return tuple(e.mapping_value for e in self.entries)

    @classmethod
    def from_mapping_values(
        cls, name: str, values: Iterable[int], known: Mapping[tuple[int, int], MappedObject]
    ) -> PdoMapping:
        """The mapping a master wrote (u32 sub-entries 1..n); ProtocolError for an object not in `known`
        (keyed by (index, subindex)) or mapped with another length."""
        entries = []
        for i, value in enumerate(values, start=1):
            obj = known.get((value >> 16 & 0xFFFF, value >> 8 & 0xFF)) if 0 <= value <= 0xFFFFFFFF else None
            if obj is None or obj.mapping_value != value:
                valid = ", ".join(f"0x{o.mapping_value:08X}" for o in known.values())
                raise ProtocolError(f"{name} mapping entry {i}", f"0x{value:08X}", f"one of {valid}")
            entries.append(obj)
        return cls(name, tuple(entries))


class PdoCodec:
    """Packs and unpacks one PDO's payload (little-endian) with a precompiled struct."""

    __slots__ = ("_struct", "mapping", "size")

    def __init__(self, mapping: PdoMapping) -> None:
        self.mapping = mapping
        self.size = mapping.size
        self._struct = struct.Struct("<" + "".join(_FORMATS[e.bits, e.signed] for e in mapping.entries))

    def pack(self, *values: int) -> bytes:
        """The payload for one value per entry (ints in the entry's range)."""
        try:
            return self._struct.pack(*values)
        except struct.error:
            raise self._pack_error(values) from None

    def unpack(self, data: bytes | bytearray | memoryview) -> tuple[int, ...]:
        """One int per entry from a payload of exactly `size` bytes."""
        try:
            return self._struct.unpack(data)
        except struct.error:
            raise ProtocolError(f"{self.mapping.name} length", len(data), f"{self.size} bytes") from None

    def _pack_error(self, values: tuple[object, ...]) -> ProtocolError:
        entries = self.mapping.entries
        if len(values) != len(entries):
            return ProtocolError(f"{self.mapping.name} values", values, f"{len(entries)} values")
        for entry, value in zip(entries, values, strict=True):
            lo, hi = entry.range
            if not (isinstance(value, int | np.integer) and lo <= value <= hi):
                return ProtocolError(f"{self.mapping.name} {entry.name}", value, f"an integer in {lo}..{hi}")
        return ProtocolError(self.mapping.name, values, "integers")


CONTROLWORD = MappedObject(0x6040, 0, 16, False, "controlword")
TARGET_TORQUE = MappedObject(0x6071, 0, 16, True, "target torque")
POSITION_ACTUAL = MappedObject(0x6064, 0, 32, True, "position actual value")
VELOCITY_ACTUAL = MappedObject(0x606C, 0, 32, True, "velocity actual value")
STATUSWORD = MappedObject(0x6041, 0, 16, False, "statusword")
TORQUE_ACTUAL = MappedObject(0x6077, 0, 16, True, "torque actual value")
IMU_QUATERNION = tuple(MappedObject(0x2100, i + 1, 16, True, f"orientation {c}") for i, c in enumerate("wxyz"))
IMU_ANGULAR_RATE = tuple(MappedObject(0x2101, i + 1, 16, True, f"angular rate {c}") for i, c in enumerate("xyz"))
IMU_ACCELERATION = tuple(MappedObject(0x2102, i + 1, 16, True, f"acceleration {c}") for i, c in enumerate("xyz"))

DRIVE_RPDO1 = PdoMapping("drive RPDO1", (CONTROLWORD, TARGET_TORQUE))
DRIVE_TPDO1 = PdoMapping("drive TPDO1", (POSITION_ACTUAL, VELOCITY_ACTUAL))
DRIVE_TPDO2 = PdoMapping("drive TPDO2", (STATUSWORD, TORQUE_ACTUAL))
# On a CAN FD bus the master maps a drive's whole feedback into TPDO1 (12 bytes) and leaves TPDO2 off: half
# the frames of a cycle's feedback, each of which costs the master more than its bytes do.
DRIVE_TPDO_FD = PdoMapping("drive TPDO1 (FD)", (POSITION_ACTUAL, VELOCITY_ACTUAL, STATUSWORD, TORQUE_ACTUAL))
IMU_TPDO1 = PdoMapping("IMU TPDO1", IMU_QUATERNION)
IMU_TPDO2 = PdoMapping("IMU TPDO2", IMU_ANGULAR_RATE)
IMU_TPDO3 = PdoMapping("IMU TPDO3", IMU_ACCELERATION)


def _by_address(*objects: MappedObject) -> MappingProxyType[tuple[int, int], MappedObject]:
    return MappingProxyType({(o.index, o.subindex): o for o in objects})


# The objects each device lets a master map (PDOMapping=1 in the EDS), for from_mapping_values.
DRIVE_RX_OBJECTS = _by_address(CONTROLWORD, TARGET_TORQUE)
DRIVE_TX_OBJECTS = _by_address(POSITION_ACTUAL, VELOCITY_ACTUAL, STATUSWORD, TORQUE_ACTUAL)
IMU_TX_OBJECTS = _by_address(*IMU_QUATERNION, *IMU_ANGULAR_RATE, *IMU_ACCELERATION)

I16_MIN, I16_MAX = -(1 << 15), (1 << 15) - 1
I32_MIN, I32_MAX = -(1 << 31), (1 << 31) - 1


def _to_int(x: npt.ArrayLike, lo: int, hi: int) -> npt.NDArray[np.int64]:
    # Clip before the cast (a float beyond int64 has no defined cast) and send nan as 0, the one value
    # that commands nothing: the 1 kHz path must not raise. (np.clip and np.nan_to_num cost ~10x more.)
    a = np.rint(np.asarray(x, dtype=np.float64))
    if not math.isfinite(a.sum()):  # the sum is finite only if every term is
        a = np.where(np.isnan(a), 0.0, a)
    return np.minimum(np.maximum(a, lo), hi).astype(np.int64)


def _positive(name: str, a: npt.NDArray[np.float64]) -> None:
    bad = ~(np.isfinite(a) & (a > 0))
    if bad.any():
        i = int(np.argmax(bad))
        raise TopologyError(f"{name}[{i}]", float(a[i]), "a finite value > 0")


@dataclass(frozen=True)
class JointScaling:
    """Bus units <-> SI for k drives, elementwise over the last axis (shape (..., k)).

    counts_per_rad: (k,) encoder counts per rad at the joint; rated_torque_nm: (k,) 0x6076 in N m;
    direction: (k,) +1 or -1, the sign of bus units relative to the joint's positive direction.
    Integer results are int64 arrays, rounded to nearest and clipped to the field's range (i32, i16); nan -> 0.
    """

    counts_per_rad: npt.NDArray[np.float64]
    rated_torque_nm: npt.NDArray[np.float64]
    direction: npt.NDArray[np.float64]

    def __post_init__(self) -> None:
        fields = {
            name: np.array(getattr(self, name), dtype=np.float64)
            for name in ("counts_per_rad", "rated_torque_nm", "direction")
        }
        shape = fields["counts_per_rad"].shape
        for name, a in fields.items():
            if a.ndim != 1 or a.shape != shape:
                raise TopologyError(f"{name}.shape", a.shape, "(k,), the same for the three arrays")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        _positive("counts_per_rad", self.counts_per_rad)
        _positive("rated_torque_nm", self.rated_torque_nm)
        bad = np.abs(self.direction) != 1
        if bad.any():
            i = int(np.argmax(bad))
            raise TopologyError(f"direction[{i}]", float(self.direction[i]), "+1 or -1")
        # The conversion factors, once: each conversion is then one multiply on the 1 kHz path.
        for name, factor in (
            ("_rad_per_count", self.direction / self.counts_per_rad),
            ("_counts_per_rad", self.direction * self.counts_per_rad),
            ("_nm_per_mille", self.direction * self.rated_torque_nm / 1000.0),
            ("_mille_per_nm", 1000.0 * self.direction / self.rated_torque_nm),
        ):
            object.__setattr__(self, name, factor)

    @classmethod
    def from_joints(cls, joints: Iterable[JointSpec]) -> JointScaling:
        """The scaling of a topology's drives, in their order."""
        joints = tuple(joints)
        return cls(
            [j.counts_per_rad for j in joints], [j.rated_torque_nm for j in joints], [j.direction for j in joints]
        )

    def position_si(self, counts: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Joint position, rad, from position actual values (0x6064), counts."""
        return np.asarray(counts) * self._rad_per_count

    def velocity_si(self, counts_per_s: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Joint velocity, rad/s, from velocity actual values (0x606C), counts/s."""
        return np.asarray(counts_per_s) * self._rad_per_count

    def torque_si(self, per_mille: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Joint torque, N m, from torque values (0x6071 / 0x6077), per mille of rated torque."""
        return np.asarray(per_mille) * self._nm_per_mille

    def counts(self, rad: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Position counts (i32) for joint positions, rad."""
        return _to_int(np.asarray(rad) * self._counts_per_rad, I32_MIN, I32_MAX)

    def counts_per_s(self, rad_s: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Velocity counts/s (i32) for joint velocities, rad/s."""
        return _to_int(np.asarray(rad_s) * self._counts_per_rad, I32_MIN, I32_MAX)

    def per_mille(self, torque_nm: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Torque, per mille of rated torque (i16), for joint torques, N m."""
        return _to_int(np.asarray(torque_nm) * self._mille_per_nm, I16_MIN, I16_MAX)


QUAT_LSB = 1.0 / 16384.0  # quaternion component per bit
GYRO_LSB = 1e-3  # rad/s per bit
ACCEL_LSB = 1e-2  # m/s^2 per bit
# Per field of the IMU's TPDOs 1..3 in order (quaternion w, x, y, z; rate x, y, z; acceleration x, y, z).
IMU_LSB = np.array([QUAT_LSB] * 4 + [GYRO_LSB] * 3 + [ACCEL_LSB] * 3)
IMU_LSB.setflags(write=False)


def encode_i16(value: npt.ArrayLike, lsb: float) -> npt.NDArray[np.int64]:
    """IMU field values (SI) as i16 bus units of `lsb`, rounded and clipped to the i16 range; nan -> 0."""
    return _to_int(np.asarray(value) / lsb, I16_MIN, I16_MAX)


def decode_i16(units: npt.ArrayLike, lsb: float) -> npt.NDArray[np.float64]:
    """IMU field values (SI) from i16 bus units of `lsb`."""
    return np.asarray(units) * lsb
