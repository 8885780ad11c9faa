"""The CAN bridge end to end on python-can virtual buses: stand-in drives, the master, and their safety.

Every test runs on private channels and fails if it leaves a bus thread running.
"""

from __future__ import annotations

import dataclasses
import time

import can
import canopen
import numpy as np
import pytest

from control_core.backend import DriveCommand
from hw_bridge.cia402 import State
from hw_bridge.drive_node import EMCY_HEARTBEAT_LOST, EMCY_OVERCURRENT
from hw_bridge.errors import BridgeError, BusLoadError
from hw_bridge.master import LIVENESS_FAULT, CanMaster, Group
from hw_bridge.pdo import DRIVE_EDS, SYNC_COB_ID, rpdo_cob_id, tpdo_cob_id
from hw_bridge.standin import StandIn, world_for
from tests.bridge_fixtures import private_topology, tap, wait_until

pytestmark = pytest.mark.usefixtures("no_leaks")
ALL_ON = np.ones(12, bool)
HIP = 4


@pytest.fixture(params=["own thread", "lockstep"])
def bridge(request):
    """Stand-in and master on a private copy of the sim topology, every group armed; the stand-in
    served by its own thread, or by the master while it waits for feedback (StandIn.lockstep)."""
    topo = private_topology()
    world = world_for(topo, "flat")
    with StandIn(topo, world) as standin, CanMaster(topo, feedback_wait_s=0.2) as master:
        master.enable(Group.ALL)
        if request.param == "lockstep":
            master.idle = standin.lockstep()
        yield topo, world, standin, master


def wait_served(master: CanMaster, condition, timeout_s: float = 2.0) -> bool:
    """wait_until for the stand-in's side: in lockstep the stand-in runs only while the master cycles."""
    if master.idle is None:
        return wait_until(condition, timeout_s)
    end = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < end:
        cycle(master)
    return condition()


def cycle(master: CanMaster, n: int = 1, torque=None, enable=ALL_ON):
    torque = np.zeros(12) if torque is None else torque
    for _ in range(n):
        master.write(DriveCommand(torque, enable))
    return master.read()


def test_an_independent_canopen_master_brings_a_drive_up_and_moves_its_joint():
    """canopen's own RemoteNode, PDO, NMT and SDO API, not our master, against one stand-in drive."""
    topo = private_topology()
    world = world_for(topo, "flat")
    hip = topo.joint("hip")
    others = [tap(topo, b.name) for b in topo.buses if b.name != hip.bus]
    network = canopen.Network()
    try:
        with StandIn(topo, world) as standin:
            network.connect(interface="virtual", channel=topo.bus(hip.bus).channel)
            node = canopen.RemoteNode(hip.node_id, str(DRIVE_EDS))
            network.add_node(node)
            node.nmt.state = "PRE-OPERATIONAL"
            assert node.sdo[0x6041].raw & 0x4F == 0x40  # Switch on disabled
            assert node.sdo[0x6061].raw == 10
            assert node.sdo[0x6064].raw == 0  # the hip at zero, in counts
            assert node.sdo[0x6076].raw == 1000  # out of its box: the EDS's motor data, until told
            node.sdo[0x6076].raw = round(1000 * hip.rated_torque_nm)  # mN m
            node.sdo[0x6072].raw = round(1000 * hip.torque_limit_nm / hip.rated_torque_nm)  # per mille of it
            node.tpdo.read()
            node.rpdo.read()
            node.nmt.state = "OPERATIONAL"
            for controlword in (0x06, 0x07, 0x0F):  # shutdown, switch on, enable operation
                node.sdo[0x6040].raw = controlword
            assert node.sdo[0x6041].raw & 0x6F == 0x27  # Operation enabled
            q0 = world.feedback().position[HIP]
            node.rpdo[1]["Target torque"].raw = 200  # per mille of rated: 20 N m
            node.rpdo[1]["Controlword"].raw = 0x0F
            for k in range(100):
                sampled = world.feedback().position[HIP]  # what the drive samples at the coming SYNC
                node.rpdo[1].transmit()
                network.sync.transmit()
                for bus in others:  # the stand-in steps once the SYNC is on every bus
                    bus.send(can.Message(arbitration_id=SYNC_COB_ID, data=b"", is_extended_id=False))
                assert wait_until(lambda k=k: standin.cycles > k), "one physics period per SYNC"
            assert world.feedback().position[HIP] - q0 > 5e-3, "the torque moved the joint in MuJoCo"
            counts = node.sdo[0x6064].raw  # sampled at the last SYNC, before that period's physics
            assert counts == pytest.approx(sampled * hip.counts_per_rad, abs=1)
    finally:
        network.disconnect()
        for bus in others:
            bus.shutdown()


