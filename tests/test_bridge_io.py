"""The bridge's outer edges: recording and replay, the stand-in as a command, SocketCAN."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys

import can
import numpy as np
import pytest

from control_core.backend import DriveCommand
from hw_bridge.can_bus import socketcan_unavailable
from hw_bridge.errors import BridgeError, RecordingError
from hw_bridge.master import CanMaster, Group
from hw_bridge.pdo import SYNC_COB_ID, tpdo_cob_id
from hw_bridge.recording import BusRecorder
from hw_bridge.standin import StandIn, world_for
from hw_bridge.topology import PRESET_DIR, load_topology
from tests.bridge_fixtures import private_topology, wait_until

# slow: the stand-in and the bridge in processes and threads of their own
pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("no_leaks")]


def run_cycles(topo, n: int) -> None:
    with StandIn(topo, world_for(topo, "flat")), CanMaster(topo) as master:
        master.enable(Group.ALL)
        for _ in range(n):
            master.write(DriveCommand(np.zeros(12), np.ones(12, bool)))


def test_the_recording_is_a_candump_log_that_python_can_replays(tmp_path):
    topo = private_topology()
    log = tmp_path / "bus.log"
    with BusRecorder(topo, log):
        run_cycles(topo, 20)
    lines = log.read_text().splitlines()
    assert lines[0].startswith("(") and "#" in lines[0], "candump -l: (time) channel id#data"
    frames = list(can.LogReader(log))
    syncs = [f for f in frames if f.arbitration_id == SYNC_COB_ID]
    assert len(syncs) >= 4 * 20, "a SYNC per bus per cycle"
    hip = topo.joint("hip")
    feedback = [f for f in frames if f.arbitration_id == tpdo_cob_id(1, hip.node_id)]
    assert len(feedback) >= 20 and all(f.is_fd and len(f.data) == 12 for f in feedback), "CANopen FD: one TPDO"
    assert any(0x600 <= f.arbitration_id < 0x680 for f in frames), "the SDO bring-up is in it"
    # Replay with python-can's player machinery onto a fresh virtual channel.
    with can.Bus(interface="virtual", channel="replay") as out, can.Bus(interface="virtual", channel="replay") as inp:
        for msg in can.MessageSync(can.LogReader(log), timestamps=False):
            out.send(msg)
        received = 0
        while inp.recv(timeout=0) is not None:
            received += 1
    assert received == len(frames)


def test_a_recording_that_cannot_be_written_is_refused_before_any_bus_opens(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    for path, reason in ((blocker / "bus.log", "File exists"), (tmp_path / "bus.xyz", "unknown log format")):
        with pytest.raises(RecordingError, match=f"recording {re.escape(str(path))}: cannot write it .*{reason}"):
            BusRecorder(private_topology(), path).start()  # no_leaks: no bus or thread left behind


def test_a_bus_the_recorder_cannot_open_is_refused_by_name(tmp_path):
    topo = private_topology()
    last = dataclasses.replace(topo.buses[-1], interface="nosuchif")
    topo = dataclasses.replace(topo, buses=(*topo.buses[:-1], last))
    with pytest.raises(BridgeError, match=f"bus {last.name}: cannot open nosuchif:{last.channel} to record it"):
        BusRecorder(topo, tmp_path / "bus.log").start()  # no_leaks: the buses it had opened are shut down


def simulate(*args: str) -> subprocess.CompletedProcess:
    """`workstation simulate ARGS` as a user runs it."""
    command = [sys.executable, "-m", "workstation.cli", "simulate", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)


def test_simulate_command_runs_the_stand_in_and_stops():
    done = simulate("--topology", "sim", "--seconds", "0.2")
    assert done.returncode == 0, done.stderr
    assert "hip=5" in done.stdout and "imu=64" in done.stdout and "stopped" in done.stdout


def test_a_bad_topology_file_is_refused_by_name(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((PRESET_DIR / "sim.toml").read_text().replace("node_id = 5", "node_id = 4"))
    done = simulate("--topology", str(bad), "--seconds", "0.1")
    assert done.returncode == 2 and "joints.hip.node_id" in done.stderr


def test_the_stand_in_refuses_a_real_bus():
    done = simulate("--topology", "real", "--seconds", "0.1")
    assert done.returncode == 2 and "never beside real drives" in done.stderr


VCAN = load_topology("vcan")
VCAN_MISSING = next(filter(None, (socketcan_unavailable(b.channel) for b in VCAN.buses)), None)


@pytest.mark.skipif(VCAN_MISSING is not None, reason=f"SocketCAN unavailable: {VCAN_MISSING}")
def test_master_and_stand_in_on_socketcan_vcan():
    run_cycles(VCAN, 50)


@pytest.mark.skipif(VCAN_MISSING is not None, reason=f"SocketCAN unavailable: {VCAN_MISSING}")
def test_the_stand_in_as_its_own_process_on_vcan():
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "workstation.cli",
            "simulate",
            "--topology",
            "vcan",
            "--scene",
            "flat",
            "--seconds",
            "20",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert wait_until(lambda: "stand-in up" in (proc.stdout.readline() or ""), timeout_s=30)
        with CanMaster(VCAN) as master:
            master.enable(Group.ALL)
            for _ in range(20):
                master.write(DriveCommand(np.zeros(12), np.ones(12, bool)))
            assert master.read().enabled.all() and master.stats().incomplete == 0
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_the_recording_keeps_the_traffics_tail_its_readers_had_not_taken_yet(tmp_path):
    """Frames still queued when the recording stops are logged too (a bridge faster than the readers leaves some)."""
    topo = private_topology()
    log = tmp_path / "burst.log"
    spec = topo.buses[0]
    with can.Bus(interface="virtual", channel=spec.channel) as sender:
        with BusRecorder(topo, log):
            for k in range(3000):
                sender.send(can.Message(arbitration_id=0x181, data=k.to_bytes(2, "little"), is_extended_id=False))
    logged = [int.from_bytes(m.data, "little") for m in can.LogReader(log)]
    assert logged == list(range(3000))
