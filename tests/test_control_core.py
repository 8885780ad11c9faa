"""ControlCore against the simulated robot: estimation, intents, bumpless changes, faults."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from control_core.core import ControlCore, Stage
from control_core.errors import ConfigError
from control_core.intent import FIELD, FIELDS, HandMode, Intent, IntentBox
from control_core.linalg import all_finite
from control_core.tasks import MAX_KP, MAX_KV, Gains
from control_core.tuning import load_tuning
from hw_bridge.direct import DirectBackend
from hw_bridge.sim_world import SimWorld
from models.joint_servo import BaseTwist, JointServo
from models.state_conversion import StateMap
from workstation.scenarios import tilt_deg

pytestmark = pytest.mark.slow  # the core in closed loop with the simulated robot

TUNING = load_tuning()
FAULT_HOLD_S = TUNING.torque.fault_hold_s
GOAL_SPEED, GOAL_JUMP_SPEED = TUNING.goals.hand_speed, TUNING.goals.jump_speed
LEAD_COM_GAINS, GOAL_HAND_GAINS = TUNING.modes.guide_com_gains, TUNING.modes.goal_hand_gains

DT = 1e-3


@pytest.fixture
def standing(controller_model):
    """The robot on the flat, both groups enabled, the arm shaped and the hand task on for 0.3 s."""
    world = SimWorld("flat", DT)
    backend = DirectBackend(world)
    box = IntentBox()
    box.update(upper_body_enabled=True, base_enabled=True)
    core = ControlCore(controller_model, DT, box, world.data.qpos[0:3].copy())
    reports = []
    while not core.arm_shaped:
        reports.append(step(core, backend))
        assert len(reports) < 4000, "the arm is shaped within SHAPE_MAX_S"
    reports += [step(core, backend) for _ in range(300)]
    return world, backend, box, core, reports


def step(core, backend):
    command, report = core.tick(backend.read())
    backend.write(command)
    return report


def test_estimator_matches_ground_truth_while_driving_up_the_ramp(controller_model):
    world = SimWorld("slope8", DT)
    world.place_base(1.0)
    world.set_enabled(np.ones(12, bool))
    servo = JointServo(world.model, world.data, 0.1)
    servo.twist = BaseTwist(vx=0.3, yaw_rate=0.1)
    box = IntentBox()
    box.update(base_enabled=True)  # with the base disabled the estimator takes the wheels as braked
    core = ControlCore(controller_model, DT, box, world.data.qpos[0:3].copy())
    smap = StateMap(world.model, controller_model.model)
    start = world.data.qpos[0:3].copy()
    v_errors = []
    for _ in range(3000):
        world.step(servo.torques(world.data))
        est = core.estimate(world.feedback())
        v_errors.append(est.v - smap.v_to_pin(world.data.qpos, world.data.qvel))
    q_true = smap.q_to_pin(world.data.qpos)
    assert np.allclose(est.q[3:7], q_true[3:7], atol=1e-9), "orientation is the IMU's"
    assert np.allclose(est.q[7:], q_true[7:], atol=2e-4), "joints from the encoders, thorax = hip"
    travelled = np.linalg.norm(world.data.qpos[0:3] - start)
    assert travelled > 0.7
    assert np.linalg.norm(est.q[0:3] - q_true[0:3]) < 0.03 * travelled, "odometry drift above 3 %"
    rms = np.sqrt(np.mean(np.square(v_errors), axis=0))
    assert np.all(rms[0:3] < 0.02) and np.all(rms[6:] < 0.05), rms


def test_enabling_shapes_the_arm_before_the_hand_task_joins(standing):
    """A limp arm hangs straight: the posture reaches its nominal first, then the hand task is added."""
    *_, reports = standing
    shaping = [r for r in reports if np.isnan(r.hand_error).all()]
    assert 300 < len(shaping) < 3000, "the hand task stays off while the arm is shaped"
    assert np.linalg.norm(reports[len(shaping)].posture_error) < 0.2
    assert np.linalg.norm(reports[-1].posture_error) < 0.1, "and the posture stays nominal with the hand task on"


def test_standing_holds_the_com_over_the_wheels(standing):
    world, _, _, _, reports = standing
    assert all(r.valid for r in reports)
    assert np.linalg.norm(reports[-1].com_error) < 2e-3
    assert np.linalg.norm(world.data.qvel[0:3]) < 0.01


def test_gain_and_goal_changes_take_effect_without_a_torque_jump(standing):
    _, backend, box, core, reports = standing
    start_goal = core.guide.goal.copy()
    noise = max(np.abs(np.diff([r.tau for r in reports[-100:]], axis=0)).max(), 0.05)
    box.update(com_gains=Gains(60.0, 15.0), hand_gains=Gains(200.0, 30.0), hand_goal=core.nominal_guide_offset + 0.1)
    after = [step(core, backend) for _ in range(300)]
    jumps = np.abs(np.diff([reports[-1].tau] + [r.tau for r in after], axis=0)).max()
    assert jumps < 4 * noise + 0.5, (jumps, noise)
    # Led by the hand (guide mode), the COM task runs the intent's gains scaled by LEAD_COM_GAINS.
    assert core.com.gains.kp == pytest.approx(60.0 * LEAD_COM_GAINS[0], rel=0.01), "gains reach their new values"
    # The hand goal moves toward its target at the goal speed, not at once.
    assert np.linalg.norm(core.guide.goal - start_goal) == pytest.approx(GOAL_SPEED * 0.3, rel=1e-6)


def test_the_largest_accepted_gains_run_scaled_in_every_mode(standing):
    """An operator's gains at the top of their declared ranges (FIELDS) keep the loop ticking, led by the hand
    (COM scaled by LEAD_COM_GAINS, capped at the tasks' limits) and in goal mode."""
    _, backend, box, core, _ = standing
    box.set_values({spec.key: spec.high for spec in FIELDS})
    for _ in range(1500):  # the glide snaps onto its targets within about a second
        step(core, backend)
    com, hand = FIELD["com.kp"].high, FIELD["com.kv"].high
    assert core.com.gains == Gains(min(LEAD_COM_GAINS[0] * com, MAX_KP), min(LEAD_COM_GAINS[1] * hand, MAX_KV))
    box.update(hand_mode=HandMode.GOAL)
    for _ in range(1500):
        step(core, backend)
    assert core.com.gains == Gains(com, hand)
    top = Gains(FIELD["hand.kp"].high, FIELD["hand.kv"].high)
    assert core.world_hand.gains == Gains(GOAL_HAND_GAINS[0] * top.kp, GOAL_HAND_GAINS[1] * top.kv)


def test_mode_switch_is_bumpless(standing):
    _, backend, box, core, reports = standing
    box.update(hand_mode=HandMode.GOAL)
    first = step(core, backend)
    assert np.linalg.norm(first.hand_error) < 1e-3, "goal mode starts at the hand's current place"
    assert np.abs(first.tau - reports[-1].tau).max() < 2.0


def test_bad_intents_are_refused_and_change_nothing():
    box = IntentBox()
    before = box.get()
    with pytest.raises(ConfigError, match="hand_goal"):
        box.update(hand_goal=np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ConfigError, match=r"base\.damping"):
        box.update(base_damping=-1.0)
    with pytest.raises(ConfigError, match=r"com\.kv"):
        box.update(com_gains=Gains(1.0, 150.0))  # a valid Gains, outside the COM task's declared range
    with pytest.raises(ConfigError, match=r"hand.kp.*nan.*\[0, 2000\] 1/s\^2"):
        box.set_values({"hand.kp": float("nan")})
    with pytest.raises(ConfigError, match=r"heading\.kv"):
        box.set_values({"com.kp": 100.0, "heading.kv": 101.0})  # one refused: none applied
    with pytest.raises(ConfigError, match="intent field"):
        box.set_values({"arm.kp": 1.0})
    assert box.get() is before


def test_an_intent_is_a_stamped_read_only_copy():
    box = IntentBox()
    goal = np.array([0.5, 0.0, 0.9])
    intent = box.update("browser 3", hand_goal=goal)
    goal[0] = 9.0
    assert intent.hand_goal[0] == 0.5, "the intent holds a copy"
    with pytest.raises(ValueError):
        intent.hand_goal[0] = 1.0
    assert (intent.seq, intent.client) == (1, "browser 3")
    later = box.set_values({"com.kp": 150.0, "com.kv": 20.0})
    assert later.seq == 2 and later.set_at_s >= intent.set_at_s and later.client == ""
    assert later.com_gains == Gains(150.0, 20.0) and later.value("com.kp") == 150.0
    assert [Intent().value(spec.key) for spec in FIELDS] == [spec.default for spec in FIELDS]


def test_estop_disables_every_drive_at_once(standing):
    _, backend, box, core, _ = standing
    box.update(estop=True)
    report = step(core, backend)
    assert not report.enable.any() and not report.tau.any()


def test_malformed_feedback_holds_then_disables(standing):
    _, backend, _, core, reports = standing
    good = backend.read()
    bad = dataclasses.replace(good, position=np.full(12, np.nan))
    command, report = core.tick(bad)
    assert not report.valid and np.all(np.isfinite(command.torque))
    assert np.array_equal(command.torque, reports[-1].tau), "one bad cycle holds the last torque"
    for _ in range(round(FAULT_HOLD_S / DT)):
        command, report = core.tick(bad)
    assert not command.enable.any(), "a fault that lasts disables every drive"
    quat_bad = dataclasses.replace(good, imu_quat=np.array([2.0, 0.0, 0.0, 0.0]))
    assert not core.tick(quat_bad)[1].valid
    # A NaN gyro is malformed too: fed through, it spoiled the odometry's and the hand-force
    # observer's memory for good (NaN torques every tick after).
    gyro_bad = dataclasses.replace(good, imu_gyro=np.array([0.0, 0.0, np.nan]))
    command, report = core.tick(gyro_bad)
    assert not report.valid and np.all(np.isfinite(command.torque))
    assert np.all(np.isfinite(core.estimator.wheels.velocity)) and np.all(np.isfinite(core.hand_force.force))


def test_a_reported_drive_fault_disables_every_drive_until_it_clears(standing):
    _, backend, _, core, _ = standing
    good = backend.read()
    fault = np.zeros(12, bool)
    fault[7] = True  # one arm drive
    command, _ = core.tick(dataclasses.replace(good, fault=fault))
    assert not command.enable.any() and not command.torque.any()
    command, _ = core.tick(good)
    assert command.enable.all(), "once the fault is cleared (operator reset) the drives come back"


def test_the_hand_force_is_estimated_on_the_simulated_robot_in_guide_mode_only(standing):
    """A steady 30 N push at the MuJoCo hand site is read back within 15 % (the robot follows it); in goal
    mode, where nobody holds the hand, nothing is estimated."""
    world, backend, box, core, _ = standing
    push = np.array([30.0, 0.0, 0.0])
    world.apply_hand_force(push)
    reports = [step(core, backend) for _ in range(600)]
    force = np.mean([r.hand_force for r in reports[-100:]], axis=0)
    print(f"estimated {force} N for {push} N")
    assert np.linalg.norm(force - push) <= 0.15 * np.linalg.norm(push)
    box.update(hand_mode=HandMode.GOAL)
    reports = [step(core, backend) for _ in range(100)]
    assert np.array_equal(reports[-1].hand_force, np.zeros(3))


@pytest.mark.parametrize("dx", [0.25, 0.35, 0.5])
def test_goal_mode_takes_a_jump_of_the_hand_goal_without_tipping(standing, dx):
    """An operator drops the world hand goal dx ahead of the hand (a click in the UI) and then back: the base
    drives there and back upright, and the hand ends at each goal. (Seen: a heading level above the posture, with
    the goal gliding at 0.5 m/s, tipped the robot at 0.35, 0.38, 0.4 and 0.5 m: it drove the base to 0.87 m/s.)"""
    world, backend, box, core, _ = standing
    box.update(hand_mode=HandMode.GOAL)
    step(core, backend)
    hand = core.world_hand.coordinate(core.dyn)
    tilt = 0.0
    for goal in (hand + np.array([dx, 0.0, 0.0]), hand):
        box.update(hand_goal=goal)
        for _ in range(3000):
            report = step(core, backend)
            tilt = max(tilt, float(tilt_deg(world.data.qpos)))
        assert np.linalg.norm(report.hand_error) < 0.02
    assert tilt < 5.0


@pytest.mark.parametrize("update_hz", [1000, 30])
def test_a_led_hand_goal_is_followed_and_a_jump_glides(standing, update_hz):
    """The goal glides to a jumped target at GOAL_JUMP_SPEED, but follows one led at 0.45 m/s within a few cm,
    updated every tick or at a UI's 30 Hz."""
    _, backend, box, core, _ = standing
    box.update(hand_mode=HandMode.GOAL)
    step(core, backend)
    start = core.world_hand.coordinate(core.dyn)
    box.update(hand_goal=start + np.array([0.3, 0.0, 0.0]))
    for _ in range(200):
        step(core, backend)
    moved = np.linalg.norm(core.world_hand.goal - start)
    assert moved == pytest.approx(GOAL_JUMP_SPEED * 0.2, abs=2e-3)
    for _ in range(2000):  # let it arrive and settle
        step(core, backend)
    here = core.world_hand.goal.copy()
    every = round(1000 / update_hz)
    for k in range(1, 1001):  # led away at 0.45 m/s
        if k % every == 0:
            box.update(hand_goal=here + np.array([0.0, 0.45 * k * DT, 0.0]))
        step(core, backend)
    lag = np.linalg.norm(here + np.array([0.0, 0.45, 0.0]) - core.world_hand.goal)
    assert lag < 0.03
    assert GOAL_JUMP_SPEED < 0.45 <= GOAL_SPEED


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_all_finite_finds_one_non_finite_entry_in_any_array(bad):
    rng = np.random.default_rng(4)
    arrays = [rng.normal(size=n) for n in (12, 12, 4, 3)]
    assert all_finite(*arrays)
    for a in arrays:
        for i in range(len(a)):
            kept, a[i] = a[i], bad
            assert not all_finite(*arrays)
            a[i] = kept
    assert not all_finite(np.array([1e308, 1e308]))  # an overflowing sum counts as not finite: conservative


def test_the_core_runs_the_tuning_it_is_given(controller_model, tmp_path):
    """An override file's enable ramp is the one the core ramps over (and the packaged one's otherwise)."""
    path = tmp_path / "fast.toml"
    path.write_text("[torque]\nramp_s = 0.05\n")
    stages = {}
    for name, tuning in (("fast", load_tuning(path)), ("packaged", None)):
        world = SimWorld("flat", DT)
        backend, box = DirectBackend(world), IntentBox()
        box.update(upper_body_enabled=True)
        core = ControlCore(controller_model, DT, box, world.data.qpos[0:3].copy(), tuning)
        for _ in range(100):
            step(core, backend)
        stages[name] = core.stage
    assert stages == {"fast": Stage.SHAPING, "packaged": Stage.RAMPING}
