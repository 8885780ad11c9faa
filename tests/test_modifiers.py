"""control_core.modifiers: each modifier's update on synthetic inputs (no simulator)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from control_core.constraints import ConstrainedDynamics
from control_core.dynamics import RobotDynamics
from control_core.modifiers.arm_shaping import ArmShaping
from control_core.modifiers.force_feedforward import ForceFeedforward
from control_core.modifiers.lead import LeadAdmittance
from control_core.modifiers.parking import Parking
from control_core.modifiers.tilt import TiltCompensation
from control_core.tilt_rate import TiltRate
from control_core.tuning import load_tuning

DT = 1e-3
T = load_tuning()
STILL, NO_ERROR = 0.0, np.zeros(3)


def ticks(seconds: float) -> range:
    return range(round(seconds / DT))


# -- parking -------------------------------------------------------------------
def parked_after(seconds: float) -> tuple[Parking, list[int]]:
    parking = Parking(T.parking, DT)
    events = [k for k in ticks(seconds) if parking.update(STILL, NO_ERROR, pulled=False, engaged=True)]
    return parking, events


def test_a_base_that_stands_still_parks_once_after_the_wait():
    parking, events = parked_after(T.parking.after_s + 0.1)
    assert parking.parked and events == [round(T.parking.after_s / DT) - 1]


@pytest.mark.parametrize(
    "release",
    [
        dict(speed=T.parking.unpark_speed * 1.1),
        dict(hand_error=np.array([T.parking.unpark_hand_error * 1.1, 0.0, 0.0])),
        dict(pulled=True),
        dict(engaged=False),
    ],
)
def test_moving_a_led_hand_a_pull_or_the_law_going_off_releases_it(release):
    parking, _ = parked_after(T.parking.after_s + 0.1)
    inputs = dict(speed=STILL, hand_error=NO_ERROR, pulled=False, engaged=True) | release
    assert not parking.update(**inputs) and not parking.parked


def test_a_base_creeping_between_the_two_speeds_stays_parked_but_never_parks():
    parking, _ = parked_after(T.parking.after_s + 0.1)
    creep = 0.5 * (T.parking.speed + T.parking.unpark_speed)
    for _ in ticks(1.0):
        parking.update(creep, NO_ERROR, False, True)
    assert parking.parked
    fresh = Parking(T.parking, DT)
    assert not any(fresh.update(creep, NO_ERROR, False, True) for _ in ticks(2.0))


# -- the lead ------------------------------------------------------------------
def test_the_lead_velocity_goal_is_the_admittance_times_the_horizontal_pull_within_reach():
    lead, damping = LeadAdmittance(T.lead), 2.0
    goal, pulled = lead.update(np.array([10.0, -5.0, 50.0]), (0.1, -0.05), damping)
    assert np.allclose(goal, [T.lead.admittance * 10.0, T.lead.admittance * -5.0, 0.0]) and not pulled
    _, pulled = lead.update(np.array([0.9 * T.lead.force, 0.6 * T.lead.force, 100.0]), (0.0, 0.0), damping)
    assert pulled  # the horizontal pull's size counts, not one axis, nor a vertical push


def test_the_lead_asks_at_most_its_acceleration_of_the_base_and_at_most_its_speed():
    lead, damping = LeadAdmittance(T.lead), 2.0
    goal, _ = lead.update(np.array([60.0, 0.0, 0.0]), (0.1, 0.0), damping)  # 1.2 m/s asked from 0.1 m/s
    assert damping * (goal[0] - 0.1) == pytest.approx(T.lead.max_accel)
    goal, _ = lead.update(np.zeros(3), (0.8, 0.6), damping)  # the push ended: the stop is bounded too
    assert damping * np.hypot(goal[0] - 0.8, goal[1] - 0.6) == pytest.approx(T.lead.max_accel)
    goal, _ = lead.update(np.array([0.0, 0.0, 0.0]), (12.0, 0.0), damping)  # an estimate running away
    assert np.hypot(goal[0], goal[1]) == pytest.approx(T.lead.max_speed)


def test_a_strong_pull_lets_the_heading_yield_in_proportion_and_a_lead_pull_does_not():
    lead = LeadAdmittance(T.lead)
    low, high = T.lead.heading_yield_force
    along = np.array([0.6, 0.8, 0.0])  # a horizontal direction
    assert lead.heading_yield(0.99 * low * along + [0.0, 0.0, 500.0]) == 0.0  # a vertical push does not count
    assert lead.heading_yield(0.5 * (low + high) * along) == pytest.approx(0.5)
    assert lead.heading_yield(0.75 * low * along + 0.25 * high * along) == pytest.approx(0.25)
    assert lead.heading_yield(1.01 * high * along) == 1.0


# -- arm shaping -----------------------------------------------------------------
def test_the_arm_is_shaped_once_its_posture_is_near_the_nominal_after_the_goal_reached_it():
    shaping = ArmShaping(T.shaping, DT)
    near, rate = np.full(9, 0.5 * T.shaping.posture_shaped / 3), np.zeros(9)
    assert not shaping.update(near, rate, goal_at_nominal=False)  # the goal still gliding
    assert shaping.update(near, rate, goal_at_nominal=True) and not shaping.shaping
    shaping.restart()
    assert shaping.shaping and shaping.shaping_s == 0.0


def test_a_posture_at_rest_away_from_the_nominal_counts_as_shaped_after_the_wait():
    shaping = ArmShaping(T.shaping, DT)
    far, at_rest = np.full(9, 0.2), np.zeros(9)
    done = [k for k in ticks(2.0) if shaping.shaping and shaping.update(far, at_rest, goal_at_nominal=True)]
    assert done == [round(T.shaping.at_rest_after_s / DT) - 1]


def test_the_hand_task_joins_after_the_longest_shaping_whatever_the_posture():
    shaping = ArmShaping(T.shaping, DT)
    far, moving = np.full(9, 0.2), np.full(9, 1.0)
    done = [k for k in ticks(T.shaping.max_s + 0.5) if shaping.shaping and shaping.update(far, moving, True)]
    assert len(done) == 1 and done[0] * DT == pytest.approx(T.shaping.max_s, abs=2 * DT)


# -- tilt compensation -------------------------------------------------------------
def test_the_tilt_rate_fades_out_over_a_lightly_loaded_wheel_and_with_the_support_guard():
    gyro = np.array([0.0, 0.2])
    low, high = T.tilt.load_n

    def after(load, scale, led=True):
        tilt = TiltCompensation(T.tilt, DT)
        for _ in ticks(1.0):
            out = tilt.update(gyro, led, load, scale)
        return out[1]

    reference = TiltRate(DT, *T.tilt.cutoff_hz)
    for _ in ticks(1.0):
        full = reference.update(gyro)[1]
    assert after(np.inf, 1.0) == pytest.approx(full, rel=1e-12)
    assert after(0.5 * (low + high), 1.0) == pytest.approx(0.5 * full, rel=1e-9)
    assert after(low, 1.0) == 0.0 and after(np.inf, 0.25) == pytest.approx(0.25 * full, rel=1e-12)
    slow = TiltRate(DT, *T.tilt.cutoff_hz)
    for _ in ticks(1.0):
        alone = slow.update(gyro, follow_ends=False)[1]
    assert after(np.inf, 1.0, led=False) == pytest.approx(alone, rel=1e-12)  # goal mode: the slow one alone


# -- the force feed-forward ----------------------------------------------------------
def test_the_pull_enters_the_model_only_while_observed_and_a_switch_is_reported(controller_model):
    cons = ConstrainedDynamics(RobotDynamics(controller_model))
    cons.dyn.update(controller_model.neutral(), np.zeros(cons.dyn.nv))
    cons.update()
    ff = ForceFeedforward(cons, DT, T.hand_force, on=True)
    qdot, tau = np.zeros(12), np.zeros(12)
    assert not ff.update(True, observing=True, qdot_act=qdot, tau_applied=tau)
    assert cons.external is not None and cons.external.shape == (cons.dyn.nv,)
    cons.update()  # the next tick's model starts without it
    assert ff.update(False, observing=True, qdot_act=qdot, tau_applied=tau)  # switched off: a new model
    assert cons.external is None and np.array_equal(ff.observer.force, np.zeros(3))
    assert not ff.update(False, observing=True, qdot_act=qdot, tau_applied=tau)
    assert ff.update(True, observing=False, qdot_act=qdot, tau_applied=tau) and cons.external is None


def test_settings_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        T.parking.kp = 1.0
