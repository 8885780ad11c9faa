"""Worst-case CAN bus load of a topology's cyclic traffic, per bus and control cycle.

Per cycle each bus carries SYNC, every drive's RPDO1 and TPDO1 (and TPDO2 on a classical bus),
the IMU's TPDO1..3 on its bus, and the master's heartbeat amortised over its period. SDO, NMT and
EMCY are acyclic and not counted: the margin under WARN_LOAD is theirs. Frame times are worst case
(maximal bit stuffing, 11-bit identifiers); the load is the sum over a cycle divided by the control
period.

`load_topology` never checks load, so that tools can still read and show an overloaded file;
the bridge calls `load_checked_topology` (= load_topology + check_bus_load).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

from hw_bridge.errors import BusLoadError
from hw_bridge.pdo import DRIVE_RPDO1, DRIVE_TPDO1, DRIVE_TPDO2, DRIVE_TPDO_FD, IMU_TPDO1, IMU_TPDO2, IMU_TPDO3
from hw_bridge.topology import BusSpec, Topology, load_topology

# PDO payloads, bytes: the default mappings of hw_bridge/PROTOCOL.md, as the codecs pack them.
DRIVE_PDO_BYTES = {"RPDO1": DRIVE_RPDO1.size, "TPDO1": DRIVE_TPDO1.size, "TPDO2": DRIVE_TPDO2.size}
DRIVE_FD_PDO_BYTES = {"RPDO1": DRIVE_RPDO1.size, "TPDO1": DRIVE_TPDO_FD.size}  # on an FD bus (hw_bridge.master)
IMU_PDO_BYTES = {"TPDO1": IMU_TPDO1.size, "TPDO2": IMU_TPDO2.size, "TPDO3": IMU_TPDO3.size}
SYNC_BYTES = 0  # classical frame, also on an FD bus
HEARTBEAT_BYTES = 1  # NMT state, classical frame

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)  # the CAN FD data lengths a DLC can code
WARN_LOAD = 0.8  # above this a topology loads but warns


class BusLoadWarning(UserWarning):
    """A bus above WARN_LOAD but within 100 %: little room for SDO, EMCY and NMT traffic."""


def classical_frame_bits(n: int) -> int:
    """Worst-case bits of a classical CAN frame with n (0..8) data bytes and an 11-bit id, 3-bit IFS included.

    47 + 8n + floor((34 + 8n - 1) / 4) (Davis, Burns, Bril, Lukkien 2007, "Controller Area Network (CAN)
    schedulability analysis: refuted, revisited and revised"): 34 + 8n bits are stuffed, one stuff bit
    per 4 after the first. 0 bytes -> 55 bits, 8 bytes -> 135 bits.
    """
    if not 0 <= n <= 8:
        raise ValueError(f"a classical CAN frame carries 0..8 data bytes, not {n}")
    return 47 + 8 * n + (34 + 8 * n - 1) // 4


def fd_length(n: int) -> int:
    """The CAN FD data length that carries n (0..64) bytes: n padded up to the next valid DLC length."""
    for length in FD_LENGTHS:
        if length >= n >= 0:
            return length
    raise ValueError(f"a CAN FD frame carries 0..64 data bytes, not {n}")


def fd_frame_bits(n: int) -> tuple[int, int]:
    """Worst-case (nominal-rate bits, data-rate bits) of a CAN FD frame with bit-rate switch, 11-bit id.

    n is padded up to a valid FD length. Nominal: 17 (SOF, 11-bit id, RRS, IDE, FDF, res, BRS) + 4 dynamic
    stuff bits + 13 (CRC delimiter, ACK slot and delimiter, EOF 7, IFS 3) = 34; the BRS bit and the CRC
    delimiter, where the rate switches, count at the slower nominal rate (conservative).
    Data: 5 (ESI, DLC) + 8n + floor((21 + 8n) / 4) - 4 dynamic stuff bits + 4 (stuff count) + CRC
    (17 bits up to 16 bytes, else 21) + ceil((4 + CRC) / 4) fixed stuff bits. 8 bytes -> 34 + 113 bits.
    """
    n = fd_length(n)
    crc = 17 if n <= 16 else 21
    data = 5 + 8 * n + ((21 + 8 * n) // 4 - 4) + 4 + crc + math.ceil((4 + crc) / 4)
    return 34, data


@dataclass(frozen=True)
class Frame:
    """One frame of a bus's cyclic traffic.

    name: e.g. "RPDO1 hip"; data_bytes: payload (before FD padding); fd: sent as CAN FD with bit-rate switch;
    per_cycle: how many per control cycle (1 for PDOs and SYNC, < 1 for a heartbeat amortised over its period).
    """

    name: str
    data_bytes: int
    fd: bool
    per_cycle: float


def frame_time_s(frame: Frame, bus: BusSpec) -> float:
    """s, worst-case time of one such frame on the bus."""
    if not frame.fd:
        return classical_frame_bits(frame.data_bytes) / bus.bitrate
    if not bus.fd or bus.data_bitrate is None:
        raise ValueError(f"{frame.name}: an FD frame on bus {bus.name!r}, which is not fd")
    nominal, data = fd_frame_bits(frame.data_bytes)
    return nominal / bus.bitrate + data / bus.data_bitrate


def cycle_frames(topology: Topology, bus_name: str) -> tuple[Frame, ...]:
    """Every frame one control cycle puts on the bus (PROTOCOL.md, "Cyclic exchange")."""
    bus = topology.bus(bus_name)
    heartbeats = topology.period_s / (topology.master_heartbeat_ms / 1000)
    frames = [Frame("SYNC", SYNC_BYTES, False, 1.0), Frame("heartbeat master", HEARTBEAT_BYTES, False, heartbeats)]
    for joint in topology.joints_on(bus_name):
        pdos = DRIVE_FD_PDO_BYTES if bus.fd else DRIVE_PDO_BYTES
        frames += (Frame(f"{pdo} {joint.name}", size, bus.fd, 1.0) for pdo, size in pdos.items())
    if topology.imu.bus == bus_name:
        frames += (Frame(f"{pdo} imu", size, bus.fd, 1.0) for pdo, size in IMU_PDO_BYTES.items())
    return tuple(frames)


@dataclass(frozen=True)
class BusLoad:
    """One bus's worst-case cyclic load.

    frames_per_cycle: frames sent every cycle (SYNC and PDOs; the amortised heartbeat is in cycle_s only).
    cycle_s: s, worst-case busy time per control cycle; period_s: s, the control period.
    bus: the bus's name; spec: the bus itself. frames: the cycle's frames, for a breakdown.
    """

    bus: str
    spec: BusSpec
    frames_per_cycle: int
    cycle_s: float
    period_s: float
    frames: tuple[Frame, ...]

    @property
    def load(self) -> float:
        """cycle_s / period_s (1.0 = 100 %)."""
        return self.cycle_s / self.period_s


def bus_loads(topology: Topology) -> tuple[BusLoad, ...]:
    """Each bus's worst-case load, in the topology's bus order."""
    out = []
    for bus in topology.buses:
        frames = cycle_frames(topology, bus.name)
        out.append(
            BusLoad(
                bus=bus.name,
                spec=bus,
                frames_per_cycle=sum(1 for f in frames if f.per_cycle == 1.0),
                cycle_s=sum(f.per_cycle * frame_time_s(f, bus) for f in frames),
                period_s=topology.period_s,
                frames=frames,
            )
        )
    return tuple(out)


def check_bus_load(topology: Topology, warn: float = WARN_LOAD) -> tuple[BusLoad, ...]:
    """The loads; BusLoadError for the most loaded bus if any exceeds 100 %, a BusLoadWarning per bus above warn."""
    if not 0 < warn <= 1:
        raise ValueError(f"warn = {warn}: expected a load fraction 0 < warn <= 1")
    loads = bus_loads(topology)
    worst = max(loads, key=lambda b: b.load)
    if worst.load > 1.0:
        raise BusLoadError(worst.bus, worst.load, worst.cycle_s, worst.period_s)
    for b in loads:
        if b.load > warn:
            warnings.warn(
                f"bus {b.bus}: worst-case load {100 * b.load:.1f} % is above {100 * warn:.0f} % "
                f"({1e6 * b.cycle_s:.0f} us of a {1e6 * b.period_s:.0f} us period): little room for SDO, EMCY, NMT",
                BusLoadWarning,
                stacklevel=2,
            )
    return loads


def load_checked_topology(source: str | Path, warn: float = WARN_LOAD) -> Topology:
    """load_topology, then check_bus_load: what the bridge opens."""
    topology = load_topology(source)
    check_bus_load(topology, warn)
    return topology


def _rate(bit_s: int) -> str:
    return f"{bit_s / 1e6:g}M" if bit_s % 1_000_000 == 0 else f"{bit_s / 1e3:g}k"


def format_bus_loads(loads: tuple[BusLoad, ...]) -> str:
    """A table: bus, interface:channel, bit rates, frames per cycle, worst-case cycle, period, load."""
    rows = [("bus", "interface:channel", "bit/s", "frames", "cycle us", "period us", "load %")]
    for b in loads:
        rate = (
            f"FD {_rate(b.spec.bitrate)}/{_rate(b.spec.data_bitrate)}" if b.spec.data_bitrate else _rate(b.spec.bitrate)
        )
        rows.append(
            (
                b.bus,
                f"{b.spec.interface}:{b.spec.channel}",
                rate,
                str(b.frames_per_cycle),
                f"{1e6 * b.cycle_s:.1f}",
                f"{1e6 * b.period_s:.1f}",
                f"{100 * b.load:.1f}",
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    # Names left-aligned, numbers right-aligned.
    return "\n".join(
        "  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))
        for r in rows
    )
