"""A simulated CANopen node: what every stand-in device (drive, IMU) shares.

The object dictionary comes from one of the project's EDS files, served by
canopen's LocalNode (SDO server, NMT slave, EMCY producer). canopen has no
SYNC-driven PDOs, so this class adds them: PDO mappings written over SDO (CiA 301
procedure: COB-ID invalid, sub 0 = 0, entries, sub 0 = n, COB-ID valid) are
compiled into struct codecs, and `send_tpdos` sends the synchronous TPDOs from
the node's live values. Values are kept in bus units (ints) by object address,
and hold their EDS defaults from power-on until the device writes them.

What CiA 301 asks of every device and canopen's LocalNode leaves to it: the error
register 0x1001 and the pre-defined error field 0x1003 follow the EMCYs (`emcy`,
`emcy_reset`); in NMT Stopped the node answers NMT and sends its heartbeat only
(no SDO reply, no PDO, no EMCY).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import canopen
from canopen.objectdictionary import ODVariable
from canopen.pdo.base import PDO_NOT_VALID
from canopen.sdo import SdoAbortedError

from hw_bridge.can_bus import BusLink
from hw_bridge.errors import ProtocolError
from hw_bridge.pdo import MappedObject, PdoCodec, PdoMapping

# SDO abort codes (CiA 301)
ABORT_VALUE_RANGE = 0x06090030
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_STATE = 0x08000022  # "data cannot be transferred or stored because of the present device state"
_NMT_RESET_COMMUNICATION, _NMT_PRE_OPERATIONAL = 0x82, 0x80
ERROR_REGISTER, ERROR_FIELD = 0x1001, 0x1003
ERROR_REGISTER_GENERIC = 0x01  # bit 0 of 0x1001: set while any error is (CiA 301)

Address = tuple[int, int]


class Pdo:
    """One PDO of a node: COB-ID, valid flag and compiled codec (None while unmapped)."""

    __slots__ = ("addresses", "cob_id", "codec", "valid")

    def __init__(self) -> None:
        self.cob_id = 0
        self.valid = False
        self.codec: PdoCodec | None = None
        self.addresses: tuple[Address, ...] = ()

    def set_mapping(self, mapping: PdoMapping | None) -> None:
        """Compile a mapping into the PDO's codec and addresses (None: unmapped)."""
        self.codec = PdoCodec(mapping) if mapping else None
        self.addresses = tuple((e.index, e.subindex) for e in mapping.entries) if mapping else ()


