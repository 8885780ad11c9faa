"""The stand-in in its own process: CAN frames across the process boundary, and either side dying."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import canopen
import numpy as np
import pytest

from control_core.backend import DriveCommand
from hw_bridge.cia402 import State, state_of
from hw_bridge.drive_node import EMCY_HEARTBEAT_LOST
from hw_bridge.master import LIVENESS_FAULT, CanMaster, Group
from hw_bridge.pdo import DRIVE_EDS
from hw_bridge.topology import load_topology
from workstation.scenarios import LiveScenario
from workstation.session import Session
from workstation.sim_process import SimProcess

ALL_ON = np.ones(12, bool)
AHEAD = np.array([0.12, 0.0, 0.0])  # m: where the handle is led, ahead of the hand


# slow: the stand-in in a process of its own
pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("can_folder")]  # each test its own channels (conftest)


def cycle(master: CanMaster, n: int, enable=ALL_ON):
    for _ in range(n):
        master.write(DriveCommand(np.zeros(12), enable))
    return master.read()


def test_the_master_latches_lost_feedback_when_the_standin_process_dies():
    topo = load_topology("sim")
    with SimProcess("sim", "flat") as sim, CanMaster(topo) as master:
        master.enable(Group.ALL)
        fb = cycle(master, 10)
        assert fb.enabled.all() and not fb.fault.any()
        os.kill(sim.process.pid, signal.SIGKILL)
        sim.process.wait(5)
        start = time.monotonic()
        fb = cycle(master, topo.feedback_timeout_cycles)
        assert fb.fault.all() and (master.faults() == LIVENESS_FAULT).all()
        assert time.monotonic() - start < 1.0 + topo.feedback_timeout_cycles * master.feedback_wait_s
        cycle(master, 5)  # the master goes on cycling, its frames unsent
    # and stops without the other side (no exception from the disable cycles or the NMT broadcast)


MASTER_SCRIPT = """
import sys, numpy as np
from control_core.backend import DriveCommand
from hw_bridge.master import CanMaster, Group
from hw_bridge.topology import load_topology
master = CanMaster(load_topology("sim")).start()
master.enable(Group.ALL)
for _ in range(10):
    master.write(DriveCommand(np.zeros(12), np.ones(12, bool)))
print("enabled", flush=True)
while True:
    master.write(DriveCommand(np.zeros(12), np.ones(12, bool)))
