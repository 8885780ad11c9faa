"""The `workstation` command line, run as a user would."""

from __future__ import annotations

import subprocess
import sys

import pytest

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
