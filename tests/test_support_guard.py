"""control_core.limits.support_guard on synthetic loads (the controller's use of it: test_controller_levels)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from control_core.constraints import ConstrainedDynamics
from control_core.dynamics import RobotDynamics
from control_core.limits.support_guard import SupportGuard
from control_core.tuning import load_tuning

FLOOR = [30.0, 30.0, 30.0]
SETTINGS = load_tuning().support


def guard_at(min_normal_force: float) -> SupportGuard:
    return SupportGuard(dataclasses.replace(SETTINGS, min_normal_force=min_normal_force))


def test_led_by_hand_the_swing_limit_grows_with_the_com_error_beyond_its_free_band():
    guard = guard_at(30.0)
    s = SETTINGS
    guard.update(led_by_hand=True, by_level=True, com_error=np.array([s.lead_swing_free_m * 0.6, 0.0]))
    assert guard.max_load_swing == s.lead_load_swing and guard.by_level
    beyond = 0.002
    guard.update(True, False, np.array([0.0, -(s.lead_swing_free_m + beyond)]))
    assert guard.max_load_swing == pytest.approx(s.lead_load_swing + s.lead_swing_per_m * beyond)
    assert not guard.by_level
    guard.update(led_by_hand=False, by_level=False, com_error=np.array([0.05, 0.0]))
    assert guard.max_load_swing is None  # in goal mode the floor alone


def test_the_top_level_keeps_its_share_while_the_floor_allows_and_the_lower_ones_give_way():
    hold = [130.0, 100.0, 150.0]
    effects = [[-60.0, 20.0, 0.0], [-80.0, 0.0, 0.0], [10.0, 0.0, 0.0]]  # COM, hand, posture
    weights = [1.0, 1.0, 1.0]
    loads = SupportGuard.lexicographic(hold, FLOOR, effects, weights)
    assert weights == [1.0, pytest.approx(0.5), 1.0]  # 130 - 60 = 70, then 70 - 0.5 80 = 30, then + 10
    assert loads == pytest.approx([40.0, 120.0, 150.0])


def test_a_share_that_would_break_the_floor_alone_is_cut_to_it_and_the_levels_below_get_nothing_there():
    weights = [1.0, 1.0]
    loads = SupportGuard.lexicographic([130.0, 100.0, 100.0], FLOOR, [[-200.0, 0.0, 0.0], [-5.0, 0.0, 0.0]], weights)
    assert weights == [pytest.approx(0.5), 0.0] and loads[0] == pytest.approx(30.0)


def test_a_share_that_loads_a_wheel_passes_whatever_the_floor():
    weights = [1.0]
    SupportGuard.lexicographic([10.0, 100.0, 100.0], FLOOR, [[50.0, -20.0, 0.0]], weights)
    assert weights == [1.0]


def test_weights_lowered_by_an_earlier_limit_stay_lowered():
    weights = [0.25, 1.0]
    loads = SupportGuard.lexicographic([100.0, 100.0, 100.0], FLOOR, [[-10.0, 0.0, 0.0], [-10.0, 0.0, 0.0]], weights)
    assert weights == [0.25, 1.0] and loads[0] == pytest.approx(87.5)


def test_the_swing_raises_a_loaded_wheels_floor_to_its_hold_load_less_the_swing():
    guard = guard_at(30.0)
    assert guard.floors([200.0, 60.0, 100.0]) == [30.0, 30.0, 30.0]
    guard.max_load_swing = 50.0
    assert guard.floors([200.0, 60.0, 100.0]) == [150.0, 30.0, 50.0]


def test_one_weight_for_every_level_where_the_guard_does_not_go_by_level(controller_model):
    """by_level False (goal mode): the weights all take the one weight that keeps every floor."""
    cons = ConstrainedDynamics(RobotDynamics(controller_model))
    cons.dyn.update(controller_model.neutral(), np.zeros(cons.dyn.nv))
    cons.update()
    hold = np.zeros(12)
    pull = np.zeros(12)
    pull[0:3] = 25.0  # the wheels' torques: large enough to take a wheel's load off in the model
    cols = np.stack([hold + pull, hold, hold], axis=1)
    shares = np.stack([0.5 * pull, 0.5 * pull], axis=1)
    guard = guard_at(30.0)
    forces = cons.normal_forces(cols)
    if np.all(forces[:, 0] >= 30.0):
        pull = -pull
        cols = np.stack([hold + pull, hold, hold], axis=1)
        shares = np.stack([0.5 * pull, 0.5 * pull], axis=1)
        forces = cons.normal_forces(cols)
    assert np.any(forces[:, 0] < 30.0), "the case binds"
    guard.by_level = False
    weights = [1.0, 1.0]
    guard.weigh(cons, cols, shares, weights)
    assert weights[0] == weights[1] < 1.0
    blended = cons.normal_forces(hold + weights[0] * pull)
    assert blended.min() == pytest.approx(30.0, abs=1e-6) and guard.least_wheel_load == pytest.approx(30.0, abs=1e-6)
