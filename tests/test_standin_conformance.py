"""The stand-in's nodes as CiA 301 / 402 devices, tried with a master built on canopen alone (RemoteNode
from the EDS files, canopen's SDO, NMT and EMCY consumers), never the project's own master."""

from __future__ import annotations

import dataclasses
import time

import can
import canopen
import pytest
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from hw_bridge.pdo import DRIVE_EDS, IMU_EDS, MASTER_NODE_ID, SYNC_COB_ID, heartbeat_cob_id, tpdo_cob_id
from hw_bridge.sim_node import ABORT_PDO_LENGTH, ABORT_VALUE_RANGE
from hw_bridge.standin import SYNC_LOST_S, StandIn, world_for
from tests.bridge_fixtures import private_topology, tap, wait_until

pytestmark = pytest.mark.slow  # the stand-in's buses served and clocked

OVERCURRENT, OVERTEMPERATURE, HEARTBEAT_LOST = 0x2310, 0x4310, 0x8130
NMT_STOPPED = 4  # the heartbeat's state byte


class Bench:
    """A stand-in on private virtual buses, a canopen master network on `bus`, and a tap on every bus."""

    def __init__(self, bus: str) -> None:
        self.topology = private_topology()
        self.standin = StandIn(self.topology, world_for(self.topology, "flat"))
        self.network = canopen.Network()
        self.bus = bus
        self.taps = {b.name: tap(self.topology, b.name) for b in self.topology.buses}

    def __enter__(self) -> Bench:
        self.standin.start()
        self.network.connect(interface="virtual", channel=self.topology.bus(self.bus).channel)
        return self

    def __exit__(self, *_exc) -> None:
        self.network.disconnect()
        self.standin.stop()
        for t in self.taps.values():
            t.shutdown()

    def node(self, node_id: int, eds) -> canopen.RemoteNode:
        node = canopen.RemoteNode(node_id, str(eds))
        node.sdo.RESPONSE_TIMEOUT = 0.2
        self.network.add_node(node)
        return node

    def sync_every_bus(self) -> None:
        """One cycle's SYNC on every bus, then wait for the stand-in to step it."""
        self.sync(*self.taps)

    def sync(self, *buses: str) -> None:
        """One cycle's SYNC on these buses, then wait for the stand-in to step it."""
        cycles = self.standin.cycles
        for bus in buses:
            self.taps[bus].send(can.Message(arbitration_id=SYNC_COB_ID, data=b"", is_extended_id=False))
        assert wait_until(lambda: self.standin.cycles > cycles), "the stand-in steps once SYNC is on every bus"

    def frames(self, bus: str, seconds: float, during=None) -> list[can.Message]:
        """What the tap on `bus` receives while `during()` runs and `seconds` after (not what came before)."""
        t = self.taps[bus]
        while t.recv(0.0) is not None:
            pass
        if during is not None:
            during()
        out, end = [], time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            msg = t.recv(left)
            if msg is not None:
                out.append(msg)
        return out


def _variables(od):
    for entry in od.values():
        yield from [entry] if isinstance(entry, ODVariable) else entry.values()


@pytest.mark.parametrize("device", ["drive", "imu"])
def test_every_object_reads_its_eds_default_before_the_first_cycle(device):
    """Power-on values are the EDS defaults, the live ones too (the IMU's quaternion is the identity, the
    drive's statusword Switch on disabled, its motor data the EDS's until a master writes them)."""
    topo = private_topology()
    spec = topo.joint("hip") if device == "drive" else topo.imu
    eds = DRIVE_EDS if device == "drive" else IMU_EDS
    with Bench(spec.bus) as bench:
        node = bench.node(spec.node_id, eds)
        checked = 0
        for variable in _variables(node.object_dictionary):
            if not variable.readable:
                continue
            entry = node.sdo[variable.index]
            sdo = entry if isinstance(node.object_dictionary[variable.index], ODVariable) else entry[variable.subindex]
            assert sdo.raw == variable.default, f"0x{variable.index:04X} sub {variable.subindex} ({variable.name})"
            checked += 1
        assert checked > 40 and bench.standin.cycles == 0


