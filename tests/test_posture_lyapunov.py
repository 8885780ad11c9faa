"""Lyapunov property of the posture self-motion law under a time-varying projection."""

from __future__ import annotations

import numpy as np
import pytest

from control_core.errors import ConfigError
from control_core.posture import PostureGains, self_motion_acceleration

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
