"""Lyapunov property of the posture self-motion law: under a time-varying projection, and in the controller's
closed loop on its own model (goal mode, flat and tilted ground, the hand goal moving)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin
import pytest

from control_core.errors import ConfigError
from control_core.posture import PostureGains, self_motion_acceleration
from tests.control_fixtures import Stack, bent_state, posture_projector

GAINS = PostureGains(kp=20.0, kv=9.0, ke=5.0)


_MIX, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(4, 4)))
_BASIS0 = _MIX[:, :2]


def rotating_projection(t: float, rate: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """A rank-2 orthogonal projector Phi = B B^T in R^4 whose range turns, and its exact Phi_dot.

    B(t) = R(t) B0 with R(t) = M blockrot(t) M^T, so B_dot = K B with K skew and
    Phi_dot = K Phi - Phi K.
    """
    a, b = rate * t, 0.6 * rate * t
    block = np.zeros((4, 4))
    block[np.ix_([0, 2], [0, 2])] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    block[np.ix_([1, 3], [1, 3])] = [[np.cos(b), -np.sin(b)], [np.sin(b), np.cos(b)]]
    gen = np.zeros((4, 4))
    gen[0, 2], gen[2, 0], gen[1, 3], gen[3, 1] = -rate, rate, -0.6 * rate, 0.6 * rate
    rot = _MIX @ block @ _MIX.T
    k = _MIX @ gen @ _MIX.T
    basis = rot @ _BASIS0
    phi = basis @ basis.T
    return phi, k @ phi - phi @ k


def simulate(law, seconds=4.0, dt=2e-4, phi_dot_sign=1.0):
    x = np.array([0.8, -0.5, 0.3, 0.6])
    xdot = np.zeros(4)
    v_history, vdot_residual = [], []
    for k in range(int(seconds / dt)):
        phi, phi_dot = rotating_projection(k * dt)
        if law == "self_motion":
            v = self_motion_acceleration(phi, phi_dot_sign * phi_dot, x, xdot, GAINS)
        else:
            v = -GAINS.kp * x - GAINS.kv * xdot  # eq. 29: X itself
        xddot = phi @ v
        big_x = -GAINS.kp * x - GAINS.kv * xdot
        e = phi @ big_x
        v_history.append(0.5 * e @ e)
        # Vdot of the closed loop at this instant, exactly, plus E^T K_E E: zero for the right law.
        e_dot = phi_dot @ big_x + phi @ (-GAINS.kp * xdot - GAINS.kv * xddot)
        vdot_residual.append(e @ e_dot + GAINS.ke * e @ e)
        xdot = xdot + dt * xddot  # semi-implicit Euler
        x = x + dt * xdot
    return np.array(v_history), np.array(vdot_residual)


def test_self_motion_law_never_increases_V():
    v, residual = simulate("self_motion")
    # Vdot = -E^T K_E E exactly, at every instant
    assert np.max(np.abs(residual)) < 1e-6 * max(1.0, v[0])
    # and along the integrated trajectory V never increases (beyond integration round-off)
    assert np.all(np.diff(v) <= 1e-9 * v[0])
    assert v[-1] < 1e-6 * v[0]


def test_the_sign_of_the_extracted_eq41_breaks_it():
    v, residual = simulate("self_motion", phi_dot_sign=-1.0)
    assert np.max(np.abs(residual)) > 1.0, "with -Phi_dot X, Vdot departs from -E^T K_E E"
    assert np.any(np.diff(v) > 1e-6 * v[0]), "and V increases somewhere"


def test_naive_projection_stalls_where_self_motion_converges():
    v_self, _ = simulate("self_motion")
    v_naive, _ = simulate("naive")
    print(f"V after 4 s: self-motion {v_self[-1]:.3e}, naive {v_naive[-1]:.3e} (from {v_self[0]:.3e})")
    assert np.any(np.diff(v_naive) > 0), "the naive law lets V grow while the projection turns"
    assert v_naive[-1] > 1e3 * v_self[-1]


@pytest.mark.parametrize("name,value", [("kv", 0.0), ("ke", -1.0), ("kp", float("inf"))])
def test_posture_gains_are_validated(name, value):
    args = {"kp": 1.0, "kv": 1.0, "ke": 1.0} | {name: value}
    with pytest.raises(ConfigError, match=name):
        PostureGains(**args)


def balanced_on_a_plane(stack, tilt_rad: float, rng) -> np.ndarray:
    """q (20,): a bent posture (control_fixtures.bent_state) on ground tilted by tilt_rad about the base's
    y axis, as on a ramp the robot faces, with the hip (and the thorax, by the wire) leaned so that the
    COM is over the wheels: the controller's state on a ramp, not a fall it starts from."""
    cm = stack.cm
    q, _ = bent_state(cm, rng)
    q[3:7] = pin.Quaternion(pin.exp3(np.array([0.0, tilt_rad, 0.0]))).coeffs()
    com = stack.tasks[0]
    hip, thorax = cm.q_index("hip"), cm.q_index("thorax")
    bent = q[hip]

    def com_off(lean: float) -> float:
        q[hip] = q[thorax] = bent + lean
        stack.set_state(q, np.zeros(12))
        return float(np.linalg.norm(com.coordinate(stack.dyn) - com.goal))

    leans = np.linspace(-0.5, 0.5, 201)
    q[hip] = q[thorax] = bent + leans[int(np.argmin([com_off(x) for x in leans]))]
    return q


