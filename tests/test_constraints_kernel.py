"""The compiled reduction (control_core/_constraints.cpp) and its numpy reference (control_core.reference):
what the controller's tests do not reach.

test_controller_exact checks the reduced dynamics against the paper's projections through
ConstrainedDynamics; these pin both implementations' guard (a reduced mass that is not positive
definite gives NaN, never a wrong inverse), their read-only outputs, the same results from both,
and bad arguments refused by name.
"""

from __future__ import annotations

import numpy as np
import pytest

from control_core import _constraints, reference
from control_core.errors import ConfigError, ShapeError

NV, N = 5, 3
KINDS = pytest.mark.parametrize(
    ("Reduction", "HandResidual"),
    [(_constraints.Reduction, _constraints.HandResidual), (reference.Reduction, reference.HandResidual)],
    ids=["compiled", "numpy"],
)


def views(kernel):
    return kernel.views


def test_both_give_the_same_terms_and_wheel_loads():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(NV, NV))
    mass, unbar, bias, force = (
        a @ a.T + NV * np.eye(NV),
        rng.normal(size=(NV, N)),
        rng.normal(size=NV),
        rng.normal(size=NV),
    )
    rows, act, tau = rng.normal(size=(3, NV)), rng.normal(size=(3, N)), rng.normal(size=(N, 2))
    results = []
    for kind in (_constraints.Reduction, reference.Reduction):
        r, out = kind(NV, N), np.empty((3, 2))
        r.update(mass, bias, unbar, np.array([1.0, 0.0, 1.0]))
        r.set_external(force)
        r.normal_forces(rows, act, tau, out)
        results.append({**{k: v.copy() for k, v in r.views.items()}, "loads": out})
    for name, value in results[0].items():
        np.testing.assert_allclose(value, results[1][name], rtol=1e-12, atol=1e-12, err_msg=name)


@KINDS
def test_the_inverse_is_the_free_blocks_and_braked_rows_are_zero(Reduction, HandResidual):
    rng = np.random.default_rng(0)
    a = rng.normal(size=(NV, NV))
    mass, unbar, bias = a @ a.T + NV * np.eye(NV), rng.normal(size=(NV, N)), rng.normal(size=NV)
    r = Reduction(NV, N)
    out = views(r)
    r.update(mass, bias, unbar, np.array([0.0, 1.0, 1.0]))
    reduced = unbar.T @ mass @ unbar
    assert np.allclose(out["reduced_mass"], reduced, atol=1e-12)
    assert np.allclose(out["phi"][1:, 1:], np.linalg.inv(reduced[1:, 1:]), atol=1e-12)
    assert not out["phi"][0].any() and not out["phi"][:, 0].any()
    assert np.allclose(out["bias_acceleration"], out["phi"] @ unbar.T @ bias, atol=1e-12)
    with pytest.raises(ValueError, match="read-only"):
        out["phi"][1, 1] = 0.0


@KINDS
def test_a_mass_that_is_not_positive_definite_gives_nan(Reduction, HandResidual):
    r = Reduction(NV, N)
    r.update(-np.eye(NV), np.zeros(NV), np.ones((NV, N)), np.ones(N))
    assert np.isnan(views(r)["phi"]).all()
    nan_mass = np.eye(NV)
    nan_mass[0, 0] = np.nan
    r.update(nan_mass, np.zeros(NV), np.eye(NV, N), np.ones(N))
    assert np.isnan(views(r)["phi"]).all()


