"""The CiA 402 master: the control loop's Backend on the CAN buses of a topology.

Bring-up uses the canopen library (RemoteNode per drive and IMU, from the
project's EDS): NMT pre-operational, SDO configuration (PDO mapping, 0x6060 = 10
cyclic synchronous torque, 0x6076 rated torque, 0x6072 max torque, 0x1016 the
master's heartbeat, 0x6007 quick stop on its loss), the master's heartbeat, NMT
operational. The cycle is hand-encoded (hw_bridge.pdo codecs): per bus, every
drive's RPDO1 then a SYNC; the stand-in or the real drives answer with their
TPDOs (on a CAN FD bus one 12-byte TPDO per drive, CANopen FD; on a classical
bus TPDO1 and TPDO2). After bring-up the master receives on its own thread (no notifier
threads, so no thread hand-off in the 1 kHz path; EMCY and SDO frames are
dispatched there too), and `write` returns when all of a cycle's feedback is
in, or when `feedback_wait_s` has passed.

Safety, on the master's side (a software stop is not a safety function: a real
robot needs a hardwired emergency stop that cuts motor power):
- each drive's power state is driven toward its target one CiA 402 transition
  per cycle; the target is Operation enabled only if the drive's group is
  enabled, the controller asks for torque, and no fault or quick stop is latched;
- a drive without feedback for `feedback_timeout_cycles` cycles, and every EMCY
  error, latch a fault until `fault_reset`; a faulted drive is disabled, and
  BusFeedback.fault tells the controller to hold;
- `quick_stop(group)` latches a quick stop until the group is enabled again.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import can
import canopen
import numpy as np
from canopen.pdo.base import PDO_NOT_VALID

from control_core.backend import Backend, BusFeedback, DriveCommand
from hw_bridge.bus_load import check_bus_load, format_bus_loads
from hw_bridge.can_bus import BusLink, TrafficStats
from hw_bridge.cia402 import (
    ABORT_QUICK_STOP,
    CYCLIC_SYNCHRONOUS_TORQUE,
    HOLD,
    State,
    next_command,
    state_of,
)
from hw_bridge.errors import BridgeError, ProtocolError
from hw_bridge.pdo import (
    DRIVE_EDS,
    DRIVE_RPDO1,
    DRIVE_TPDO1,
    DRIVE_TPDO2,
    DRIVE_TPDO_FD,
    IMU_EDS,
    IMU_LSB,
    IMU_TPDO1,
    IMU_TPDO2,
    IMU_TPDO3,
    MASTER_NODE_ID,
    QUAT_LSB,
    JointScaling,
    PdoCodec,
    PdoMapping,
    emcy_cob_id,
    heartbeat_cob_id,
    rpdo_cob_id,
    tpdo_cob_id,
)
from hw_bridge.recent import RecentValues
from hw_bridge.topology import Topology
from models.joints import BASE, N_ACTUATED, UPPER_BODY

log = logging.getLogger(__name__)
CIA402_PROFILE = 0x0192  # 0x1000 low word of a drive
NMT_OPERATIONAL_STATE = 0x05  # the master's heartbeat payload
LIVENESS_FAULT = -1  # fault code of a drive whose feedback stopped (EMCY codes are >= 0)
IMU_FIELDS = (slice(0, 4), slice(4, 7), slice(7, 10))  # of each IMU TPDO


class Group(enum.Enum):
    """Drive groups the operator switches together."""

    UPPER_BODY = "upper_body"
    BASE = "base"
    ALL = "all"

    @property
    def joints(self) -> slice:
        """The group's drives, a slice of the actuated joints (ACTUATED_JOINTS order)."""
        return _GROUP_JOINTS[self]


_GROUP_JOINTS = {Group.UPPER_BODY: UPPER_BODY, Group.BASE: BASE, Group.ALL: slice(0, N_ACTUATED)}
# The controlword for each (drive state, target state, fault reset requested): one lookup a drive a cycle.
_TARGETS = (State.OPERATION_ENABLED, State.SWITCH_ON_DISABLED, State.QUICK_STOP_ACTIVE)
_CONTROLWORD = {
    (state, target, reset): (next_command(state, target, reset) or HOLD[target]).value
    for state in State
    for target in _TARGETS
    for reset in (False, True)
}


