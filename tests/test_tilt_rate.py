"""control_core.tilt_rate: the terrain's tilt rate follows a slope change and its end, not the rocking."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.backend import BusFeedback
from control_core.core import ControlCore
from control_core.errors import ConfigError
from control_core.intent import HandMode, IntentBox
from control_core.tilt_rate import TiltRate
from control_core.tuning import load_tuning

TILT_CUTOFF_HZ = load_tuning().tilt.cutoff_hz

DT = 1e-3


def feed(rate: TiltRate, samples) -> np.ndarray:
    """The outputs (n, 2) for gyro samples (n, 2)."""
    return np.array([rate.update(np.asarray(s, dtype=float)) for s in samples])


def slow_alone(samples, hz: float = 1.0) -> np.ndarray:
    """A single first-order low pass at hz: what the minmod is measured against."""
    weight, y, out = 1.0 - math.exp(-2 * math.pi * hz * DT), np.zeros(2), []
    for s in samples:
        y = y + weight * (np.asarray(s) - y)
        out.append(y)
    return np.array(out)


def test_a_steady_rate_passes():
    out = feed(TiltRate(DT, 1.0, 10.0), [(0.1, -0.25)] * 3000)
    np.testing.assert_allclose(out[-1], (0.1, -0.25), rtol=1e-6)


@pytest.mark.parametrize("cutoffs", [(1.0, 10.0), TILT_CUTOFF_HZ])
def test_the_end_of_a_slope_change_is_followed_within_tens_of_ms(cutoffs):
    # The base pitches at 0.25 rad/s for 0.6 s (a slope change under the wheels), then is level.
    samples = [(0.0, 0.25)] * 600 + [(0.0, 0.0)] * 100
    out, alone = feed(TiltRate(DT, *cutoffs), samples), slow_alone(samples, cutoffs[0])
    after = 600 + 30  # 30 ms after the end
    assert 0.0 <= out[after, 1] < 0.05
    assert alone[after, 1] > 0.15  # the 1 Hz low pass alone still reads most of the rate
    # Through the change itself it reads what the slow one does (the smaller of the two).
    np.testing.assert_allclose(out[:600, 1], alone[:600, 1], rtol=1e-12)


@pytest.mark.parametrize("cutoffs", [(1.0, 10.0), TILT_CUTOFF_HZ])
def test_rocking_about_zero_passes_less_than_the_slow_filter(cutoffs):
    t = np.arange(2000) * DT
    samples = np.stack([0.1 * np.sin(2 * np.pi * 10 * t), 0.1 * np.cos(2 * np.pi * 13 * t)], axis=1)
    out, alone = feed(TiltRate(DT, *cutoffs), samples)[1000:], slow_alone(samples, cutoffs[0])[1000:]
    assert np.abs(out).max() <= np.abs(alone).max() + 1e-12  # never more than the slow one's peak
    assert np.sqrt(np.mean(out**2)) < 0.99 * np.sqrt(np.mean(alone**2))  # the slow one alone: equal
    assert np.mean(out == 0.0) > 0.15  # where the two disagree in sign, nothing passes


def test_rocking_about_a_steady_rate_never_raises_it():
    t = np.arange(3000) * DT
    samples = np.stack([np.zeros_like(t), 0.2 + 0.1 * np.sin(2 * np.pi * 10 * t)], axis=1)
    out, alone = feed(TiltRate(DT, 1.0, 10.0), samples), slow_alone(samples)
    assert np.all(np.abs(out[:, 1]) <= np.abs(alone[:, 1]) + 1e-12)
    assert 0.15 < out[2000:, 1].mean() <= 0.2


def test_disagreeing_signs_give_zero():
    samples = [(0.2, 0.2)] * 2000 + [(-0.2, -0.2)] * 20
    out = feed(TiltRate(DT, 1.0, 10.0), samples)
    np.testing.assert_array_equal(out[-1], (0.0, 0.0))  # fast already negative, slow still positive


@pytest.mark.parametrize(
    ("slow", "fast", "named"),
    [(10.0, 1.0, "slow_hz"), (1.0, 600.0, "fast_hz"), (math.nan, 10.0, "slow_hz"), (0.0, 10.0, "slow_hz")],
)
def test_bad_cutoffs_are_refused_by_name(slow, fast, named):
    with pytest.raises(ConfigError, match=named) as err:
        TiltRate(DT, slow, fast)
    assert repr(slow if named == "slow_hz" else fast) in str(err.value)  # the message names the value


def test_the_slow_rate_alone_on_request_while_both_keep_running():
    samples = [(0.0, 0.25)] * 600 + [(0.0, 0.0)] * 30
    both, slow = TiltRate(DT, 1.0, 10.0), TiltRate(DT, 1.0, 10.0)
    feed(both, samples)
    alone = np.array([slow.update(np.asarray(s, dtype=float), follow_ends=False) for s in samples])
    np.testing.assert_allclose(alone, slow_alone(samples), rtol=1e-12)
    # The fast one ran meanwhile: asked for again, the rate follows the end at once.
    assert slow.update(np.zeros(2))[1] == both.update(np.zeros(2))[1] < 0.05


@pytest.mark.parametrize(("mode", "follows_the_end"), [(HandMode.GUIDE, True), (HandMode.GOAL, False)])
def test_the_core_follows_the_end_led_by_the_hand_only(controller_model, mode, follows_the_end):
    """ControlCore's COM task sees the pair's rate in guide mode and the slow rate alone in goal mode."""
    box = IntentBox()
    box.update(hand_mode=mode)
    core = ControlCore(controller_model, DT, box, np.zeros(3))
    z = np.zeros(12)

    def reading(pitch_rate: float) -> BusFeedback:
        return BusFeedback(
            0.0,
            z,
            z,
            z,
            z.astype(bool),
            z.astype(bool),
            np.array([1.0, 0, 0, 0]),
            np.array([0.0, pitch_rate, 0.0]),
            np.zeros(3),
        )

    for _ in range(600):
        core.estimate(reading(0.25))
    for _ in range(30):
        core.estimate(reading(0.0))
    # Nothing loaded or guarded yet: the COM task's rate is the filter's output unscaled.
    assert core.support.least_wheel_load == np.inf and core.controller.support_scale == 1.0
    seen = core.com.tilt_rate[1]
    if follows_the_end:
        assert 0.0 <= seen < 0.05
    else:
        assert seen == pytest.approx(slow_alone([(0.0, 0.25)] * 600 + [(0.0, 0.0)] * 30, TILT_CUTOFF_HZ[0])[-1, 1])
