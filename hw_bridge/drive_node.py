"""One simulated CiA 402 drive: what a real amplifier does on the bus.

On top of the generic node (hw_bridge.sim_node): RPDO1 is latched and takes
effect at the next SYNC (cyclic synchronous torque, 0x6060 = 10); the 402 state
machine runs on the controlwords (by PDO, or by SDO at once); torque is applied
only in Operation enabled, clipped at the drive's own limit 0x6072; the drive
watches the master's heartbeat (0x1016) and reacts per 0x6007 with an EMCY;
simulated faults latch until a fault reset.
"""

from __future__ import annotations

from canopen.sdo import SdoAbortedError

from hw_bridge.can_bus import BusLink
from hw_bridge.cia402 import (
    ABORT_DISABLE_VOLTAGE,
    ABORT_FAULT,
    ABORT_NO_ACTION,
    ABORT_QUICK_STOP,
    CYCLIC_SYNCHRONOUS_TORQUE,
    DriveStateMachine,
    State,
)
from hw_bridge.pdo import DRIVE_EDS, DRIVE_RX_OBJECTS, DRIVE_TX_OBJECTS, MASTER_NODE_ID
from hw_bridge.sim_node import ABORT_VALUE_RANGE, Pdo, SimulatedNode
from hw_bridge.topology import JointSpec

EMCY_HEARTBEAT_LOST = 0x8130  # "life guard error or heartbeat error"
EMCY_OVERCURRENT = 0x2310  # "continuous over current", for simulated drive faults
ERROR_REGISTER_CURRENT, ERROR_REGISTER_COMMUNICATION = 0x02, 0x10  # bits of 0x1001
CONTROLWORD, TARGET_TORQUE = (0x6040, 0), (0x6071, 0)
POSITION, VELOCITY, STATUS, TORQUE = (0x6064, 0), (0x606C, 0), (0x6041, 0), (0x6077, 0)
_RPDO1 = (0x1400, 0x1600)