@dataclass(frozen=True)
class Emcy:
    """One EMCY received: joint (or "imu"), code (CiA 301 error code), register, time_s (monotonic)."""

    joint: str
    code: int
    register: int
    time_s: float


@dataclass(frozen=True)
class MasterStats:
    """cycles: SYNCs sent; incomplete: cycles whose feedback was not all in within feedback_wait_s;
    latency_s: SYNC to last feedback frame of each complete cycle (last `latency_window` cycles, oldest first);
    faults: (12,) latched fault code per drive (0 none, LIVENESS_FAULT, or the EMCY code);
    traffic: frames received, unknown and malformed over all buses; emcy: every EMCY received."""

    cycles: int
    incomplete: int
    latency_s: np.ndarray
    faults: np.ndarray
    traffic: TrafficStats
    emcy: tuple[Emcy, ...]


class CanMaster(Backend):
    """The Backend of the control loop on a topology's buses."""

    DEFAULT_FEEDBACK_WAIT_S = 0.05

    def __init__(
        self,
        topology: Topology,
        *,
        feedback_wait_s: float = DEFAULT_FEEDBACK_WAIT_S,
        sdo_timeout_s: float = 0.3,
        latency_window=10000,
    ) -> None:
        loads = check_bus_load(topology)  # a topology over 100 % is refused here, over 80 % warned
        log.info("topology %s at %g Hz:\n%s", topology.name, topology.control_rate_hz, format_bus_loads(loads))
        if not 0 < feedback_wait_s <= 1.0:
            raise BridgeError(f"feedback_wait_s = {feedback_wait_s!r}: expected 0 < wait <= 1 s")
        self.topology = topology
        self.feedback_wait_s = feedback_wait_s
        self.sdo_timeout_s = sdo_timeout_s
        joints = topology.joints
        self.names = tuple(j.name for j in joints)
        self.links = {b.name: BusLink(b) for b in topology.buses}
        self.scaling = JointScaling.from_joints(topology.joints)
        self._rpdo = PdoCodec(DRIVE_RPDO1)
        self._tpdo1, self._tpdo2, self._tpdo_fd = PdoCodec(DRIVE_TPDO1), PdoCodec(DRIVE_TPDO2), PdoCodec(DRIVE_TPDO_FD)
        self._imu_codecs = (PdoCodec(IMU_TPDO1), PdoCodec(IMU_TPDO2), PdoCodec(IMU_TPDO3))
        # Per bus: (send_pdo, [(drive index, RPDO COB-ID)]) for the cycle.
        self._plan = [
            (link, [(i, rpdo_cob_id(1, j.node_id)) for i, j in enumerate(joints) if j.bus == name])
            for name, link in self.links.items()
        ]
        n = len(joints)
        # Decoded feedback, bus units, written by the frames' handlers on the cycle's thread (lists: a handler
        # per frame, 27 a cycle, writes single items, which lists take faster than arrays).
        self._position = [0] * n
        self._velocity = [0] * n
        self._torque = [0] * n
        self._state = [State.NOT_READY_TO_SWITCH_ON] * n
        self._imu = np.zeros(10)
        self._imu[0] = 1 / QUAT_LSB
        self._seen_tpdo1 = [False] * n  # this cycle's frames in, per drive
        self._seen_tpdo2 = [False] * n
        self._imu_seen = [False] * 3
        bus_names = list(self.links)
        self._bus_of = [bus_names.index(j.bus) for j in joints]
        self._imu_bus = bus_names.index(topology.imu.bus)
        # Frames each drive answers a cycle: its one FD TPDO on an FD bus, else TPDO1 and TPDO2; per bus, with
        # the IMU's three.
        self._drive_frames = [1 if topology.bus(j.bus).fd else 2 for j in joints]
        self._expected = [
            sum(k for j, k in zip(joints, self._drive_frames, strict=True) if j.bus == b) + 3 * (b == topology.imu.bus)
            for b in bus_names
        ]
        self._pending = list(self._expected)  # frames still expected this cycle, per bus
        self._lock = threading.Lock()  # the operator's requests (other threads) against the cycle
        # Safety state.
        self._allowed = np.zeros(n, bool)  # per group enable: the operator's
        self._quick_stop = np.zeros(n, bool)
        self._faults = np.zeros(n, int)
        self._reset = np.zeros(n, bool)
        self._missing = np.zeros(n, int)
        self._imu_missing = 0
        self._emcy: list[Emcy] = []
        self.cycles = 0
        self.incomplete = 0
        self._latency = RecentValues(latency_window)
        self._nodes: list[canopen.RemoteNode] = []
        self._heartbeats: list = []
        self._feedback: BusFeedback | None = None
        self._started = False
        # Called while a cycle's feedback is awaited, if set: serves simulated drives in this process
        # (StandIn.lockstep); returns whether they answered.
        self.idle: Callable[[], bool] | None = None

    # -- life cycle -------------------------------------------------------------------------------
    def start(self) -> CanMaster:
        """Connect, bring every node up over NMT and SDO, start the heartbeat, read the first feedback."""
        topo = self.topology
        for link in self.links.values():
            link.connect()
        try:
            for i, j in enumerate(topo.joints):
                self._nodes.append(self._add_node(self.links[j.bus], j.node_id, DRIVE_EDS, j.name, i))
            imu = self._add_node(self.links[topo.imu.bus], topo.imu.node_id, IMU_EDS, "imu", None)
            for node in (*self._nodes, imu):
                node.nmt.state = "PRE-OPERATIONAL"
            for i, node in enumerate(self._nodes):
                self._configure_drive(node, i)
            self._configure_imu(imu)
            for link in self.links.values():
                self._heartbeats.append(
                    link.network.send_periodic(
                        heartbeat_cob_id(MASTER_NODE_ID), [NMT_OPERATIONAL_STATE], topo.master_heartbeat_ms / 1000
                    )
                )
            for node in (*self._nodes, imu):
                node.nmt.state = "OPERATIONAL"
            for link in self.links.values():
                link.take_over()
            self._started = True
            self.write(DriveCommand(torque=np.zeros(len(self.names)), enable=np.zeros(len(self.names), bool)))
            if self.incomplete:
                missing = [name for name, got in zip(self.names, self._seen(), strict=True) if not got]
                raise BridgeError(f"no feedback at start from {', '.join(missing) or 'the IMU'}")
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        """Disable every drive (one last cycle), stop the heartbeat, leave Operational, disconnect."""
        if self._started:
            self._started = False
            self._allowed[:] = False
            for _ in range(3):  # Operation enabled -> Switch on disabled is one command; repeat for lost frames
                self._cycle(np.zeros(len(self.names)), np.zeros(len(self.names), bool))
        self.stop_heartbeat()
        for link in self.links.values():
            if link.bus is not None:
                try:
                    link.network.nmt.state = "PRE-OPERATIONAL"  # broadcast: no PDOs without a master
                except can.CanError as exc:  # the bus is gone (a simulated robot's process ended): nobody to tell
                    log.warning("bus %s: NMT pre-operational not sent: %s", link.spec.name, exc)
            link.disconnect()

    def __enter__(self) -> CanMaster:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()

    def _add_node(self, link: BusLink, node_id: int, eds, name: str, index: int | None) -> canopen.RemoteNode:
        node = canopen.RemoteNode(node_id, canopen.import_od(str(eds), node_id))
        node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout_s
        link.network.add_node(node)
        link.expect(node.sdo.tx_cobid, heartbeat_cob_id(node_id), emcy_cob_id(node_id))
        node.emcy.add_callback(lambda entry, name=name, index=index: self._on_emcy(name, index, entry))
        if index is None:
            for k, codec in enumerate(self._imu_codecs):
                link.subscribe(tpdo_cob_id(k + 1, node_id), lambda _c, d, _t, k=k, c=codec: self._on_imu(k, c, d))
        elif link.spec.fd:
            link.subscribe(tpdo_cob_id(1, node_id), lambda _c, d, _t, i=index: self._on_tpdo_fd(i, d))
        else:
            link.subscribe(tpdo_cob_id(1, node_id), lambda _c, d, _t, i=index: self._on_tpdo1(i, d))
            link.subscribe(tpdo_cob_id(2, node_id), lambda _c, d, _t, i=index: self._on_tpdo2(i, d))
        return node

    def _configure_drive(self, node: canopen.RemoteNode, i: int) -> None:
        j = self.topology.joints[i]
        device = node.sdo[0x1000].raw
        if device & 0xFFFF != CIA402_PROFILE:
            raise BridgeError(f"node {j.node_id} ({j.name}): device type 0x{device:08X} is not a CiA 402 drive")
        _configure_pdo(node, 0x1400, 0x1600, rpdo_cob_id(1, j.node_id), DRIVE_RPDO1)
        if self.topology.bus(j.bus).fd:  # CANopen FD: the whole feedback in TPDO1, TPDO2 off
            _configure_pdo(node, 0x1800, 0x1A00, tpdo_cob_id(1, j.node_id), DRIVE_TPDO_FD)
            node.sdo[0x1801][1].raw = tpdo_cob_id(2, j.node_id) | PDO_NOT_VALID
        else:
            _configure_pdo(node, 0x1800, 0x1A00, tpdo_cob_id(1, j.node_id), DRIVE_TPDO1)
            _configure_pdo(node, 0x1801, 0x1A01, tpdo_cob_id(2, j.node_id), DRIVE_TPDO2)
        node.sdo[0x6060].raw = CYCLIC_SYNCHRONOUS_TORQUE
        if node.sdo[0x6061].raw != CYCLIC_SYNCHRONOUS_TORQUE:
            raise BridgeError(f"node {j.node_id} ({j.name}): did not enter cyclic synchronous torque mode")
        node.sdo[0x6076].raw = round(1000 * j.rated_torque_nm)
        node.sdo[0x6072].raw = round(1000 * j.torque_limit_nm / j.rated_torque_nm)
        node.sdo[0x6007].raw = ABORT_QUICK_STOP  # on loss of the master
        node.sdo[0x1016][1].raw = (MASTER_NODE_ID << 16) | self.topology.heartbeat_consumer_ms
        node.sdo[0x1017].raw = 0  # the drives' liveness is their TPDOs

    def _configure_imu(self, node: canopen.RemoteNode) -> None:
        for k, mapping in enumerate((IMU_TPDO1, IMU_TPDO2, IMU_TPDO3)):
            _configure_pdo(node, 0x1800 + k, 0x1A00 + k, tpdo_cob_id(k + 1, node.id), mapping)

    # -- operator: drive groups -------------------------------------------------------------------
    def enable(self, group: Group) -> None:
        """Let the group's drives follow the controller's enable flags (and release a quick stop)."""
        self._allowed[group.joints] = True
        self._quick_stop[group.joints] = False

    def disable(self, group: Group) -> None:
        """Switch the group's drives off (brakes and dynamic braking hold the joints)."""
        self._allowed[group.joints] = False

    def quick_stop(self, group: Group) -> None:
        """Quick stop the group's drives; latched until `enable(group)`."""
        self._quick_stop[group.joints] = True

    def fault_reset(self, group: Group) -> None:
        """Clear the group's latched faults and send a fault reset to drives in Fault."""
        with self._lock:
            self._faults[group.joints] = 0
            self._missing[group.joints] = 0
            self._reset[group.joints] = True
            if group is Group.ALL:
                self._imu_missing = 0

    def stop_heartbeat(self) -> None:
        """Stop sending the master's heartbeat (the drives' consumers then quick stop): for tests and drills."""
        for task in self._heartbeats:
            task.stop()
        self._heartbeats.clear()

    def drive_states(self) -> tuple[State, ...]:
        """Each drive's CiA 402 state, from its last statusword (actuated order)."""
        return tuple(self._state)

    def faults(self) -> np.ndarray:
        """(12,) latched fault code per drive: 0 none, LIVENESS_FAULT, or the EMCY code."""
        return self._faults.copy()

    def stats(self) -> MasterStats:
        """The counters so far: cycles, incomplete cycles, recent latencies, latched faults, traffic and EMCYs."""
        return MasterStats(
            self.cycles,
            self.incomplete,
            self._latency.values(),
            self._faults.copy(),
            TrafficStats.total(link.counter.stats() for link in self.links.values()),
            tuple(self._emcy),
        )

    # -- the Backend ------------------------------------------------------------------------------
    def read(self) -> BusFeedback:
        """The feedback of the last cycle (start() runs the first); BridgeError before start()."""
        if self._feedback is None:
            raise BridgeError("no feedback yet: start() the master first")
        return self._feedback

    def write(self, command: DriveCommand) -> None:
        """One cycle: RPDOs and SYNC on every bus, then wait for the feedback."""
        if not self._started:
            raise BridgeError("the master is not started")
        self._cycle(np.asarray(command.torque, float), np.asarray(command.enable, bool))

    def _cycle(self, torque: np.ndarray, enable: np.ndarray) -> None:
        faulted = self._faults != 0
        drive_on = self._allowed & enable & ~faulted & ~self._quick_stop
        per_mille = self.scaling.per_mille(np.where(drive_on, torque, 0.0)).tolist()
        with self._lock:
            reset = self._reset.copy()
            self._reset[:] = False
        waived = faulted.tolist()  # a faulted drive's feedback is not waited for
        self._seen_tpdo1, self._seen_tpdo2 = waived, list(waived)
        self._imu_seen = [False] * 3
        pending = list(self._expected)
        for i in np.flatnonzero(faulted).tolist():
            pending[self._bus_of[i]] -= self._drive_frames[i]
        self._pending = pending
        targets = np.where(self._quick_stop, 2, np.where(drive_on, 0, 1)).tolist()  # index into _TARGETS
        words = [
            _CONTROLWORD[state, _TARGETS[target], r]
            for state, target, r in zip(self._state, targets, reset.tolist(), strict=True)
        ]
        pack = self._rpdo.pack
        sync_time = time.perf_counter()
        for link, drives in self._plan:
            for i, cob_id in drives:
                link.send_pdo(cob_id, pack(words[i], per_mille[i]))
            link.send_sync()
        deadline = sync_time + self.feedback_wait_s
        idle = self.idle
        for bus, (link, _) in enumerate(self._plan):
            while pending[bus] > 0:
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    break
                if idle is not None and (link.receive(0.0) or idle()):
                    continue  # a frame, or the drives in this process answered: look again
                if not link.receive(remaining):
                    break
        self.cycles += 1
        if any(pending):
            self.incomplete += 1
        else:
            self._latency.record(time.perf_counter() - sync_time)
        for link, _ in self._plan:  # whatever else came in: EMCY, SDO responses, heartbeats
            while link.receive(0.0):
                pass
        self._check_liveness()
        self._feedback = self._make_feedback()

    def _seen(self) -> list[bool]:
        """Per drive: both its TPDOs of this cycle are in (or it is faulted: not waited for)."""
        return [a and b for a, b in zip(self._seen_tpdo1, self._seen_tpdo2, strict=True)]

    def _check_liveness(self) -> None:
        with self._lock:  # against fault_reset
            got = np.array(self._seen())
            self._missing = np.where(got, 0, self._missing + 1)
            lost = (self._missing >= self.topology.feedback_timeout_cycles) & (self._faults == 0)
            self._faults[lost] = LIVENESS_FAULT
            self._imu_missing = 0 if all(self._imu_seen) else self._imu_missing + 1

    def _make_feedback(self) -> BusFeedback:
        s = self.scaling
        imu = self._imu * IMU_LSB
        quat = imu[0:4]
        norm = float(np.linalg.norm(quat))
        imu_lost = self._imu_missing >= self.topology.feedback_timeout_cycles
        fault = (self._faults != 0) | np.array([st in (State.FAULT, State.FAULT_REACTION_ACTIVE) for st in self._state])
        return BusFeedback(
            time_s=self.cycles * self.topology.period_s,
            position=s.position_si(self._position),
            velocity=s.velocity_si(self._velocity),
            torque=s.torque_si(self._torque),
            enabled=np.array([st is State.OPERATION_ENABLED for st in self._state]),
            fault=fault | imu_lost,
            imu_quat=quat / norm if norm > 0 else quat,  # i16 rounding leaves |q| = 1 +- 1e-4
            imu_gyro=imu[4:7],
            imu_accel=imu[7:10],
        )

    # -- the frames' handlers (on the cycle's thread) ------------------------------------------------
    def _drive_fields(self, i: int, codec: PdoCodec, data: bytearray) -> tuple[int, ...] | None:
        """The fields of drive i's TPDO, or None, counted as malformed, for a frame of another length."""
        if len(data) != codec.size:
            self._plan[self._bus_of[i]][0].counter.count_malformed()
            return None
        return codec.unpack(data)

    def _take_statusword(self, i: int, word: int) -> bool:
        """Drive i's state from its statusword; False, counted as malformed, for a word of no state."""
        try:
            self._state[i] = state_of(word)
        except ProtocolError:
            self._plan[self._bus_of[i]][0].counter.count_malformed()
            return False
        return True

    def _on_tpdo1(self, i: int, data: bytearray) -> None:
        fields = self._drive_fields(i, self._tpdo1, data)
        if fields is None:
            return
        self._position[i], self._velocity[i] = fields
        if not self._seen_tpdo1[i]:
            self._seen_tpdo1[i] = True
            self._pending[self._bus_of[i]] -= 1

    def _on_tpdo2(self, i: int, data: bytearray) -> None:
        fields = self._drive_fields(i, self._tpdo2, data)
        if fields is None or not self._take_statusword(i, fields[0]):
            return
        self._torque[i] = fields[1]
        if not self._seen_tpdo2[i]:
            self._seen_tpdo2[i] = True
            self._pending[self._bus_of[i]] -= 1

    def _on_tpdo_fd(self, i: int, data: bytearray) -> None:
        fields = self._drive_fields(i, self._tpdo_fd, data)
        if fields is None or not self._take_statusword(i, fields[2]):
            return
        self._position[i], self._velocity[i], _, self._torque[i] = fields
        if not self._seen_tpdo1[i]:
            self._seen_tpdo1[i] = self._seen_tpdo2[i] = True
            self._pending[self._bus_of[i]] -= 1

    def _on_imu(self, k: int, codec: PdoCodec, data: bytearray) -> None:
        if len(data) != codec.size:
            self._plan[self._imu_bus][0].counter.count_malformed()
            return
        self._imu[IMU_FIELDS[k]] = codec.unpack(data)
        if not self._imu_seen[k]:
            self._imu_seen[k] = True
            self._pending[self._imu_bus] -= 1

    def _on_emcy(self, name: str, index: int | None, entry) -> None:
        self._emcy.append(Emcy(name, entry.code, entry.register, time.monotonic()))
        if entry.code & 0xFF00 == 0:
            return  # "error reset / no error": the drive recovered; the master's latch waits for the operator
        with self._lock:
            if index is None:
                self._faults[:] = np.where(self._faults == 0, entry.code, self._faults)
            elif self._faults[index] == 0:
                self._faults[index] = entry.code


def _configure_pdo(node: canopen.RemoteNode, comm: int, mapping_index: int, cob_id: int, mapping: PdoMapping) -> None:
    """CiA 301 remapping: invalidate, clear, map, count, synchronous every SYNC, validate."""
    sdo = node.sdo
    sdo[comm][1].raw = cob_id | PDO_NOT_VALID
    sdo[mapping_index][0].raw = 0
    for k, value in enumerate(mapping.mapping_values(), start=1):
        sdo[mapping_index][k].raw = value
    sdo[mapping_index][0].raw = len(mapping.entries)
    sdo[comm][2].raw = 1
    sdo[comm][1].raw = cob_id