"""


def test_the_drives_quick_stop_on_the_heartbeat_when_the_workstation_process_dies():
    topo = load_topology("sim")
    hip = topo.joint("hip")
    with SimProcess("sim", "flat"):
        workstation = subprocess.Popen([sys.executable, "-c", MASTER_SCRIPT], stdout=subprocess.PIPE, text=True)
        network = canopen.Network()
        try:
            assert workstation.stdout.readline().strip() == "enabled"
            network.connect(interface="dreamer_unix", channel=topo.bus(hip.bus).channel)
            node = canopen.RemoteNode(hip.node_id, str(DRIVE_EDS))
            network.add_node(node)
            assert state_of(node.sdo[0x6041].raw) is State.OPERATION_ENABLED
            workstation.kill()
            workstation.wait(5)
            killed = time.monotonic()
            states = []
            while time.monotonic() - killed < 3.0:
                states.append(state_of(node.sdo[0x6041].raw))
                if states[-1] is not State.OPERATION_ENABLED:
                    break
                time.sleep(0.02)
            stopped_after = time.monotonic() - killed
            assert states[-1] in (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED), states[-3:]
            consumer = topo.heartbeat_consumer_ms / 1000
            assert consumer - 0.1 < stopped_after < consumer + 0.5, f"quick stop {stopped_after:.2f} s after the kill"
            assert node.sdo[0x1003][1].raw & 0xFFFF == EMCY_HEARTBEAT_LOST
        finally:
            network.disconnect()
            if workstation.poll() is None:
                workstation.kill()
            workstation.stdout.close()


def test_a_session_on_the_sim_link_sees_the_standin_process_world_and_pulls_its_hand():
    with Session("flat", "sim", paced=True) as session:
        assert "stand-in process" in session.info().path and session.info().simulated
        session.start()
        s = session.status_box.wait(lambda s: s.ticks > 200 and s.has_truth, 10.0)
        assert s is not None and s.wheel_load_true.min() > 100, "the robot stands on its wheels in the other process"
        x0 = s.qpos_true[0]
        session.arm("upper body", True)
        session.arm("base", True)
        assert session.status_box.wait(lambda s: s.stage == 3, 15.0) is not None, "active"
        pulls = []
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:  # the operator leads by the hand, the handle 12 cm ahead of it
            session.hold_grip((session.world.truth().hand_position + AHEAD).tolist())
            time.sleep(0.05)
            pulls.append(session.status_box.read().grip_force[0])
        s = session.status_box.read()
        assert np.median(pulls) > 5.0, "the grip pulls the hand forward"
        assert s.qpos_true[0] - x0 > 0.02, "the pull crossed over to the stand-in's process and led the base"
        session.release_grip()
        deadline = time.monotonic() + 5.0
        while np.linalg.norm(session.world.truth().qvel[0:2]) > 0.01 and time.monotonic() < deadline:
            time.sleep(0.05)  # the base comes to rest
        x_before = session.world.truth().qpos[0]
        session.switch_link("direct")
        x_after = session.world.truth().qpos[0]
        assert x_after == pytest.approx(x_before, abs=0.01), "the robot stays where it was"


def test_a_session_joins_a_standin_someone_started_by_hand():
    """`workstation simulate --topology sim` beside the workstation: the session uses it, as it would a robot."""
    command = [sys.executable, "-m", "workstation.cli", "simulate", "--topology", "sim", "--scene", "flat"]
    by_hand = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    try:
        while not by_hand.stdout.readline().startswith("stand-in up"):
            assert by_hand.poll() is None, "simulate exited"
        with Session("flat", "sim", paced=True) as session:
            info = session.info()
            assert info.path == "bridge (sim topology, a stand-in another process runs)"
            assert not info.simulated and session.world is None, "its world is not this workstation's to show"
            session.start()
            s = session.status_box.wait(lambda s: s.ticks > 100, 10.0)
            assert s is not None and not s.drive_fault.any()
        assert by_hand.poll() is None, "the session leaves the robot it did not start running"
    finally:
        by_hand.send_signal(signal.SIGINT)
        assert by_hand.wait(10) == 0
        by_hand.stdout.close()


def test_a_standin_a_workstation_started_leaves_ctrl_c_to_it():
    """Ctrl-C in the terminal reaches every process of it: the workstation disables the drives, then stops it."""
    with SimProcess("sim", "flat") as sim:
        sim.process.send_signal(signal.SIGINT)
        time.sleep(0.5)
        assert sim.alive, "it still serves until the workstation stops it"
    assert sim.process.returncode == 0, "stopped by SIGTERM, cleanly"


def test_a_live_scenario_records_the_standin_process_world(tmp_path):
    """The UI's Run on the sim link: the scenario reads its ground truth from the stand-in's process."""
    with Session("flat", "sim", paced=True, out=tmp_path) as session:
        session.start()
        live = LiveScenario(session, tmp_path)
        live.run_scenario("stand")
        deadline = time.monotonic() + 15.0
        while "stand," not in live.scenario_state()["text"] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "stand," in live.scenario_state()["text"], live.scenario_state()
        time.sleep(0.5)
        live.stop_scenario()
        while not live.output_dir and time.monotonic() < deadline + 10.0:
            time.sleep(0.05)
        m = json.loads((Path(live.output_dir) / "metrics.json").read_text())
    assert m["path"].startswith("bridge (sim topology, stand-in process") and m["ended"] == "stopped"
    assert not m["tipped"] and m["min_wheel_normal_force_n"] > 100 and m["com_error_max_m"] < 0.005