class SimulatedDrive(SimulatedNode):
    """The drive of joint `spec` on `link`. Its motor data (0x6076 rated torque, 0x6072 max torque) start
    at the EDS defaults, as a drive out of its box does, until a master writes them; the torque it applies
    is per mille of its own 0x6076."""

    def __init__(self, spec: JointSpec, link: BusLink) -> None:
        self.spec = spec
        self.rpdo = Pdo()
        super().__init__(spec.node_id, DRIVE_EDS, link, ((0x1800, 0x1A00), (0x1801, 0x1A01)), DRIVE_TX_OBJECTS)
        self.track(DRIVE_RX_OBJECTS)
        self.reset()

    def reset(self) -> None:
        """The drive's own power-on state: Switch on disabled, cyclic synchronous torque, no heartbeat watched, quick
        stop on its loss, no fault, motor data at the EDS defaults, and RPDO1 unmapped."""
        self.machine = DriveStateMachine()
        self.machine.tick(stopped=True)  # initialisation completes at power-on: Switch on disabled
        self.mode = CYCLIC_SYNCHRONOUS_TORQUE
        self.consumer_ms = 0  # 0x1016: the master's heartbeat; 0 = not watched
        self.abort_option = ABORT_QUICK_STOP
        self._master_heard_s: float | None = None
        self.master_lost = False
        self.error_code = 0
        self._controlword: int | None = None  # latched from the last RPDO, applied at SYNC
        od = self.node.object_dictionary
        self.rated_torque_mnm = int(od[0x6076].default)
        self.max_torque_per_mille = int(od[0x6072].default)
        if self.rpdo.cob_id:
            self.link.network.unsubscribe(self.rpdo.cob_id, self._on_rpdo)
            self.rpdo.cob_id = 0

    def power_on(self) -> None:
        """SimulatedNode's power-on, then RPDO1's mapping loaded and its COB-ID subscribed."""
        super().power_on()
        self._load_pdo(self.rpdo, *_RPDO1, DRIVE_RX_OBJECTS)
        self.link.subscribe(self.rpdo.cob_id, self._on_rpdo)

    def on_nmt_state(self) -> None:
        """Leaving Operational while in Operation enabled aborts the connection (per 0x6007): no PDO can command the
        drive any longer."""
        if not self.operational and self.machine.state is State.OPERATION_ENABLED:
            self._abort_connection()  # out of Operational no PDO can command the drive

    # -- object dictionary ------------------------------------------------------------------------
    def _on_read(self, index: int, subindex: int, od) -> int | None:
        if index == 0x6041:
            return self.machine.statusword
        if index == 0x6061:
            return self.mode
        if index == 0x603F:
            return self.error_code
        return super()._on_read(index, subindex, od)

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        value = od.decode_raw(data)
        if index == 0x6040:  # a controlword by SDO acts at once
            self.values[CONTROLWORD] = value
            self._apply_controlword(value)
        elif index == 0x6071:
            self.values[TARGET_TORQUE] = value
        elif index == 0x6060:
            if value != CYCLIC_SYNCHRONOUS_TORQUE:
                raise SdoAbortedError(ABORT_VALUE_RANGE)  # the only mode this drive implements
            self.mode = value
        elif index == 0x6072:
            self.max_torque_per_mille = value
        elif index == 0x6076:
            if value == 0:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            self.rated_torque_mnm = value
        elif index == 0x6007:
            if value not in (ABORT_NO_ACTION, ABORT_FAULT, ABORT_DISABLE_VOLTAGE, ABORT_QUICK_STOP):
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            self.abort_option = value
        elif index == 0x605A:
            if value != self.machine.quick_stop_option_code:
                raise SdoAbortedError(ABORT_VALUE_RANGE)  # fixed: slow down, then Switch on disabled
        elif index == 0x1016 and subindex == 1:
            producer, time_ms = value >> 16 & 0x7F, value & 0xFFFF
            self.consumer_ms = time_ms if producer == MASTER_NODE_ID else 0
            self._master_heard_s, self.master_lost = None, False
        elif index == _RPDO1[0]:
            old = self.rpdo.cob_id
            self._write_comm(self.rpdo, subindex, value, synchronous_only=False)
            if self.rpdo.cob_id != old:
                if old:
                    self.link.network.unsubscribe(old, self._on_rpdo)
                self.link.subscribe(self.rpdo.cob_id, self._on_rpdo)
        elif index == _RPDO1[1] and subindex == 0:
            self._write_mapping(self.rpdo, index, value, DRIVE_RX_OBJECTS)
        else:
            super()._on_write(index, subindex, od, data)

    # -- the cycle --------------------------------------------------------------------------------
    def _on_rpdo(self, _cob_id: int, data: bytearray, _timestamp: float) -> None:
        pdo = self.rpdo
        if not (self.operational and pdo.valid and pdo.codec):
            return  # PDOs are exchanged in Operational only (CiA 301)
        if len(data) != pdo.codec.size:
            self.link.counter.count_malformed()
            return
        for address, value in zip(pdo.addresses, pdo.codec.unpack(data), strict=True):
            self.values[address] = value
        if CONTROLWORD in pdo.addresses:
            self._controlword = self.values[CONTROLWORD]

    def on_sync(self) -> None:
        """Apply the controlword latched since the last SYNC."""
        if self._controlword is not None and self.operational:
            self._apply_controlword(self._controlword)
        self._controlword = None

    def _apply_controlword(self, controlword: int) -> None:
        was = self.machine.state
        self.machine.on_controlword(controlword)
        if was is State.FAULT and self.machine.state is not State.FAULT:  # a fault reset
            self.error_code = 0
            self.emcy_reset()

    @property
    def torque_enabled(self) -> bool:
        """The power stage drives the joint: Operation enabled, in torque mode, in Operational."""
        return self.machine.torque_enabled and self.operational and self.mode == CYCLIC_SYNCHRONOUS_TORQUE

    def target_per_mille(self) -> int:
        """The commanded torque, per mille of rated torque, clipped at this drive's own limit (0x6072);
        applied only while `torque_enabled`."""
        limit = self.max_torque_per_mille
        return max(-limit, min(limit, self.values[TARGET_TORQUE]))

    def publish(self, position: int, velocity: int, torque: int, stopped: bool, send: bool = True) -> None:
        """At the SYNC, the joint sampled (bus units): the state machine's automatic transitions, then the
        TPDOs (unless not `send`: no SYNC came on this drive's bus)."""
        self.machine.tick(stopped=stopped)
        values = self.values
        values[POSITION], values[VELOCITY], values[TORQUE] = position, velocity, torque
        values[STATUS] = self.machine.statusword
        if send:
            self.send_tpdos()

    # -- safety -----------------------------------------------------------------------------------
    def heard_master(self, now_s: float) -> None:
        """The master's heartbeat came in at now_s (monotonic, s): the consumer's silence starts over, and a lost master
        counts as back."""
        self._master_heard_s = now_s
        self.master_lost = False

    def check_master(self, now_s: float) -> None:
        """Heartbeat consumer: after the first heartbeat, silence longer than 0x1016 aborts the connection."""
        if self.consumer_ms == 0 or self._master_heard_s is None or self.master_lost:
            return
        if now_s - self._master_heard_s > self.consumer_ms / 1000:
            self.master_lost = True
            self._abort_connection()
            self._emcy(EMCY_HEARTBEAT_LOST, ERROR_REGISTER_COMMUNICATION)

    def _abort_connection(self) -> None:
        if self.abort_option == ABORT_FAULT:
            self.machine.on_fault()
        elif self.abort_option == ABORT_DISABLE_VOLTAGE:
            self.machine.on_controlword(0x00)
        elif self.abort_option == ABORT_QUICK_STOP:
            self.machine.quick_stop()

    def inject_fault(self, code: int = EMCY_OVERCURRENT) -> None:
        """A simulated drive fault (e.g. over current): Fault reaction, EMCY, latched until a fault reset."""
        self.machine.on_fault()
        self._emcy(code, ERROR_REGISTER_CURRENT)

    def _emcy(self, code: int, register: int) -> None:
        self.error_code = code
        self.emcy(code, register)