class ClosedLoop(NamedTuple):
    """Per tick of closed_loop: Vdot + E^T K_E E, with Vdot from the posture acceleration the model
    reaches (zero where the level delivers xddot_p = Phi v); E^T K_E E; V = E^T E / 2; Phi's rank. And
    the ticks x directions the posture level keeps but damps (those Phi leaves out)."""

    residual: np.ndarray
    scale: np.ndarray
    lyapunov: np.ndarray
    rank: np.ndarray
    damped: int


def closed_loop(cm, tilt_rad: float, seed: int, seconds: float = 0.6, goal_speed: float = 0.3) -> ClosedLoop:
    """The controller in goal mode driving its own model (the constrained dynamics integrated tick by tick,
    no torque limits) from balanced_on_a_plane while the world hand goal moves forward at goal_speed (m/s)."""
    s = Stack(cm, goal_mode=True)
    dt = s.ctrl.dt
    q = balanced_on_a_plane(s, tilt_rad, np.random.default_rng(seed))
    v = s.set_state(q, np.zeros(12))
    _, hand, heading, posture, base = s.tasks
    for task in (hand, heading, base):
        task.set_goal(task.coordinate(s.dyn))
    start = hand.goal.copy()
    k = s.tasks.index(posture)
    gains = s.ctrl._self_motion_gains(posture)
    residual, scale, lyapunov, rank = [], [], [], []
    damped = 0
    previous = None
    for i in range(int(seconds / dt)):
        hand.move_goal(start + np.array([goal_speed * i * dt, 0.0, 0.0]), dt, smoothing=0.2)
        out = s.ctrl.compute()
        assert out.valid
        state = posture.evaluate(s.dyn)
        qddot = s.cons.forward_dynamics(out.tau_unsaturated)
        phi, n_damped = posture_projector(s, keep=rank[-1] if rank else 0)
        damped += n_damped
        rank.append(round(np.trace(phi)))
        # The law's Phi_dot: the backward difference, none across a rank change (control_core/_hierarchy.cpp).
        same_rank = len(rank) > 1 and rank[-1] == rank[-2]
        phi_dot = (phi - previous) / dt if same_rank else np.zeros_like(phi)
        previous = phi
        xdot = state.jacobian @ v
        xddot = state.jacobian @ qddot + state.drift
        e = state.x - posture.goal
        big_x = -gains.kp * e - gains.kv * xdot
        big_e = phi @ big_x
        # The kernel ran the law on the same Phi and Phi_dot (its reference is v, reached in Phi's range).
        assert np.allclose(out.levels[k].reference, self_motion_acceleration(phi, phi_dot, e, xdot, gains))
        e_dot = phi_dot @ big_x + phi @ (-gains.kp * xdot - gains.kv * xddot)
        residual.append(big_e @ e_dot + gains.ke * big_e @ big_e)
        scale.append(gains.ke * big_e @ big_e)
        lyapunov.append(0.5 * big_e @ big_e)
        v = v + dt * qddot
        q = pin.integrate(cm.model, q, v * dt)
        v = s.cons.velocity_from_actuated(v[cm.actuated_v])  # back onto the constraints (J_c v = 0)
        s.update(q, v)
    return ClosedLoop(np.array(residual), np.array(scale), np.array(lyapunov), np.array(rank), damped)


@pytest.mark.parametrize("tilt_rad", [0.0, 0.14, 0.21], ids=["flat", "slope8", "slope12"])
def test_goal_mode_posture_law_descends_where_its_level_delivers(controller_model, tilt_rad):
    """Twelve balanced starts per ground, goal mode, the hand goal moving. On the ramps the world hand task
    leaves some posture directions below the level's damping threshold; the law leaves them out of Phi, so
    Vdot = -E^T K_E E at every tick (with them in, Vdot departed from it by 1.2 to 10 times E^T K_E E and V
    rose by up to 40 % a tick), and V falls tick by tick wherever Phi's rank holds (a direction entering Phi
    adds its part of X to E: V jumps there, as a switched law's does)."""
    damped, worst, rise = 0, 0.0, -np.inf
    for seed in range(12):
        run = closed_loop(controller_model, tilt_rad, seed)
        damped += run.damped
        worst = max(worst, float(np.max(np.abs(run.residual) / np.maximum(run.scale, 1e-6))))
        held = run.rank[1:] == run.rank[:-1]
        change = np.diff(run.lyapunov) / np.maximum(run.lyapunov[:-1], 1e-12)
        rise = max(rise, float(change[held].max()))
        assert run.lyapunov[-1] < 1e-4 * run.lyapunov[0], (
            f"seed {seed}: V {run.lyapunov[0]:.3g} -> {run.lyapunov[-1]:.3g}"
        )
    assert worst < 1e-5, f"Vdot departs from -E^T K_E E by {worst:.3g} of E^T K_E E"
    # 1 kHz steps of a continuous law: V may rise by a little of what it falls by (~0.7 % a tick) where Phi turns
    assert rise < 0.01, f"V rose by {100 * rise:.2g} % in a tick"
    assert damped > 0 or tilt_rad == 0.0, "no damped posture direction: the test proves nothing here"
