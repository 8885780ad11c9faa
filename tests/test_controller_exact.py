"""The controller against its own model: constraint identities, exact task accelerations, priorities."""

from __future__ import annotations

import numpy as np
import pytest

from control_core.errors import ConfigError
from control_core.tasks import Gains
from tests.control_fixtures import Stack, posture_projector, random_standing_state, task_accelerations

N_STATES = 10


@pytest.fixture(scope="module")
def states(controller_model):
    rng = np.random.default_rng(5)
    return [random_standing_state(controller_model, rng) for _ in range(N_STATES)]


def test_constraint_identities(controller_model, states):
    s = Stack(controller_model)
    for q, qdot_act in states:
        v = s.set_state(q, qdot_act)
        c = s.cons
        p = c.projections()
        a_inv = np.linalg.inv(s.dyn.mass)
        assert np.allclose(c.jacobian @ v, 0.0, atol=1e-12), "qdot = UNbar_c qdot_act violates J_c qdot = 0"
        assert np.allclose(c.jacobian @ c.unbar_c, 0.0, atol=1e-12)
        assert np.allclose(p.un_c @ p.unbar_c, np.eye(12), atol=1e-10), "UNbar_c is not a right inverse of U N_c"
        assert np.allclose(p.null_c @ p.null_c, p.null_c, atol=1e-12), "N_c is not idempotent"
        assert np.allclose(c.jacobian @ p.jbar_c, np.eye(7), atol=1e-10)
        assert np.allclose(p.null_c @ a_inv, a_inv @ p.null_c.T, atol=1e-12), "N_c is not dynamically consistent"
        assert np.linalg.matrix_rank(p.phi) == 12 and np.linalg.cond(p.phi) < 1e5
        # The actuated part of qdot is the one we started from.
        assert np.allclose(v[controller_model.actuated_v], qdot_act, atol=1e-10)


@pytest.mark.parametrize("locked", [False, True], ids=["wheels_free", "wheels_locked"])
def test_reduced_dynamics_are_the_papers_projections(controller_model, states, locked):
    """The 1 kHz path's constant G and phi* = (G^T A G)^-1 against eqs. 9-15 computed from A^-1;
    the reduced bias and the constraint forces against the full constrained dynamics."""
    s = Stack(controller_model)
    s.cons.set_wheels_locked(locked)
    rng = np.random.default_rng(6)
    for q, qdot_act in states:
        s.set_state(q, qdot_act)
        c, p = s.cons, s.cons.projections()
        scale = np.abs(p.phi).max()
        assert np.allclose(c.unbar_c, p.unbar_c, atol=1e-9), np.abs(c.unbar_c - p.unbar_c).max()
        assert np.allclose(c.phi, p.phi, atol=1e-9 * scale), np.abs(c.phi - p.phi).max() / scale
        a_inv = np.linalg.inv(s.dyn.mass)
        p_bias = p.null_c.T @ s.dyn.bias  # p = N_c^T (b + g)
        tau = rng.normal(scale=20.0, size=12)
        paper_qddot = a_inv @ (p.un_c.T @ tau - p_bias)  # eq. (4)
        assert np.allclose(c.forward_dynamics(tau), paper_qddot, atol=1e-8)
        # lambda = Jbar_c^T (U^T tau - b - g); the ground pushes with -lambda on the normal rows.
        lam = p.jbar_c.T @ (np.eye(s.dyn.nv)[controller_model.actuated_v].T @ tau - s.dyn.bias)
        assert np.allclose(s.ctrl.normal_forces(tau), -lam[c.NORMAL_ROWS], atol=1e-7)


@pytest.mark.parametrize("locked", [False, True], ids=["wheels_free", "wheels_locked"])
def test_a_known_external_force_enters_the_reduced_dynamics(controller_model, states, locked):
    """With an external generalized force f set, eq. (4) gains N_c^T f and the constraint forces
    Jbar_c^T f: the reduced forward dynamics and the predicted wheel loads against the full model."""
    s = Stack(controller_model)
    s.cons.set_wheels_locked(locked)
    rng = np.random.default_rng(8)
    for q, qdot_act in states[:5]:
        s.set_state(q, qdot_act)
        c, p = s.cons, s.cons.projections()
        force = s.dyn.frame_jacobian(controller_model.hand_frame)[:3].T @ rng.normal(scale=40.0, size=3)
        c.set_external(force)
        a_inv = np.linalg.inv(s.dyn.mass)
        tau = rng.normal(scale=20.0, size=12)
        drive = np.eye(s.dyn.nv)[controller_model.actuated_v].T @ tau + force - s.dyn.bias
        assert np.allclose(c.forward_dynamics(tau), a_inv @ p.null_c.T @ drive, atol=1e-8)
        assert np.allclose(s.ctrl.normal_forces(tau), -(p.jbar_c.T @ drive)[c.NORMAL_ROWS], atol=1e-7)
        c.update()  # a new tick forgets the force
        assert c.external is None and not c.external_acceleration.any()