class SimulatedNode:
    """A LocalNode on `link` with synchronous TPDOs; subclasses add their device's behaviour.

    tx: (communication index, mapping index) of each TPDO; tx_objects: the objects they may map.
    """

    def __init__(
        self,
        node_id: int,
        eds: Path,
        link: BusLink,
        tx: tuple[tuple[int, int], ...],
        tx_objects: Mapping[Address, MappedObject],
    ) -> None:
        self.node_id = node_id
        self.link = link
        self.node = canopen.LocalNode(node_id, canopen.import_od(str(eds), node_id))
        link.network.add_node(self.node)
        # SDO requests through the NMT state's gate: a Stopped node does not answer them.
        link.network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        link.subscribe(self.node.sdo.rx_cobid, self._on_sdo_request)
        self._tx_indices = tx
        self._tx_objects = tx_objects
        self.tpdos = tuple(Pdo() for _ in tx)
        self._defaults: dict[Address, int] = {}
        self.values: dict[Address, int] = {}
        self.track(tx_objects)
        self._error_fields = len(self.node.object_dictionary[ERROR_FIELD]) - 1  # sub 0 counts them
        self.error_register = 0
        self.error_history: list[int] = []  # 0x1003 sub 1.., newest first
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        link.subscribe(0, self._after_nmt)  # after the LocalNode's own NMT handler

    def track(self, addresses) -> None:
        """Keep these objects' live values here (bus units), starting from their EDS defaults."""
        od = self.node.object_dictionary
        for index, subindex in addresses:
            entry = od[index]
            variable = entry if isinstance(entry, ODVariable) else entry[subindex]
            self._defaults[index, subindex] = int(variable.default or 0)
        self.values.update(self._defaults)

    @property
    def operational(self) -> bool:
        """The node is in NMT Operational."""
        return self.node.nmt.state == "OPERATIONAL"

    @property
    def stopped(self) -> bool:
        """The node is in NMT Stopped (it answers NMT only and sends its heartbeat)."""
        return self.node.nmt.state == "STOPPED"

    def power_on(self) -> None:
        """Power-on or NMT reset: EDS defaults, boot-up message, pre-operational (the link must be connected)."""
        self.node.data_store.clear()
        self.values.update(self._defaults)
        self.error_register = 0
        self.error_history.clear()
        self.reset()
        for pdo, (comm, mapping) in zip(self.tpdos, self._tx_indices, strict=True):
            self._load_pdo(pdo, comm, mapping, self._tx_objects)
        self.node.nmt.send_command(_NMT_RESET_COMMUNICATION)  # INITIALISING: sends the boot-up message
        self.node.nmt.send_command(_NMT_PRE_OPERATIONAL)

    def reset(self) -> None:
        """The device's own state at power-on (subclasses)."""

    def _after_nmt(self, _cob_id: int, data: bytearray, _timestamp: float) -> None:
        if len(data) == 2 and data[1] in (0, self.node_id):
            if self.node.nmt.state == "INITIALISING":  # reset node / reset communication
                self.power_on()
            else:
                self.on_nmt_state()

    def on_nmt_state(self) -> None:
        """The NMT state changed to anything but a reset (subclasses)."""

    def _on_sdo_request(self, cob_id: int, data: bytearray, timestamp: float) -> None:
        if not self.stopped:
            self.node.sdo.on_request(cob_id, data, timestamp)

    # -- errors -----------------------------------------------------------------------------------
    def emcy(self, code: int, register: int) -> None:
        """An error: 0x1001 gains `register`'s bits (and the generic one), 0x1003 the code, newest first,
        and the EMCY carries both. A Stopped node records it and sends nothing."""
        self.error_register |= register | ERROR_REGISTER_GENERIC
        self.error_history = [code, *self.error_history][: self._error_fields]
        if not self.stopped:
            self.node.emcy.send(code, self.error_register)

    def emcy_reset(self) -> None:
        """Every error cleared: 0x1001 = 0 and the "error reset / no error" EMCY; 0x1003 keeps the history
        until a master writes 0 to its sub-index 0."""
        self.error_register = 0
        if not self.stopped:
            self.node.emcy.reset(0)

    # -- object dictionary ------------------------------------------------------------------------
    def _on_read(self, index: int, subindex: int, od) -> int | None:
        if index == ERROR_REGISTER:
            return self.error_register
        if index == ERROR_FIELD:
            history = self.error_history
            return len(history) if subindex == 0 else (history[subindex - 1] if subindex <= len(history) else 0)
        return self.values.get((index, subindex))

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        value = od.decode_raw(data)
        if index == ERROR_FIELD and subindex == 0:
            if value != 0:
                raise SdoAbortedError(ABORT_VALUE_RANGE)  # only 0 may be written: it clears the history
            self.error_history.clear()
        for pdo, (comm, mapping) in zip(self.tpdos, self._tx_indices, strict=True):
            if index == comm:
                self._write_comm(pdo, subindex, value, synchronous_only=True)
            elif index == mapping and subindex == 0:
                self._write_mapping(pdo, index, value, self._tx_objects)

    def _write_comm(self, pdo: Pdo, subindex: int, value: int, synchronous_only: bool) -> None:
        if subindex == 1:
            if self.operational:
                raise SdoAbortedError(ABORT_STATE)
            pdo.cob_id, pdo.valid = value & 0x7FF, not value & PDO_NOT_VALID
        elif subindex == 2 and synchronous_only and value != 1:
            raise SdoAbortedError(ABORT_VALUE_RANGE)  # TPDOs are synchronous, sent on every SYNC

    def _write_mapping(self, pdo: Pdo, index: int, count: int, known: Mapping[Address, MappedObject]) -> None:
        if self.operational:
            raise SdoAbortedError(ABORT_STATE)
        values = [self.node.sdo[index][k].raw for k in range(1, count + 1)]
        try:
            mapping = PdoMapping.from_mapping_values(f"0x{index:04X}", values, known) if count else None
        except ProtocolError as exc:
            raise SdoAbortedError(ABORT_PDO_LENGTH if exc.what.endswith("size") else ABORT_NOT_MAPPABLE) from None
        if mapping is not None and mapping.fd_only and not self.link.spec.fd:
            raise SdoAbortedError(ABORT_PDO_LENGTH)  # over 8 bytes: a CAN FD frame, and this bus is classical
        pdo.set_mapping(mapping)

    def _load_pdo(self, pdo: Pdo, comm: int, mapping: int, known: Mapping[Address, MappedObject]) -> None:
        cob = self.node.sdo[comm][1].raw
        pdo.cob_id, pdo.valid = cob & 0x7FF, not cob & PDO_NOT_VALID
        count = self.node.sdo[mapping][0].raw
        values = [self.node.sdo[mapping][k].raw for k in range(1, count + 1)]
        pdo.set_mapping(PdoMapping.from_mapping_values(f"0x{mapping:04X}", values, known) if count else None)

    # -- the cycle --------------------------------------------------------------------------------
    def send_tpdos(self) -> None:
        """The synchronous TPDOs from the current values (in Operational only, CiA 301)."""
        if not self.operational:
            return
        values, send = self.values, self.link.send_pdo
        for pdo in self.tpdos:
            if pdo.valid and pdo.codec:
                send(pdo.cob_id, pdo.codec.pack(*[values[a] for a in pdo.addresses]))
