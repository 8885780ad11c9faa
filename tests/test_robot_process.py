"""The robot process: its verbs over the pipe, its refusals in words, and STOP's own path."""

from __future__ import annotations

import mujoco
import pytest

import models
from workstation.errors import WorkstationError
from workstation.robot_process import RobotOptions, RobotProcess


def wait_for(robot: RobotProcess, condition, timeout_s: float = 60.0):
    s = robot.status.wait(condition, timeout_s, poll_s=0.001)
    if s is None:
        last = robot.status.read()
        raise AssertionError(f"timed out; last status estop {last.estop}, enable {last.enable}")
    return s


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    nq = mujoco.MjModel.from_xml_path(str(models.scene_path("flat"))).nq
    process = RobotProcess(RobotOptions("flat", "direct", tmp_path_factory.mktemp("out"), realtime=False), nq)
    yield process
    process.close()
    assert not process.alive


def test_verbs_run_and_refusals_come_back_in_words(robot):
    assert robot.call("info").link == "direct"
    with pytest.raises(WorkstationError, match=r"request 'fly': expected one of arm, "):
        robot.call("fly")
    with pytest.raises(WorkstationError, match="request arm: "):
        robot.call("arm", group="upper body")  # `on` missing
    with pytest.raises(WorkstationError, match=r"com\.kp"):
        robot.call("set_values", values={"com.kp": float("nan")})


def test_stop_now_disables_every_drive_while_a_verb_holds_the_pipe(robot):
    robot.call("reset_fault")
    robot.call("arm", group="upper body", on=True)
    wait_for(robot, lambda s: s.enable.any())
    # A verb in flight holds the pipe (a link switch, for its whole bring-up); STOP's counter does not wait.
    with robot._lock:
        robot.stop_now()
        s = wait_for(robot, lambda s: not s.enable.any(), 5.0)
    assert s.estop
    with pytest.raises(WorkstationError, match="STOP holds"):
        robot.call("arm", group="upper body", on=True)
    robot.call("reset_fault")
    robot.call("arm", group="upper body", on=True)
    wait_for(robot, lambda s: s.enable.any())
    robot.call("stop_all")
