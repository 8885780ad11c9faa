"""control_core.gain_glide: gains glide first-order to their targets, land on them, and cost nothing after."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from control_core.gain_glide import GainGlide, glided, scaled
from control_core.tasks import MAX_KP, MAX_KV, Gains


def test_one_step_moves_by_the_weight_and_lands_within_1e9():
    assert glided(Gains(0.0, 10.0), 100.0, 20.0, 0.1) == Gains(10.0, 11.0)
    assert glided(Gains(100.0 - 1e-8, 20.0), 100.0, 20.0, 0.1) == Gains(100.0, 20.0)
    same = Gains(100.0, 20.0)
    assert glided(same, 100.0, 20.0, 0.1) is same


def test_scaled_gains_are_capped_at_what_a_task_accepts():
    assert scaled(Gains(100.0, 10.0), (0.5, 2.0)) == (50.0, 20.0)
    assert scaled(Gains(MAX_KP, MAX_KV), (2.0, 2.0)) == (MAX_KP, MAX_KV)


def test_the_glide_reaches_its_targets_and_works_them_out_only_when_the_key_changes():
    owner = SimpleNamespace(gains=Gains(0.0, 0.0))
    calls = []

    def targets(kp):
        calls.append(kp)
        return [(owner, "gains", kp, 10.0)]

    alpha = 1.0 - math.exp(-1e-3 / 0.05)
    glide = GainGlide(alpha)
    for _ in range(50):  # one time constant
        glide.step("a", targets, 100.0)
    assert owner.gains.kp == pytest.approx(100.0 * (1.0 - math.exp(-1.0)), rel=1e-6)
    for _ in range(2000):
        glide.step("a", targets, 100.0)
    assert owner.gains == Gains(100.0, 10.0) and calls == [100.0]
    glide.step("b", targets, 50.0)
    assert calls == [100.0, 50.0] and owner.gains.kp < 100.0
