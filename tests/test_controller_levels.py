"""The support guard and the yielding base level, against the controller's own model."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from control_core.limits.support_guard import SupportGuard
from control_core.tasks import BaseTask, Gains
from control_core.tuning import load_tuning
from tests.control_fixtures import Stack, bent_state


def on_slope(cm, degrees=8.0):
    q = cm.neutral()
    half = np.radians(degrees) / 2
    q[3:7] = [0.0, -np.sin(half), 0.0, np.cos(half)]  # pitched nose-up, as on the ramp
    return q


def test_support_guard_keeps_every_wheel_loaded(controller_model):
    """On the slope with the COM 7.6 cm behind the wheels' centre, the full law pulls the front wheel down."""
    s = Stack(controller_model)
    s.set_state(on_slope(controller_model), np.zeros(12))
    full = s.ctrl.compute()
    assert s.ctrl.normal_forces(full.tau_unsaturated).min() < -100.0  # what a bilateral model allows
    guard = SupportGuard(dataclasses.replace(load_tuning().support, min_normal_force=30.0))
    s.ctrl.limits = [guard]
    guarded = s.ctrl.compute()
    forces = s.ctrl.normal_forces(guarded.tau_unsaturated)
    assert forces.min() >= 30.0 - 1e-6
    assert 0.0 < guarded.support_scale < 1.0
    # The guard scales the references only: the COM accelerates the same way, less.
    qddot = s.cons.forward_dynamics(guarded.tau_unsaturated)
    state = s.tasks[0].evaluate(s.dyn)
    acc = state.jacobian @ qddot + state.drift
    ref = guarded.levels[0].reference
    assert np.allclose(acc, guarded.support_scale * ref, atol=1e-6)
    # A reset (the law switched off) forgets the guard's weight with the rest: the core scales the
    # COM task's tilt term by it before the first tick of the next enabling.
    s.ctrl.reset()
    assert s.ctrl.support_scale == 1.0 and guard.least_wheel_load == np.inf


def test_load_swing_limit_bounds_what_the_references_take_off_a_wheel(controller_model):
    """With max_load_swing set, no wheel's predicted load falls more than that below its load under the
    hold torque (the references scaled as the guard scales them), and the limit binds where it must."""
    s = Stack(controller_model)
    s.set_state(on_slope(controller_model), np.zeros(12))
    full = s.ctrl.compute().tau_unsaturated
    guard = SupportGuard(dataclasses.replace(load_tuning().support, min_normal_force=-1e9))  # the swing limit alone
    guard.max_load_swing = 20.0
    s.ctrl.limits = [guard]
    guarded = s.ctrl.compute()
    scale = guarded.support_scale
    assert 0.0 < scale < 1.0  # the COM correction on the slope swings the loads by more
    hold = (guarded.tau_unsaturated - scale * full) / (1.0 - scale)  # tau = hold + scale (full - hold)
    taken = s.ctrl.normal_forces(hold) - s.ctrl.normal_forces(guarded.tau_unsaturated)
    assert taken.max() == pytest.approx(20.0, abs=1e-6)  # binding on the wheel it protects, no more


def test_yielding_base_level_leaves_higher_tasks_exact_and_holds_at_zero_reference(controller_model):
    rng = np.random.default_rng(9)
    strict = Stack(controller_model)
    with_base = Stack(controller_model)
    with_base.tasks.append(BaseTask(np.zeros(3), Gains(0.0, 2.0)))
    with_base.ctrl.tasks = with_base.tasks
    q, qdot_act = bent_state(controller_model, rng)
    for s in (strict, with_base):
        s.set_state(q, qdot_act)
    a_strict = strict.cons.forward_dynamics(strict.ctrl.compute().tau_unsaturated)
    out = with_base.ctrl.compute()
    a_base = with_base.cons.forward_dynamics(out.tau_unsaturated)
    for task in strict.tasks[:2]:  # COM and hand accelerations are unchanged by the base level
        j = task.evaluate(strict.dyn).jacobian
        assert np.allclose(j @ a_strict, j @ a_base, atol=1e-8)
    # The base level damps: its force opposes the base's velocity.
    base = with_base.tasks[3].evaluate(with_base.dyn)
    rate = base.jacobian @ with_base.dyn.v
    assert np.dot(out.levels[3].reference, rate) < 0


def test_higher_tasks_move_a_yielding_base(controller_model):
    """A hand pulled forward (30 N, in the model) drags a yielding base along; a strict base level resists."""
    results = {}
    for yields in (True, False):
        s = Stack(controller_model)
        base = BaseTask(np.zeros(3), Gains(0.0, 0.5))
        base.yields = yields
        s.tasks.append(base)
        s.ctrl.tasks = s.tasks
        q, v = controller_model.neutral(), np.zeros(19)
        s.set_state(q, np.zeros(12))
        s.tasks[1].goal = s.tasks[1].evaluate(s.dyn).x
        pull = np.array([30.0, 0.0, 0.0])
        for _ in range(1000):
            s.update(q, v)
            tau = s.ctrl.compute().tau_unsaturated
            j_hand = s.dyn.frame_jacobian(controller_model.hand_frame)[:3]
            v = v + 1e-3 * s.cons.forward_dynamics(tau, external=j_hand.T @ pull)
            q = pin.integrate(controller_model.model, q, v * 1e-3)
        results[yields] = q[0]
    assert results[True] > 0.05 and results[True] > 4 * abs(results[False]), results