def test_the_error_register_and_the_error_field_follow_the_emcys():
    """0x1001 is the EMCY's register byte; 0x1003 lists the codes newest first, sub 0 their count; a fault
    reset sends "no error" and clears 0x1001, and writing 0 to 0x1003 sub 0 (only 0) clears the list."""
    topo = private_topology()
    hip = topo.joint("hip")
    with Bench(hip.bus) as bench:
        node = bench.node(hip.node_id, DRIVE_EDS)
        drive = bench.standin.drive("hip")
        assert (node.sdo[0x1001].raw, node.sdo[0x1003][0].raw) == (0, 0)
        drive.inject_fault(OVERCURRENT)
        assert wait_until(lambda: len(node.emcy.log) == 1)
        drive.inject_fault(OVERTEMPERATURE)
        assert wait_until(lambda: len(node.emcy.log) == 2)
        first, second = node.emcy.log
        assert (first.code, second.code) == (OVERCURRENT, OVERTEMPERATURE)
        register = node.sdo[0x1001].raw
        assert register & 0x01 and register == second.register  # generic error bit, carried by the EMCY
        assert node.sdo[0x1003][0].raw == 2
        assert [node.sdo[0x1003][k].raw & 0xFFFF for k in (1, 2)] == [OVERTEMPERATURE, OVERCURRENT]
        for _ in range(3):  # Fault reaction active, then Fault
            bench.sync_every_bus()
        node.sdo[0x6040].raw = 0x80  # fault reset
        assert wait_until(lambda: len(node.emcy.log) == 3)
        assert node.emcy.log[-1].code == 0 and not node.emcy.active
        assert node.sdo[0x1001].raw == 0
        assert node.sdo[0x1003][0].raw == 2  # the history stays until the master clears it
        with pytest.raises(SdoAbortedError) as refused:
            node.sdo[0x1003][0].raw = 1
        assert refused.value.code == ABORT_VALUE_RANGE
        node.sdo[0x1003][0].raw = 0
        assert node.sdo[0x1003][0].raw == 0 and node.sdo[0x1003][1].raw == 0


def test_a_stopped_node_answers_nmt_and_sends_its_heartbeat_only():
    """In NMT Stopped: no SDO reply, no PDO at SYNC, no EMCY; the heartbeat goes on (state 4) and NMT
    brings the node back."""
    topo = private_topology()
    hip = topo.joint("hip")
    with Bench(hip.bus) as bench:
        node = bench.node(hip.node_id, DRIVE_EDS)
        node.sdo[0x1017].raw = 10  # produce a heartbeat every 10 ms
        node.nmt.state = "OPERATIONAL"
        tpdos = {tpdo_cob_id(1, hip.node_id), tpdo_cob_id(2, hip.node_id)}
        seen = {m.arbitration_id for m in bench.frames(hip.bus, 0.1, bench.sync_every_bus)}
        assert tpdos | {heartbeat_cob_id(hip.node_id)} <= seen
        node.nmt.state = "STOPPED"
        time.sleep(0.05)
        with pytest.raises(SdoCommunicationError):
            _ = node.sdo[0x6041].raw

        def fault_and_cycles() -> None:
            bench.standin.drive("hip").inject_fault(OVERCURRENT)
            for _ in range(3):
                bench.sync_every_bus()

        frames = bench.frames(hip.bus, 0.1, fault_and_cycles)
        own = {m.arbitration_id for m in frames} & ({heartbeat_cob_id(hip.node_id), node.sdo.tx_cobid} | tpdos)
        own |= {m.arbitration_id for m in frames if m.arbitration_id == 0x80 + hip.node_id}  # its EMCY
        assert own == {heartbeat_cob_id(hip.node_id)}, [hex(c) for c in sorted(own)]
        beats = [m for m in frames if m.arbitration_id == heartbeat_cob_id(hip.node_id)]
        assert len(beats) >= 5 and all(m.data[0] == NMT_STOPPED for m in beats)
        assert not node.emcy.log
        node.nmt.state = "PRE-OPERATIONAL"
        time.sleep(0.05)
        assert node.sdo[0x1001].raw & 0x01  # recorded while Stopped, not sent
        assert node.sdo[0x1003][1].raw & 0xFFFF == OVERCURRENT
        node.sdo[0x6040].raw = 0x80  # fault reset
        node.nmt.state = "OPERATIONAL"
        assert tpdos <= {m.arbitration_id for m in bench.frames(hip.bus, 0.05, bench.sync_every_bus)}