def test_mass_matrix_is_symmetric(controller_model, states):
    """computeAllTerms fills both triangles of A: the reduced dynamics read it whole."""
    s = Stack(controller_model)
    for q, qdot_act in states:
        s.set_state(q, qdot_act)
        assert np.array_equal(s.dyn.mass, s.dyn.mass.T)


def test_feasible_tasks_reach_their_accelerations_and_lower_levels_do_not_disturb(controller_model, states):
    stacks = [Stack(controller_model, levels=k) for k in (1, 2, 3)]
    for q, qdot_act in states:
        results = []
        for s in stacks:
            s.set_state(q, qdot_act)
            out = s.ctrl.compute()
            assert out.valid
            qddot, acc = task_accelerations(s, out.tau_unsaturated)
            assert np.allclose(s.cons.jacobian @ qddot + s.cons.drift, 0.0, atol=1e-8), "constraint violated"
            results.append((out, acc))
        full_out, full_acc = results[2]
        com_ref, hand_ref = full_out.levels[0].reference, full_out.levels[1].reference
        assert np.allclose(full_acc[0], com_ref, atol=1e-8)
        assert np.allclose(full_acc[1], hand_ref, atol=1e-8)
        # Adding the hand, then the posture, leaves the COM (and then the hand) accelerations unchanged.
        assert np.allclose(results[0][1][0], full_acc[0], atol=1e-8)
        assert np.allclose(results[1][1][0], full_acc[0], atol=1e-8)
        assert np.allclose(results[1][1][1], full_acc[1], atol=1e-8)
        # 12 - 2 - 3 = 7 directions are left to the posture, but three of them are the
        # base translating and turning under a fixed upper body, which moves no joint
        # and (in guide mode) neither the hand nor the COM: the posture controls 4.
        # On a tilted base, turning about the base normal moves the COM in heading
        # axes a little: 5.
        assert [lvl.rank for lvl in full_out.levels[:2]] == [2, 3]
        assert full_out.levels[2].rank in (4, 5)


def test_posture_rank_upright(controller_model):
    s = Stack(controller_model)
    s.set_state(controller_model.neutral(), np.zeros(12))
    assert [lvl.rank for lvl in s.ctrl.compute().levels] == [2, 3, 4]


@pytest.mark.parametrize("goal_mode", [False, True], ids=["guide", "goal"])
def test_posture_level_gets_what_is_left(controller_model, states, goal_mode):
    """In the posture's free directions (Phi), the posture reaches Phi a_ref exactly. In goal mode the world
    hand task leaves some posture directions below the level's damping threshold: Phi must leave them out."""
    s = Stack(controller_model, goal_mode=goal_mode)
    k = 3 if goal_mode else 2
    damped = 0
    for q, qdot_act in states[:6]:
        s.set_state(q, qdot_act)
        out = s.ctrl.compute()
        _, acc = task_accelerations(s, out.tau_unsaturated)
        proj, n_damped = posture_projector(s)  # from the same metric the controller used
        damped += n_damped
        assert np.allclose(proj @ acc[k], proj @ out.levels[k].reference, atol=1e-8)
    assert damped > 0 or not goal_mode, "no state reached a damped posture direction: the test proves nothing"


def test_bad_gains_are_refused_by_name():
    with pytest.raises(ConfigError, match=r"gain kp = -1.0: expected a finite number in \[0, 100000\]"):
        Gains(-1.0, 1.0)
    with pytest.raises(ConfigError, match="kv"):
        Gains(1.0, float("nan"))


def test_nan_never_leaves_the_controller(controller_model, states):
    s = Stack(controller_model)
    q, qdot_act = states[0]
    s.set_state(q, qdot_act)
    good = s.ctrl.compute()
    assert good.valid
    s.tasks[1].goal = np.array([np.nan, 0.0, 0.0])  # bypassing set_goal's check, as a corrupted state would
    bad = s.ctrl.compute()
    assert not bad.valid and np.all(np.isfinite(bad.tau))
    assert np.array_equal(bad.tau, good.tau)
