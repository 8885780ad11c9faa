"""Worst-case bus load: frame bit counts, the presets, overloaded and tight buses, the CLI."""

from __future__ import annotations

import itertools
import warnings

import pytest

from hw_bridge.bus_load import (
    BusLoadWarning,
    Frame,
    bus_loads,
    check_bus_load,
    classical_frame_bits,
    fd_frame_bits,
    fd_length,
    format_bus_loads,
    frame_time_s,
    load_checked_topology,
)
from hw_bridge.errors import BusLoadError
from hw_bridge.topology import PRESETS, load_topology
from tests.test_topology import sim_raw, write
from workstation.cli import main


def test_classical_frame_bits():
    assert classical_frame_bits(0) == 55
    assert classical_frame_bits(4) == 95
    assert classical_frame_bits(8) == 135
    bits = [classical_frame_bits(n) for n in range(9)]
    assert all(a < b for a, b in itertools.pairwise(bits))
    with pytest.raises(ValueError, match=r"0\.\.8 data bytes, not 9"):
        classical_frame_bits(9)


def test_fd_frame_bits_and_padding():
    assert fd_frame_bits(8) == (34, 113)
    assert fd_length(9) == 12 and fd_frame_bits(9) == fd_frame_bits(12)
    assert fd_length(64) == 64 and fd_length(0) == 0
    with pytest.raises(ValueError, match=r"0\.\.64"):
        fd_length(65)
    data = [fd_frame_bits(n)[1] for n in range(65)]
    assert all(a <= b for a, b in itertools.pairwise(data))
    # The longer CRC from 20 bytes on: 17 -> 21 bits plus one more fixed stuff bit.
    assert fd_frame_bits(20)[1] - fd_frame_bits(16)[1] == 8 * 4 + 8 + 4 + 1


def test_frame_time():
    t = load_topology("sim")
    base = t.bus("base")
    assert frame_time_s(Frame("TPDO1", 8, True, 1.0), base) == pytest.approx(34e-6 + 113 / 5e6)
    assert frame_time_s(Frame("SYNC", 0, False, 1.0), base) == pytest.approx(55e-6)


@pytest.mark.parametrize("name", PRESETS)
def test_presets_fit_under_80_percent(name, recwarn):
    loads = check_bus_load(load_topology(name))
    print(format_bus_loads(loads))
    assert not [w for w in recwarn if issubclass(w.category, BusLoadWarning)]
    # The real preset's master heartbeat (65 bits) comes every 20 ms, the simulated ones' every 50 ms.
    expected = {"base": 56.0, "torso": 51.1, "upper_arm": 39.8, "wrist": 28.5}
    if name != "real":
        expected = {"base": 55.8, "torso": 50.9, "upper_arm": 39.6, "wrist": 28.3}
    assert {b.bus: round(100 * b.load, 1) for b in loads} == expected
    base = loads[0]
    # SYNC + 3 drives x 2 PDOs (RPDO1, the FD TPDO1) + IMU x 3 PDOs; the heartbeat amortised.
    assert base.frames_per_cycle == 10
    assert len(base.frames) == 11
    assert load_checked_topology(name) == load_topology(name)


def classical_bus(tmp_path, joints: tuple[str, ...], bitrate: int = 1_000_000, imu: bool = False):
    """The sim preset with `joints` (and the IMU if asked) on one classical bus "one"."""
    raw = sim_raw()
    raw["buses"]["one"] = {"interface": "virtual", "channel": "one", "bitrate": bitrate, "fd": False}
    for name in joints:
        raw["joints"][name]["bus"] = "one"
    if imu:
        raw["imu"]["bus"] = "one"
    return load_topology(write(tmp_path, raw))


def heartbeat_us(bitrate: int = 1_000_000) -> float:
    return 65e6 / bitrate / 50  # a 65-bit frame every 50 ms (sim.toml), per 1 ms cycle


def test_twelve_drives_on_one_classical_bus_are_refused(tmp_path):
    from models.joints import ACTUATED_JOINTS

    t = classical_bus(tmp_path, ACTUATED_JOINTS, imu=True)
    with pytest.raises(BusLoadError) as info:
        check_bus_load(t)
    one = next(b for b in bus_loads(t) if b.bus == "one")
    assert one.cycle_s == pytest.approx(1e-6 * (12 * 325 + 135 + 2 * 115 + 55 + heartbeat_us()))
    assert info.value.bus == "one" and info.value.load == pytest.approx(one.load)
    assert "buses.one.load" in str(info.value) and f"{100 * one.load:.1f} %" in str(info.value)
    with pytest.raises(BusLoadError):
        load_checked_topology(tmp_path / "topology.toml")


def test_three_drives_overload_a_classical_bus_and_two_fit(tmp_path):
    three = classical_bus(tmp_path, ("arm_j2", "arm_j3", "arm_j4"))
    one = next(b for b in bus_loads(three) if b.bus == "one")
    assert one.cycle_s == pytest.approx(1e-6 * (3 * (95 + 135 + 95) + 55 + heartbeat_us()))  # 1030 us + heartbeat
    with pytest.raises(BusLoadError, match=r"buses\.one\.load = '103\.1 %'"):
        check_bus_load(three)
    two = classical_bus(tmp_path, ("arm_j5", "arm_j6"))
    with warnings.catch_warnings():
        warnings.simplefilter("error", BusLoadWarning)
        loads = check_bus_load(two)
    assert next(b for b in loads if b.bus == "one").load == pytest.approx(1e-3 * (2 * 325 + 55 + heartbeat_us()))


def test_a_tight_bus_warns(tmp_path):
    # Two classical drives at 800 kbit/s: 705 bits + the heartbeat, 885 us of the 1000 us period.
    t = classical_bus(tmp_path, ("arm_j5", "arm_j6"), bitrate=800_000)
    assert bus_loads(t)[-1].cycle_s == pytest.approx(1e-6 * (705 / 0.8 + heartbeat_us(800_000)))
    with pytest.warns(BusLoadWarning, match=r"bus one: worst-case load 88\.3 % is above 80 %") as caught:
        check_bus_load(t)
    assert len(caught) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error", BusLoadWarning)
        check_bus_load(t, warn=0.9)


def test_cli_prints_every_bus(capsys):
    assert main(["bus-load"]) == 0
    out = capsys.readouterr().out
    for name in ("base", "torso", "upper_arm", "wrist", "dreamer_unix:dreamer_base", "FD 1M/5M", "55.8"):
        assert name in out
    assert main(["bus-load", "real"]) == 0
    assert "socketcan:can3" in capsys.readouterr().out


def test_cli_refuses_an_overloaded_or_bad_file(tmp_path, capsys):
    classical_bus(tmp_path, ("arm_j2", "arm_j3", "arm_j4"))
    assert main(["bus-load", str(tmp_path / "topology.toml")]) == 2
    captured = capsys.readouterr()
    assert "103.1 %" in captured.err and "buses.one.load" in captured.err
    assert "one" in captured.out  # the table still shows which bus
    assert main(["bus-load", str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml" in capsys.readouterr().err


def test_cli_warns_on_a_tight_bus(tmp_path, capsys):
    classical_bus(tmp_path, ("arm_j5", "arm_j6"), bitrate=800_000)
    assert main(["bus-load", str(tmp_path / "topology.toml")]) == 0
    assert "warning: bus one: worst-case load 88.3 %" in capsys.readouterr().err
