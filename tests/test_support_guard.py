"""control_core.limits.support_guard on synthetic loads (the controller's use of it: test_controller_levels)."""

from __future__ import annotations

import pytest

from control_core.limits.support_guard import SupportGuard

FLOOR = [30.0, 30.0, 30.0]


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
    guard = SupportGuard(30.0)
    assert guard.floors([200.0, 60.0, 100.0]) == [30.0, 30.0, 30.0]
    guard.max_load_swing = 50.0
    assert guard.floors([200.0, 60.0, 100.0]) == [150.0, 30.0, 50.0]