def test_master_brings_every_drive_up_enables_and_commands_torque(bridge):
    topo, world, standin, master = bridge
    fb = master.read()
    assert not fb.enabled.any() and not fb.fault.any()
    assert np.allclose(fb.imu_quat, [1, 0, 0, 0], atol=1e-3)
    fb = cycle(master, 4)
    assert fb.enabled.all(), "shutdown, switch on, enable operation: three cycles"
    torque = np.zeros(12)
    torque[HIP] = 10.0
    fb = cycle(master, 50, torque)
    assert fb.torque[HIP] == pytest.approx(10.0, abs=topo.joint("hip").rated_torque_nm / 1000)
    fb = cycle(master, 2, enable=np.zeros(12, bool))
    assert not fb.enabled.any() and all(d.machine.state is State.SWITCH_ON_DISABLED for d in standin.drives)
    fb = cycle(master, 50, enable=np.zeros(12, bool))  # on its brake the hip comes to rest: sample = world
    assert fb.position[HIP] == pytest.approx(world.feedback().position[HIP], abs=1 / topo.joint("hip").counts_per_rad)
    stats = master.stats()
    assert stats.incomplete == 0 and stats.traffic.unknown == 0 and stats.traffic.malformed == 0
    # The feedback is sent before the period's physics: the stand-in counts the cycle once that has run.
    assert wait_until(lambda: standin.cycles == stats.cycles), f"{standin.cycles} cycles, master {stats.cycles}"
    own = standin.stats()
    assert len(own.cycle_s) == own.cycles and (own.cycle_s > 0).all()


def test_master_heartbeat_lost_quick_stops_the_drives_within_their_consumer_time(bridge):
    topo, _, standin, master = bridge
    cycle(master, 5)
    assert all(d.machine.state is State.OPERATION_ENABLED for d in standin.drives)
    master.stop_heartbeat()
    stopped_at = time.monotonic()
    assert wait_served(master, lambda: all(d.master_lost for d in standin.drives), timeout_s=1.0)
    elapsed = time.monotonic() - stopped_at
    consumer = topo.heartbeat_consumer_ms / 1000
    # The last heartbeat went out at most one producer period before the stop.
    assert consumer - topo.master_heartbeat_ms / 1000 <= elapsed <= consumer + 0.05
    assert all(d.machine.state in (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED) for d in standin.drives)
    fb = cycle(master, 3)  # the master still clocks: the drives report the stop and the EMCYs latch
    assert not fb.enabled.any() and fb.fault.all()
    assert {e.code for e in master.stats().emcy} == {EMCY_HEARTBEAT_LOST}


def test_feedback_lost_is_a_fault_after_the_configured_cycles(bridge):
    topo, _, standin, master = bridge
    cycle(master, 4)
    standin.drive("arm_j3").node.nmt.state = "STOPPED"  # the node falls silent on the bus
    n = topo.feedback_timeout_cycles
    fb = cycle(master, n - 1)
    assert not fb.fault.any()
    fb = cycle(master, 1)
    j3 = topo.joint_index("arm_j3")
    assert fb.fault[j3] and fb.fault.sum() == 1 and master.stats().faults[j3] == LIVENESS_FAULT
    assert master.stats().incomplete >= n


