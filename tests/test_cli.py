"""The `workstation` command line, run as a user would."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hw_bridge.topology import PRESET_DIR
from workstation.cli import main


def test_model_summary_lists_parts_joints_sizes_and_scenes(capsys):
    assert main(["model"]) == 0
    out = capsys.readouterr().out
    for text in ("chassis", "torso", "arm", "head", "total", "56.520", "hip", "[-0.2058, +0.9301]", "drive +-200"):
        assert text in out
    assert "Pinocchio (controller)" in out and " 20  19" in out and " 56  55" in out
    assert "scene_slope8.xml" in out and "slope12" in out


def test_drive_rejects_a_speed_out_of_range(capsys):
    with pytest.raises(SystemExit) as info:
        main(["drive", "--speed", "5"])
    assert info.value.code == 2
    assert "--speed 5.0: expected 0 < speed <= 1 m/s" in capsys.readouterr().err


@pytest.mark.parametrize("seconds", ["-1", "0", "nan"])
def test_simulate_rejects_a_duration_that_is_not_positive(capsys, seconds):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--seconds", seconds])
    assert info.value.code == 2
    assert f"--seconds {float(seconds)}: expected a number of seconds > 0" in capsys.readouterr().err


def test_console_script_entry_point_runs():
    done = subprocess.run(
        [sys.executable, "-m", "workstation.cli", "model"], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    assert "Dreamer model" in done.stdout


def test_serve_off_loopback_needs_a_token():
    done = subprocess.run(
        [sys.executable, "-m", "workstation.cli", "serve", "--host", "0.0.0.0"], capture_output=True, text=True
    )
    assert done.returncode == 2
    assert "--host 0.0.0.0: serving beyond this machine needs --token" in done.stderr


def topology_file(path, old: str, new: str):
    """The sim preset with one value changed, as a user's topology file at path."""
    text = (PRESET_DIR / "sim.toml").read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    return path


def test_a_bad_setting_exits_2_naming_the_value_and_its_range(tmp_path, capsys):
    rate = topology_file(tmp_path / "rate0.toml", "control_rate_hz = 1000.0", "control_rate_hz = 0.0")
    latin = tmp_path / "latin.toml"
    latin.write_bytes("# Küche\n".encode("latin-1"))
    slow = topology_file(tmp_path / "rate500.toml", "control_rate_hz = 1000.0", "control_rate_hz = 500.0")
    out = str(tmp_path / "out")
    stiff = tmp_path / "stiff.toml"
    stiff.write_text("[parking]\nkp = 1000.0\n")
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[parking]\nspring = 1.0\n")
    cases = [
        (
            ["scenario", "stand", "--tuning", str(stiff)],
            "[parking] kp = 1000.0: expected a number in [0, 100]",
        ),
        (
            ["envelope", "--quick", "--tuning", str(unknown)],
            "[parking] key = 'spring': expected one of speed",
        ),
        (["envelope", "--match", "slope9"], "envelope --match 'slope9' names no case"),
        (["serve", "--tuning", str(tmp_path / "absent.toml")], "expected a readable TOML file"),
        (["bus-load", str(rate)], "topology.control_rate_hz = 0.0: expected 1..4000 Hz"),
        (["bus-load", str(latin)], f"{latin} = None: expected valid TOML"),
        (["scenario", "stand", "--speed", "2"], "--speed 2.0: expected 0.05 <= speed <= 1.0 m/s"),
        (["scenario", "stand", "--direct", "--record", "bus.log"], "--record bus.log: the direct path has no bus"),
        (["scenario", "stand", "--out", out, "--topology", str(slow)], "control rate 500.0 Hz, expected 1000 Hz"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        assert message in capsys.readouterr().err, argv


@pytest.mark.parametrize("error", [ValueError, RuntimeError, KeyError])
def test_a_bug_is_not_reported_as_a_users_error(monkeypatch, error):
    def broken():
        raise error("not the user's doing")

    monkeypatch.setattr("workstation.cli.model_summary", broken)
    with pytest.raises(error, match="not the user's doing"):
        main(["model"])


def test_a_bug_shows_its_traceback():
    code = (
        "import sys, workstation.cli as cli\n"
        "def broken():\n"
        "    raise ValueError('not the user\\'s doing')\n"
        "cli.model_summary = broken\n"
        "sys.exit(cli.main(['model']))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 1, done.stderr
    assert "Traceback" in done.stderr and "ValueError: not the user's doing" in done.stderr
    assert "workstation: not the user's doing" not in done.stderr
