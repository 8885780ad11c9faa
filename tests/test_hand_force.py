"""The operator's force on the hand: estimated from the dynamics, compensated by the strict levels, let
through to the base's translation, held off its heading."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from control_core.errors import ConfigError
from control_core.hand_force import HandForceObserver
from control_core.tasks import BaseTask, Gains
from tests.control_fixtures import Stack, bent_state, task_accelerations

DT = 1e-3
PULL = np.array([40.0, -15.0, 5.0])  # N, world


def hand_jacobian(stack):
    return stack.dyn.frame_jacobian(stack.cm.hand_frame)[:3]


def test_observer_recovers_a_constant_pull_from_a_model_exact_motion(controller_model):
    """Integrated with the controller's own model and a pull at the hand, the estimate converges to the pull."""
    s = Stack(controller_model)
    observer = HandForceObserver(s.cons, DT, cutoff_hz=5.0)
    q, v = controller_model.neutral(), np.zeros(controller_model.model.nv)
    s.update(q, v)
    for task in s.tasks[:2]:
        task.goal = task.evaluate(s.dyn).x
    tau = np.zeros(12)
    for _ in range(500):  # 0.5 s: sixteen time constants of the 5 Hz filter
        s.update(q, v)
        observer.update(v[controller_model.actuated_v], tau)  # what the drives applied over the last period
        tau = s.ctrl.compute().tau_unsaturated
        v = v + DT * s.cons.forward_dynamics(tau, external=hand_jacobian(s).T @ PULL)
        q = pin.integrate(controller_model.model, q, v * DT)
    assert np.allclose(observer.force, PULL, atol=1e-3), observer.force
    observer.reset()
    assert np.array_equal(observer.force, np.zeros(3))


def test_the_estimate_is_a_new_array_each_tick(controller_model):
    """Each tick's report keeps the estimate it was given: a later update must not change it."""
    s = Stack(controller_model)
    observer = HandForceObserver(s.cons, DT)
    s.update(controller_model.neutral(), np.zeros(controller_model.model.nv))
    first = observer.update(np.zeros(12), np.zeros(12))
    kept = first.copy()
    second = observer.update(np.zeros(12), np.full(12, 5.0))  # torque the still robot does not explain
    assert second is not first and np.array_equal(first, kept) and not np.array_equal(second, kept)


def test_observer_rejects_bad_settings(controller_model):
    s = Stack(controller_model)
    with pytest.raises(ConfigError, match="cutoff_hz"):
        HandForceObserver(s.cons, DT, cutoff_hz=600.0)
    with pytest.raises(ConfigError, match="max_force"):
        HandForceObserver(s.cons, DT, max_force=float("nan"))


def stack_with_base(controller_model):
    """COM > hand > base (translation yields, heading strict) > posture, at a bent, moving state."""
    s = Stack(controller_model)
    s.tasks.insert(2, BaseTask(np.zeros(3), Gains(0.0, 0.5), Gains(20.0, 9.0)))
    s.ctrl.tasks = s.tasks
    s.set_state(*bent_state(controller_model, np.random.default_rng(7)))
    return s


def test_strict_levels_meet_their_references_under_a_known_pull(controller_model):
    s = stack_with_base(controller_model)
    s.cons.set_external(hand_jacobian(s).T @ PULL)
    out = s.ctrl.compute()
    acc = task_accelerations(s, out.tau_unsaturated)[1]
    assert np.allclose(acc[0], out.levels[0].reference, atol=1e-8), "COM"
    assert np.allclose(acc[1], out.levels[1].reference, atol=1e-8), "hand"
    assert acc[2][2] == pytest.approx(out.levels[2].reference[2], abs=1e-8), "the heading"


def test_the_pull_moves_the_base_translation_only(controller_model):
    """The yielding translation takes the pull's push (the robot follows the operator); the strict
    heading does not turn with the pull's moment."""
    free, pulled = stack_with_base(controller_model), stack_with_base(controller_model)
    pulled.cons.set_external(hand_jacobian(pulled).T @ PULL)
    a_free = task_accelerations(free, free.ctrl.compute().tau_unsaturated)[1][2]
    a_pulled = task_accelerations(pulled, pulled.ctrl.compute().tau_unsaturated)[1][2]
    push = a_pulled[:2] - a_free[:2]
    print(f"base acceleration the pull adds: {push} m/s^2")
    assert push @ PULL[:2] / np.linalg.norm(PULL[:2]) > 0.1
    assert a_pulled[2] == pytest.approx(a_free[2], abs=1e-8)
