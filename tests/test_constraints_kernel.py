"""The compiled reduction (control_core/_constraints.cpp): what the controller's tests do not reach.

test_controller_exact checks the reduced dynamics against the paper's projections through
ConstrainedDynamics; these pin the kernel's guard (a reduced mass that is not positive
definite gives NaN, never a wrong inverse), its read-only outputs and bad arguments refused by name.
"""

from __future__ import annotations

import numpy as np
import pytest

from control_core._constraints import Reduction, residual_force
from control_core.kernel_views import kernel_views as views

NV, N = 5, 3


def test_the_inverse_is_the_free_blocks_and_braked_rows_are_zero():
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


def test_a_mass_that_is_not_positive_definite_gives_nan():
    r = Reduction(NV, N)
    r.update(-np.eye(NV), np.zeros(NV), np.ones((NV, N)), np.ones(N))
    assert np.isnan(views(r)["phi"]).all()
    nan_mass = np.eye(NV)
    nan_mass[0, 0] = np.nan
    r.update(nan_mass, np.zeros(NV), np.eye(NV, N), np.ones(N))
    assert np.isnan(views(r)["phi"]).all()


def test_the_residual_read_as_a_point_force():
    """F = (J phi J^T)^-1 J phi r with r = M (qdot - qdot_before) / dt + b - tau; False (out kept) when singular."""
    rng = np.random.default_rng(1)
    a = rng.normal(size=(6, 6))
    mass, phi = a @ a.T + np.eye(6), np.linalg.inv(a @ a.T + np.eye(6))
    bias, jac, qdot, before, tau = (rng.normal(size=shape) for shape in (6, (3, 6), 6, 6, 6))
    out = np.zeros(3)
    assert residual_force(mass, bias, jac, phi, qdot, before, 1e-3, tau, out)
    residual = mass @ (qdot - before) / 1e-3 + bias - tau
    assert np.allclose(out, np.linalg.solve(jac @ phi @ jac.T, jac @ phi @ residual), rtol=1e-10)
    kept = out.copy()
    assert not residual_force(mass, bias, np.zeros((3, 6)), phi, qdot, before, 1e-3, tau, out)
    assert np.array_equal(out, kept)
    with pytest.raises(ValueError, match="dt 0: must be > 0 s"):
        residual_force(mass, bias, jac, phi, qdot, before, 0.0, tau, out)
    with pytest.raises(TypeError, match="qdot_before"):
        residual_force(mass, bias, jac, phi, qdot, before[:5], 1e-3, tau, out)


def test_bad_arguments_are_refused_by_name():
    with pytest.raises(ValueError, match="nv 3, n 4"):
        Reduction(3, 4)
    r = Reduction(NV, N)
    with pytest.raises(TypeError, match=r"unbar: a float64 array of shape \(5, 3\)"):
        r.update(np.eye(NV), np.zeros(NV), np.zeros((NV, N + 1)), np.ones(N))
    with pytest.raises(TypeError, match="force"):
        r.set_external(np.zeros(NV + 1))
    with pytest.raises(TypeError, match="normal_act"):
        r.normal_forces(np.zeros((3, NV)), np.zeros((2, N)), np.zeros(N), np.zeros(3))
    with pytest.raises(TypeError, match=r"out: a float64 array of shape \(3, 2\)"):
        r.normal_forces(np.zeros((3, NV)), np.zeros((3, N)), np.zeros((N, 2)), np.zeros(3))
