"""control_core.torque_pipeline: the fault timer, the enable mask, traction, the enable ramp and the crossfade."""

from __future__ import annotations

import numpy as np
import pytest

from control_core.controller import ControlOutput
from control_core.torque_pipeline import TorquePipeline, WheelSlip
from control_core.tuning import load_tuning
from models.joints import BASE, N_ACTUATED, UPPER_BODY

DT = 1e-3
T = load_tuning().torque
LIMITS = np.full(N_ACTUATED, 10.0)
ALL = np.ones(N_ACTUATED, bool)
ROLLING = WheelSlip(np.zeros(N_ACTUATED), np.zeros(N_ACTUATED), None)


def law(tau: float = 1.0, valid: bool = True) -> ControlOutput:
    torque = np.full(N_ACTUATED, tau)
    return ControlOutput(torque, torque, np.zeros(N_ACTUATED, bool), (), valid=valid)


def ramped() -> TorquePipeline:
    pipeline = TorquePipeline(T, DT, LIMITS)
    while not pipeline.ramped:
        pipeline.advance_ramp(True)
    return pipeline


def test_the_upper_body_ramps_in_over_the_ramp_time_and_the_base_at_once():
    pipeline = TorquePipeline(T, DT, LIMITS)
    steps = 0
    while not pipeline.ramped:
        pipeline.advance_ramp(True)
        steps += 1
        if steps == round(0.5 * T.ramp_s / DT):
            tau = pipeline.run(law(), ALL.copy(), ROLLING)
            assert tau[UPPER_BODY] == pytest.approx(0.5) and np.all(tau[BASE] == 1.0)
    assert abs(steps - round(T.ramp_s / DT)) <= 1  # the sum of the steps rounds either way
    pipeline.advance_ramp(False)
    assert pipeline.ramp == 0.0


def test_a_disabled_drive_gets_no_torque():
    enable = ALL.copy()
    enable[BASE] = False
    tau = ramped().run(law(), enable, ROLLING)
    assert np.all(tau[BASE] == 0.0) and np.all(tau[UPPER_BODY] == 1.0)


def test_an_invalid_law_disables_every_drive_after_the_fault_hold_time():
    pipeline = ramped()
    for k in range(round(T.fault_hold_s / DT)):
        enable = ALL.copy()
        pipeline.run(law(valid=False), enable, ROLLING)
        assert enable.all() == (k < round(T.fault_hold_s / DT) - 1)
    enable = ALL.copy()
    pipeline.run(law(valid=True), enable, ROLLING)
    assert enable.all()  # a valid tick resets the timer


def test_a_crossfade_blends_from_the_last_torque_over_its_time():
    pipeline = ramped()
    pipeline.run(law(2.0), ALL.copy(), ROLLING)
    pipeline.start_crossfade()
    first = pipeline.run(law(0.0), ALL.copy(), ROLLING)
    assert np.allclose(first, 2.0)
    for _ in range(round(0.5 * T.crossfade_s / DT) - 1):
        half = pipeline.run(law(0.0), ALL.copy(), ROLLING)
    assert np.allclose(half, 2.0 * (1.0 - 0.5 + DT / T.crossfade_s), atol=1e-9)
    for _ in range(round(T.crossfade_s / DT)):
        done = pipeline.run(law(0.0), ALL.copy(), ROLLING)
    assert np.all(done == 0.0)


def test_a_slipping_wheel_is_damped_toward_the_rolling_speed_for_the_hold_time():
    pipeline = ramped()
    velocity, rolling = np.zeros(N_ACTUATED), np.zeros(N_ACTUATED)
    velocity[BASE] = [50.0, 1.0, 0.0]
    rolling[BASE] = [1.0, 1.0, 1.0]
    tau = pipeline.run(law(), ALL.copy(), WheelSlip(velocity, rolling, 0))
    damping = -T.traction_damping * (velocity[BASE] - rolling[BASE])
    assert tau[BASE][0] == max(damping[0], -LIMITS[0])  # clipped at the drive's limit
    assert np.all(tau[BASE][1:] == 1.0)  # the others keep the law's
    for _ in range(round(T.traction_hold_s / DT) - 1):
        tau = pipeline.run(law(), ALL.copy(), WheelSlip(velocity, rolling, None))
        assert tau[BASE][0] != 1.0
    tau = pipeline.run(law(), ALL.copy(), WheelSlip(velocity, rolling, None))
    assert tau[BASE][0] == 1.0


def test_a_malformed_cycle_skips_traction():
    pipeline = ramped()
    velocity = np.zeros(N_ACTUATED)
    velocity[BASE] = 50.0
    pipeline.run(law(), ALL.copy(), WheelSlip(velocity, np.zeros(N_ACTUATED), 0))
    assert np.all(pipeline.run(law(), ALL.copy(), None)[BASE] == 1.0)
