"""Closed loop through the flat-to-ramp transition, and the scenario outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

import models
from control_core.intent import HandMode
from workstation.scenarios import (
    Recorder,
    ScenarioError,
    ScenarioRun,
    heading_change_max_deg,
    metrics,
    operator,
    run_scenario,
    stand,
    write_outputs,
)

pytestmark = pytest.mark.slow  # closed-loop scenario runs of several seconds

# Led by the hand over this transition the controller meets the envelope's balance bounds at 0.35 m/s: COM
# error <= 5 mm and every wheel loaded throughout; a wheel left spinning when it lands shows as slip.
COM_BOUND_M = 0.005
SLIP_BOUND_MPS = 0.03
# Goal mode over the same transition: the heading held (the hand reaches its goal by driving the base, not by
# turning it), the COM within a looser bound than guided, the odometry and the hand near their truths. The
# loop over the ramp's foot is chaotic (benchmarks/scenario_spread.py), hence the margins;
# tests/test_odometry.py checks the odometry's geometry exactly.
GOAL_COM_BOUND_M = 0.012
HEADING_BOUND_DEG = 5.0
ODOMETRY_BOUND_M = 0.025
HAND_BOUND_M = 0.025


def _led_onto_the_ramp(mode: HandMode, pause_s: float = 0.0) -> ScenarioRun:
    """Enabled 0.74 m before the ramp's foot (the arm shaped, then 0.5 s), the hand led (guided, or its world goal
    moved) at 0.35 m/s until the front wheels are on the ramp, then held still for pause_s."""

    def script(run: ScenarioRun):
        run.intents.update(upper_body_enabled=True, base_enabled=True, hand_mode=mode)
        run.phase("settle")
        yield from run.run_until(lambda: run.core.arm_shaped)
        yield from run.wait(0.5)
        path, operate = operator(run, 0.35, mode)
        path.direction = 1
        run.phase("lead up")
        yield from run.run_until(lambda: run.world.data.qpos[0] >= run.terrain.ramp_start_x + 0.3, operate)
        if pause_s > 0:
            path.direction = 0
            run.phase("pause")
            yield from run.wait(pause_s, operate)
        run.phase("end")

    with ScenarioRun.headless("slope8", start_x=0.5) as run:
        return run.play(script(run))


@pytest.fixture(scope="module")
def transition_run():
    return _led_onto_the_ramp(HandMode.GUIDE)


def test_guided_over_the_flat_to_ramp_transition_keeps_balance(transition_run):
    run = transition_run
    a = run.rec.arrays()
    lead = a["time"] >= run.phases[1].start_s
    assert run.world.data.qpos[2] > 0.1 + 0.03, "the base climbed onto the ramp"
    com = np.linalg.norm(a["com_error"][lead], axis=1)
    print(f"COM error while led: max {com.max() * 1e3:.1f} mm, rms {np.sqrt(np.mean(com**2)) * 1e3:.1f} mm")
    assert com.max() <= COM_BOUND_M
    least_load = a["normal_force"][lead].min()
    print(f"least wheel load while led: {least_load:.1f} N")
    assert least_load > 0.0, "every wheel loaded throughout"
    slip_rms = float(np.sqrt(np.mean(a["slip"][lead] ** 2)))
    print(f"wheel slip rms while led: {slip_rms:.4f} m/s")
    assert slip_rms <= SLIP_BOUND_MPS, "a lifted wheel was left spinning (control_core.odometry, ControlCore traction)"
    assert a["biart"].max() <= 1e-3
    assert np.all(np.isfinite(a["tau"])) and all(a["enable"][-1])
    assert not metrics(run, "slope-guide")["tipped"]


@pytest.fixture(scope="module")
def goal_transition_run():
    """The same course in goal mode, then 1 s with the goal still."""
    return _led_onto_the_ramp(HandMode.GOAL, pause_s=1.0)


def test_goal_mode_holds_the_heading_and_reaches_the_goal_over_the_transition(goal_transition_run):
    """The hand reaches a world goal by driving the base, not by turning it (the heading ranks above the posture),
    and the odometry carries the base origin over the foot (it integrates the contact level, not the origin)."""
    run = goal_transition_run
    a = run.rec.arrays()
    m = metrics(run, "slope-goal")
    hand = np.linalg.norm(a["hand"][-1] - a["grip"][-1])
    odometry = np.linalg.norm(a["q_est"][-1, 0:2] - a["qpos"][-1, 0:2])
    print(
        f"heading change {m['heading_change_max_deg']:.1f} deg, COM max {m['com_error_max_m'] * 1e3:.1f} mm, "
        f"hand {hand * 1e2:.2f} cm from its goal, odometry {odometry * 1e2:.2f} cm off"
    )
    assert m["heading_change_max_deg"] <= HEADING_BOUND_DEG
    assert m["com_error_max_m"] <= GOAL_COM_BOUND_M and not m["tipped"]
    assert hand <= HAND_BOUND_M
    assert odometry <= ODOMETRY_BOUND_M


def _no_constant(name: str):
    raise AssertionError(f"metrics.json holds {name}, which is not JSON")


def test_outputs_are_written(transition_run, tmp_path):
    m = metrics(transition_run, "slope-guide")
    write_outputs(transition_run, m, tmp_path)
    saved = json.loads((tmp_path / "metrics.json").read_text(), parse_constant=_no_constant)  # strict JSON
    for key in ("com_error_max_m", "min_wheel_normal_force_n", "biart_error_max_rad", "model_path", "realtime_factor"):
        assert key in saved
    assert saved["path"] == "bridge (sim topology)", "scenarios reach the robot through the CAN bridge"
    assert saved["bridge_faults"] == {} and saved["bridge_incomplete_cycles"] == 0
    phases = saved["phases"]
    assert all(p["start_s"] <= p["end_s"] for p in phases), "every phase ends (the last where the run did)"
    assert [p["end_s"] for p in phases[:-1]] == [p["start_s"] for p in phases[1:]]
    trajectory = np.load(tmp_path / "trajectory.npz")
    assert trajectory["qpos"].shape == (len(trajectory["time"]), 56)
    assert (tmp_path / "report.png").stat().st_size > 10_000


def test_bad_scenario_arguments():
    with pytest.raises(ScenarioError, match="slope-x"):
        run_scenario("slope-x")
    with pytest.raises(ScenarioError, match=r"--speed 3.0: expected 0.05 <= speed <= 1.0"):
        run_scenario("slope-guide", speed=3.0)


def test_an_output_folder_that_cannot_be_written_is_refused_before_the_run(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ScenarioError, match=r"--out .*file/run: cannot write there"):
        run_scenario("slope-guide", out=blocker / "run")  # a folder under a file: refused at once, nothing run


def test_parked_on_the_ramp_the_base_does_not_creep():
    terrain = models.terrain("slope8")
    run = stand("slope8", (terrain.ramp_start_x + terrain.ramp_end_x) / 2, seconds=5.0)
    m = metrics(run, "stand")
    print(f"drift in 5 s parked on the ramp: {m['base_drift_m'] * 1e3:.2f} mm")
    assert m["base_drift_m"] < 2e-3
    assert m["com_error_max_m"] < 5e-3
    assert m["min_wheel_normal_force_n"] > 50.0
    assert run.core.parked


def test_the_heading_change_is_unwrapped():
    """A base turning 270 degrees in 1-degree steps reads 270, not the 90 of the short way back."""
    yaw = np.radians(np.arange(0.0, 271.0)) + 3.0  # starting near +pi, so the raw angle wraps on the way
    qpos = np.zeros((len(yaw), 7))
    qpos[:, 3], qpos[:, 6] = np.cos(yaw / 2), np.sin(yaw / 2)  # (w, x, y, z) about z
    assert heading_change_max_deg(qpos) == pytest.approx(270.0)
    assert heading_change_max_deg(qpos[::-1]) == pytest.approx(270.0)
    assert heading_change_max_deg(qpos[:1]) == 0.0


def test_recorder_keeps_every_row_past_its_capacity_and_refuses_a_short_row():
    rec = Recorder(capacity=3)
    source = np.arange(12.0)  # one array changed in place between rows, as MuJoCo's qpos is
    for i in range(10):
        source[:] = i
        rec.add(time=0.001 * i, qpos=source, flag=i % 2 == 0)
    a = rec.arrays()
    assert np.array_equal(a["qpos"], np.repeat(np.arange(10.0)[:, None], 12, axis=1))
    assert np.array_equal(a["time"], 0.001 * np.arange(10)) and a["flag"].dtype == bool
    with pytest.raises(ValueError, match="qpos"):
        rec.add(time=1.0, flag=True)
