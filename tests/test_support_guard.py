"""control_core.limits.support_guard on synthetic predicted loads (the controller's use: test_controller_levels)."""

from __future__ import annotations

import math

import pytest

from control_core.limits.support_guard import SupportGuard


def test_loads_above_the_floor_let_the_references_through():
    guard = SupportGuard(30.0)
    assert guard.weight([[100.0, 90.0, 90.0], [80.0, 90.0, 90.0], [60.0, 70.0, 70.0]]) == 1.0
    assert guard.least_wheel_load == 60.0


def test_a_wheel_the_references_unload_scales_them_to_the_floor_exactly():
    guard = SupportGuard(30.0)
    scale = guard.weight([[-70.0, 130.0, 130.0], [200.0, 100.0, 100.0], [150.0, 150.0, 150.0]])
    assert scale == pytest.approx(0.5)  # 130 + 0.5 (-70 - 130) = 30
    assert guard.least_wheel_load == pytest.approx(30.0)


def test_a_hold_below_the_floor_is_not_the_references_doing():
    guard = SupportGuard(30.0)
    assert guard.weight([[20.0, 10.0, 10.0], [100.0, 100.0, 100.0], [100.0, 100.0, 100.0]]) == 1.0


def test_the_load_swing_limits_what_the_references_take_off_a_loaded_wheel():
    guard = SupportGuard(30.0)
    guard.max_load_swing = 50.0
    scale = guard.weight([[100.0, 200.0, 200.0], [300.0, 200.0, 200.0], [200.0, 200.0, 200.0]])
    assert scale == pytest.approx(0.5) and guard.least_wheel_load == pytest.approx(150.0)


def test_a_non_finite_prediction_reads_as_no_load_and_a_reset_forgets_it():
    guard = SupportGuard(30.0)
    guard.weight([[math.nan, 100.0, 100.0], [100.0, 100.0, 100.0], [100.0, 100.0, 100.0]])
    assert guard.least_wheel_load == -math.inf
    guard.reset()
    assert guard.least_wheel_load == math.inf
