"""The Session: the same verbs on every link, the status it publishes, and links that fail cleanly."""

from __future__ import annotations

import time

import numpy as np
import pytest

from control_core.core import Stage
from control_core.errors import ConfigError
from workstation.errors import WorkstationError
from workstation.session import Session

pytestmark = pytest.mark.slow  # sessions running their loop


def wait_for(condition, timeout_s: float = 20.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError("timed out")


@pytest.fixture
def session(no_leaks):
    with Session("slope8", "direct", paced=False) as s:
        s.start()
        yield s


def test_the_status_shows_the_enable_sequence_and_the_effective_gains(session):
    session.arm("upper body", True)
    session.arm("base", True)
    active = list(Stage).index(Stage.ACTIVE)
    s = wait_for(lambda: (x := session.status_box.read()) is not None and x.stage == active and x)
    assert s.link_open and s.upper_body_enabled and s.base_enabled and s.enable.all()
    assert s.gain("com.kp") == pytest.approx(180.0), "led by the hand the COM runs 1.5 times the operator's 120"
    assert np.linalg.norm(s.hand - s.hand_goal_world) < 0.05
    assert s.wheel_load.sum() == pytest.approx(s.wheel_load_true.sum(), rel=0.05)
    assert abs(s.q[0] - s.qpos_true[0]) < 0.01, "the estimate is near the truth"


def test_stop_disables_every_drive_at_the_next_tick_and_holds_until_reset(session):
    session.arm("upper body", True)
    session.arm("base", True)
    wait_for(lambda: session.core.stage is Stage.ACTIVE)
    seen = []
    session.add_after_tick(lambda report: seen.append((session.core.intent.estop, report.enable.copy())))
    session.stop_all()
    wait_for(lambda: any(estop for estop, _ in seen))
    first = next(enable for estop, enable in seen if estop)
    assert not first.any(), "the first tick that sees STOP disables every drive"
    with pytest.raises(WorkstationError, match="STOP holds: Reset fault"):
        session.arm("upper body", True)
    session.reset_fault()
    session.arm("upper body", True)
    assert session.intents.get().upper_body_enabled


def test_a_refused_value_changes_nothing(session):
    before = session.intents.get()
    with pytest.raises(ConfigError, match=r"posture\.kv"):
        session.set_values({"posture.kp": 40.0, "posture.kv": -1.0})
    with pytest.raises(WorkstationError, match="hand mode 'walk'"):
        session.set_hand_mode("walk")
    with pytest.raises(WorkstationError, match="guide"):
        session.set_hand_goal([1.0, 0.0, 0.9])
    with pytest.raises(WorkstationError, match="drive group"):
        session.arm("legs", True)
    assert session.intents.get() is before


def test_a_link_that_fails_leaves_the_robot_disabled_on_no_link(session):
    session.arm("upper body", True)
    with pytest.raises(WorkstationError, match=r"^vcan: .*(AF_CAN|SocketCAN)"):
        session.switch_link("vcan")
    info = session.info()
    assert (info.link, info.path) == ("none", "no link") and info.error.startswith("vcan:")
    s = session.status_box.read()
    assert not s.link_open and not s.enable.any()
    assert not session.intents.get().upper_body_enabled
    with pytest.raises(WorkstationError, match="no link"):
        session.arm("upper body", True)
    with pytest.raises(WorkstationError, match=r"missing\.toml"):
        session.switch_link("missing.toml")
    session.switch_link("direct")
    wait_for(lambda: session.status_box.read().link_open)
    assert session.info().error == ""


def test_the_bridge_records_its_traffic_and_the_direct_path_has_none(session, tmp_path):
    session.out = tmp_path
    with pytest.raises(WorkstationError, match="direct link has no bus"):
        session.record(True)
    session.switch_link("sim")
    assert session.info().path.startswith("bridge (sim topology, stand-in process ")
    path = session.record(True)
    ticks = session.loop.ticks
    wait_for(lambda: session.loop.ticks > ticks + 200)
    assert session.record(False) == path
    lines = open(path).read().splitlines()
    assert len(lines) > 200 and all(" dreamer_" in line for line in lines[:10]), lines[:3]


def test_a_scene_change_puts_the_robot_at_its_start_disabled(session):
    session.arm("base", True)
    session.set_scene("flat")
    assert session.world.scene == "flat" and session.scene == "flat"
    assert not session.intents.get().base_enabled
    with pytest.raises(WorkstationError, match="scene 'moon'"):
        session.set_scene("moon")


def test_timing_counts_the_window(session):
    session.timing(reset=True)
    ticks = session.loop.ticks
    wait_for(lambda: session.loop.ticks > ticks + 500)
    t = session.timing()
    assert t["ticks"] >= 500 and t["missed"] == 0 and 0 < t["control_median_s"] <= t["control_p99_s"]