@KINDS
def test_the_residual_read_as_a_point_force(Reduction, HandResidual):
    """F = (J* phi J*^T)^-1 J* phi r, r = M_r (qdot - qdot_before) / dt + G^T b - tau, with the last update's
    M_r, G^T b and J* = J G and this one's phi; low-passed, clipped; kept when singular; forgotten on reset."""
    rng = np.random.default_rng(1)
    a = rng.normal(size=(NV, NV))
    mass, bias, unbar = a @ a.T + NV * np.eye(NV), rng.normal(size=NV), rng.normal(size=(NV, N))
    jac, before, qdot, tau = rng.normal(size=(3, NV)), rng.normal(size=N), rng.normal(size=N), rng.normal(size=N)
    r, out, dt = Reduction(NV, N), np.empty(3), 1e-3
    kernel = views(r)
    r.update(mass, bias, unbar, np.ones(N))
    reduced, reduced_bias = kernel["reduced_mass"].copy(), kernel["reduced_bias"].copy()
    h = HandResidual(N, dt, 1.0, 1e9)  # weight 1: the estimate is the reading
    h.update(r, jac, before, np.zeros(N), out)
    assert not out.any(), "no period has ended yet"
    r.update(mass + np.eye(NV), bias, unbar, np.ones(N))  # the next tick: another phi
    h.update(r, jac, qdot, tau, out)
    residual = reduced @ (qdot - before) / dt + reduced_bias - tau
    jstar, phi = jac @ unbar, kernel["phi"]
    expected = np.linalg.solve(jstar @ phi @ jstar.T, jstar @ phi @ residual)
    assert np.allclose(out, expected, rtol=1e-10)
    # Low-passed with weight w and clipped at max_force per axis.
    w, top = 0.25, 0.5 * np.abs(expected).max()
    h = HandResidual(N, dt, w, top)
    for qd in (before, qdot):
        r.update(mass, bias, unbar, np.ones(N))
        h.update(r, jac, qd, tau if qd is qdot else np.zeros(N), out)
    reading = np.linalg.solve(jstar @ kernel["phi"] @ jstar.T, jstar @ kernel["phi"] @ residual)
    assert np.allclose(out, np.clip(w * reading, -top, top), rtol=1e-10)
    # A singular hand metric (a zero Jacobian in the last update) keeps the last estimate.
    h.update(r, np.zeros((3, NV)), qdot, tau, out)
    kept = out.copy()
    h.update(r, jac, qdot, tau, out)  # read with the zero J*
    assert np.array_equal(out, kept)
    h.reset()
    h.update(r, jac, qdot, tau, out)
    assert not out.any(), "reset forgets the estimate and the last period"


@KINDS
def test_the_hand_residual_refuses_bad_arguments_by_name(Reduction, HandResidual):
    with pytest.raises(ConfigError, match=r"dt = 0.0: expected a finite period > 0 s"):
        HandResidual(N, 0.0, 0.5, 100.0)
    with pytest.raises(ConfigError, match=r"weight = 1.5: expected a number in \(0, 1\]"):
        HandResidual(N, 1e-3, 1.5, 100.0)
    with pytest.raises(ConfigError, match="max_force = nan"):
        HandResidual(N, 1e-3, 0.5, float("nan"))
    h, out = HandResidual(N, 1e-3, 0.5, 100.0), np.zeros(3)
    with pytest.raises(ConfigError, match=r"reduction n = 2: expected this observer's n \(3\)"):
        h.update(Reduction(NV, 2), np.zeros((3, NV)), np.zeros(N), np.zeros(N), out)
    with pytest.raises(TypeError, match="Reduction"):
        h.update(object(), np.zeros((3, NV)), np.zeros(N), np.zeros(N), out)
    r = Reduction(NV, N)
    with pytest.raises(ShapeError, match="qdot"):
        h.update(r, np.zeros((3, NV)), np.zeros(N + 1), np.zeros(N), out)
    with pytest.raises(ShapeError, match="jacobian"):
        h.update(r, np.zeros((3, NV + 1)), np.zeros(N), np.zeros(N), out)


@KINDS
def test_bad_arguments_are_refused_by_name(Reduction, HandResidual):
    with pytest.raises(ConfigError, match=r"nv = 3: expected at least n \(4\)"):
        Reduction(3, 4)
    with pytest.raises(ConfigError, match=r"n = 17: expected 1\.\.16"):
        Reduction(20, 17)
    r = Reduction(NV, N)
    with pytest.raises(ShapeError, match=r"unbar: a float64 array of shape \(5, 3\) required, got \(5, 4\)"):
        r.update(np.eye(NV), np.zeros(NV), np.zeros((NV, N + 1)), np.ones(N))
    with pytest.raises(ShapeError, match="force"):
        r.set_external(np.zeros(NV + 1))
    with pytest.raises(ShapeError, match="normal_act"):
        r.normal_forces(np.zeros((3, NV)), np.zeros((2, N)), np.zeros(N), np.zeros(3))
    with pytest.raises(ShapeError, match=r"out: a writable C-contiguous float64 array of shape \(3, 2\)"):
        r.normal_forces(np.zeros((3, NV)), np.zeros((3, N)), np.zeros((N, 2)), np.zeros(3))