def test_every_bus_is_served_whether_or_not_the_others_are_clocked():
    """SDO on a bus whose SYNC is in while another bus's is awaited; a master that clocks one bus only: the
    cycles step on its SYNC alone (after SYNC_LOST_S, or at once when it laps the others), its drives answer
    with TPDOs, the others' drives
    send none and still answer SDO; the heartbeat consumers of every bus trip only when the master's
    heartbeat on that bus stops."""
    topo = private_topology()
    hip, wheel = topo.joint("hip"), topo.joint("wheel_1")
    assert hip.bus != wheel.bus
    with Bench(hip.bus) as bench:
        other = canopen.Network()
        other.connect(interface="virtual", channel=bench.topology.bus(wheel.bus).channel)
        try:
            a = bench.node(hip.node_id, DRIVE_EDS)
            b = canopen.RemoteNode(wheel.node_id, str(DRIVE_EDS))
            other.add_node(b)
            for node in (a, b):
                node.sdo.RESPONSE_TIMEOUT = 0.05  # well inside SYNC_LOST_S
                node.sdo[0x1016][1].raw = (MASTER_NODE_ID << 16) | 200  # consumer: 200 ms
                node.nmt.state = "OPERATIONAL"
            beat = can.Message(arbitration_id=heartbeat_cob_id(MASTER_NODE_ID), data=[5], is_extended_id=False)
            beats = {bus: bench.taps[bus].send_periodic(beat, 0.02) for bus in (hip.bus, wheel.bus)}
            bench.sync_every_bus()  # every bus clocked
            bench.taps[hip.bus].send(can.Message(arbitration_id=SYNC_COB_ID, data=b"", is_extended_id=False))
            time.sleep(0.01)  # the hip's bus has its SYNC, the others are awaited
            assert a.sdo[0x6041].raw and b.sdo[0x6041].raw
            assert bench.standin.cycles == 1
            assert wait_until(lambda: bench.standin.cycles == 2, SYNC_LOST_S + 0.5), "the cycle goes on without them"
            bench.sync_every_bus()  # every bus clocked again
            started = time.monotonic()
            for _ in range(2):  # the master goes on to the next cycle on the hip's bus alone: a lap
                bench.taps[hip.bus].send(can.Message(arbitration_id=SYNC_COB_ID, data=b"", is_extended_id=False))
            assert wait_until(lambda: bench.standin.cycles == 5), "the lap unclocks the others: both cycles step"
            assert time.monotonic() - started < SYNC_LOST_S / 2

            def clock_the_hip_bus() -> None:
                for _ in range(50):
                    bench.sync(hip.bus)

            own = {tpdo_cob_id(1, hip.node_id), tpdo_cob_id(1, wheel.node_id)}
            frames = bench.frames(hip.bus, 0.05, clock_the_hip_bus) + bench.frames(wheel.bus, 0.05)
            assert {m.arbitration_id for m in frames} & own == {tpdo_cob_id(1, hip.node_id)}
            assert bench.standin.cycles == 55 and a.sdo[0x6041].raw and b.sdo[0x6041].raw
            assert not a.emcy.log and not b.emcy.log, "the consumers heard the master on every bus"
            beats[wheel.bus].stop()
            assert wait_until(lambda: b.emcy.log, 1.0), "the wheel's bus lost the master's heartbeat"
            assert b.emcy.log[0].code == HEARTBEAT_LOST
            time.sleep(0.3)
            assert not a.emcy.log
            beats[hip.bus].stop()
        finally:
            other.disconnect()


def test_a_drive_takes_a_pdo_over_8_bytes_on_a_can_fd_bus_only():
    """CANopen FD: the master's 12-byte TPDO1 (the whole feedback); a classical bus's drive refuses it."""
    mapping = [0x60640020, 0x606C0020, 0x60410010, 0x60770010]  # position, velocity, statusword, torque

    def remap(bench: Bench) -> None:
        hip = bench.node(bench.topology.joint("hip").node_id, DRIVE_EDS)
        hip.nmt.state = "PRE-OPERATIONAL"
        hip.sdo[0x1A00][0].raw = 0
        for k, value in enumerate(mapping, start=1):
            hip.sdo[0x1A00][k].raw = value
        hip.sdo[0x1A00][0].raw = len(mapping)

    with Bench("torso") as bench:  # the sim preset's buses are CAN FD
        remap(bench)
    classical = Bench("torso")
    classical.topology = dataclasses.replace(
        classical.topology,
        buses=tuple(dataclasses.replace(b, fd=False, data_bitrate=None) for b in classical.topology.buses),
    )
    classical.standin = StandIn(classical.topology, world_for(classical.topology, "flat"))
    with classical, pytest.raises(SdoAbortedError) as err:
        remap(classical)
    assert err.value.code == ABORT_PDO_LENGTH
