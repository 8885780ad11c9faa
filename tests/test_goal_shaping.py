"""control_core.goal_shaping: goals glide at their speed, and the hand follows a led target, a jump slower."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from control_core.goal_shaping import FixedGlide, LedTarget, glide_step
from control_core.tasks import ComTask, Gains
from control_core.tuning import load_tuning

DT = 1e-3
GOALS = load_tuning().goals


def test_a_glide_step_is_speed_dt_long_and_lands_on_the_target_itself():
    target = np.array([1.0, 0.0])
    goal, dist = glide_step(np.zeros(2), target, 0.5, DT)
    assert dist == 1.0 and np.linalg.norm(goal) == pytest.approx(0.5 * DT, rel=1e-12)
    near = target - [0.4 * DT, 0.0]
    assert glide_step(near, target, 0.5, DT)[0] is target


def test_a_fixed_glide_reaches_its_target_and_is_idle_there_until_the_goal_moves():
    task = ComTask(np.array([0.01, 0.0]), Gains(1.0, 1.0))
    glide = FixedGlide(task, np.zeros(2), speed=0.1)
    for _ in range(99):
        glide.step(DT)
    assert task.goal[0] == pytest.approx(0.01 - 99 * 0.1 * DT, abs=1e-12)
    glide.step(DT)
    glide.step(DT)
    arrived = task.goal
    assert np.array_equal(arrived, np.zeros(2))
    glide.step(DT)
    assert task.goal is arrived  # idle: not set again
    task.set_goal(np.array([0.0, 0.002]))  # moved by someone else: it glides back
    glide.step(DT)
    assert task.goal[1] == pytest.approx(0.002 - 0.1 * DT)


def led(target_speed: float, seconds: float, update_s: float = 0.03) -> float:
    """The allowed speed after a goal-mode target led at target_speed, updated every update_s (a UI's rate)."""
    led = LedTarget(GOALS, DT)
    target, speed = np.zeros(3), 0.0
    for k in range(round(seconds / DT)):
        if k % round(update_s / DT) == 0:
            target = target + np.array([target_speed * update_s, 0.0, 0.0])
        speed = led.speed(target, led_by_hand=False, restart=False)
    return speed


def test_a_led_target_is_followed_at_a_margin_over_its_mean_rate_within_the_jump_and_hand_speeds():
    assert led(0.3, 2.0) == pytest.approx(GOALS.target_rate_margin * 0.3, rel=0.03)
    assert led(0.05, 2.0) == GOALS.jump_speed  # slow leads still glide at the jump speed
    assert led(1.0, 2.0) == GOALS.hand_speed  # capped
    assert led(1.0, 2.0, update_s=0.1) == GOALS.jump_speed  # 10 cm a step: each one a jump


def test_the_first_target_a_restart_or_a_jump_goes_at_the_jump_speed_and_guide_mode_at_the_hand_speed():
    led = LedTarget(GOALS, DT)
    assert led.speed(np.zeros(3), led_by_hand=False, restart=False) == GOALS.jump_speed
    assert led.speed(np.zeros(3), led_by_hand=True, restart=False) == GOALS.hand_speed
    assert led.speed(np.ones(3), led_by_hand=True, restart=False) == GOALS.hand_speed  # a jump of an offset
    assert led.speed(np.ones(3), led_by_hand=False, restart=True) == GOALS.jump_speed


def test_the_rate_low_pass_has_its_time_constant():
    fast = LedTarget(dataclasses.replace(GOALS, target_rate_tau_s=0.01), DT)
    target = np.zeros(3)
    fast.speed(target, False, False)
    for _ in range(100):  # 0.1 s at 0.36 m/s: ten time constants
        target = target + np.array([0.36 * DT, 0.0, 0.0])
        speed = fast.speed(target, False, False)
    assert speed == pytest.approx(min(GOALS.hand_speed, GOALS.target_rate_margin * 0.36), rel=1e-3)
