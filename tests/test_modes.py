"""control_core.modes: the mode table's rows, as the controller's priorities require them."""

from __future__ import annotations

import pytest

from control_core.errors import ConfigError
from control_core.intent import HandMode
from control_core.modes import Level, mode_table
from control_core.tuning import load_tuning

TUNING = load_tuning()
MODES = mode_table(TUNING.modes)


def roles(levels):
    return [level.role for level in levels]


def test_guide_mode_ranks_a_strict_heading_above_the_posture():
    guide = MODES[HandMode.GUIDE]
    assert roles(guide.active) == ["com", "hand", "base", "posture"]
    assert guide.active[2].holds_heading and guide.led_by_hand and guide.base_heading_held and guide.guard_by_level
    assert guide.com_gains == TUNING.modes.guide_com_gains and guide.hand_gains == (1.0, 1.0)


def test_goal_mode_ranks_only_the_heading_above_the_posture_and_the_base_last():
    goal = MODES[HandMode.GOAL]
    assert roles(goal.active) == ["com", "hand", "heading", "posture", "base"]
    assert not any(level.holds_heading for level in goal.active) and not goal.led_by_hand
    assert not goal.guard_by_level  # the levels below the hand drive the base after the goal: one weight
    assert goal.hand_gains == TUNING.modes.goal_hand_gains and goal.com_gains == (1.0, 1.0)


@pytest.mark.parametrize("mode", list(HandMode))
def test_while_the_arm_is_shaped_there_is_no_hand_level_and_the_heading_is_strict(mode):
    row = MODES[mode]
    assert roles(row.levels(shaping=True)) == ["com", "posture", "base"]
    assert row.levels(shaping=True)[-1].holds_heading
    assert row.levels(shaping=False) is row.active
    assert roles(row.active)[0] == "com"  # the balance first, in every row


def test_an_unknown_role_is_refused():
    with pytest.raises(ConfigError, match="'elbow'"):
        Level("elbow")