def test_emcy_faults_latch_until_the_operator_resets_them(bridge):
    _, _, standin, master = bridge
    cycle(master, 4)
    standin.drive("hip").inject_fault()
    fb = cycle(master, 3)
    assert fb.fault[HIP] and not fb.enabled[HIP] and master.stats().faults[HIP] == EMCY_OVERCURRENT
    assert standin.drive("hip").machine.state is State.FAULT
    fb = cycle(master, 10)
    assert fb.fault[HIP], "still latched"
    master.fault_reset(Group.UPPER_BODY)
    fb = cycle(master, 5)
    assert not fb.fault.any() and fb.enabled.all()


def test_quick_stop_of_a_group_latches_until_it_is_enabled(bridge):
    _, _, standin, master = bridge
    cycle(master, 4)
    master.quick_stop(Group.BASE)
    fb = cycle(master, 5)
    assert not fb.enabled[:3].any() and fb.enabled[3:].all()
    assert all(standin.drive(w).machine.state is State.SWITCH_ON_DISABLED for w in ("wheel_1", "wheel_2", "wheel_3"))
    master.enable(Group.BASE)
    assert cycle(master, 4).enabled.all()


def test_malformed_oversized_and_unknown_frames_are_counted_and_ignored_on_both_sides(bridge):
    topo, _, standin, master = bridge
    cycle(master, 4)
    hip = topo.joint("hip")
    bus = tap(topo, hip.bus)
    try:
        frames = [
            can.Message(arbitration_id=rpdo_cob_id(1, hip.node_id), data=b"\x0f\x00\x10", is_extended_id=False),
            can.Message(arbitration_id=rpdo_cob_id(1, hip.node_id), data=bytes(64), is_fd=True, is_extended_id=False),
            can.Message(arbitration_id=tpdo_cob_id(1, hip.node_id), data=b"\x01", is_extended_id=False),
            can.Message(  # a whole FD TPDO1 whose statusword is of no state
                arbitration_id=tpdo_cob_id(1, hip.node_id),
                data=bytes(8) + b"\xff\xff\x00\x00",
                is_fd=True,
                is_extended_id=False,
            ),
            can.Message(arbitration_id=0x555, data=b"\x00", is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDEF, data=b"\x00", is_extended_id=True),
        ]
        for msg in frames:
            bus.send(msg)
        assert wait_served(master, lambda: standin.stats().unknown >= 4)
        fb = cycle(master, 5)  # the master reads its buses in its cycle
        assert master.stats().traffic.unknown >= 2
    finally:
        bus.shutdown()
    assert fb.enabled.all() and not fb.fault.any(), "both sides carry on"
    assert standin.stats().malformed == 2  # the short and the oversized RPDO
    assert master.stats().traffic.malformed == 2  # the short TPDO1 and the one whose statusword is of no state
    assert standin.drive("hip").machine.state is State.OPERATION_ENABLED


def test_a_topology_over_the_bus_capacity_is_refused_by_the_master():
    topo = private_topology()
    slow = tuple(dataclasses.replace(b, fd=False, data_bitrate=None) for b in topo.buses)
    with pytest.raises(BusLoadError, match=r"buses\.base\.load"):
        CanMaster(dataclasses.replace(topo, buses=slow))


def test_lockstep_needs_a_started_stand_in():
    topo = private_topology()
    with pytest.raises(BridgeError, match="not started"):
        StandIn(topo, world_for(topo, "flat")).lockstep()


def test_a_simulation_that_breaks_in_lockstep_falls_silent_and_the_master_faults(caplog):
    """As on its own thread: the stand-in's error is logged, not raised into the master, which faults."""
    topo = private_topology()
    world = world_for(topo, "flat")
    with StandIn(topo, world) as standin, CanMaster(topo, feedback_wait_s=0.05) as master:
        master.enable(Group.ALL)
        master.idle = standin.lockstep()
        cycle(master, 4)

        def broken_step(_torque):
            raise FloatingPointError("simulation diverged")

        world.step = broken_step  # the breaking cycle's feedback, sampled before its physics, is still sent
        fb = cycle(master, 1 + topo.feedback_timeout_cycles)
        assert fb.fault.all() and (master.stats().faults == LIVENESS_FAULT).all()
        assert "stand-in: the simulation stopped" in caplog.text and "simulation diverged" in caplog.text
