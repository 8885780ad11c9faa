"""The compiled level loop (control_core/_hierarchy.cpp) against the same algebra written in numpy.

The controller's own tests (test_controller_exact, test_controller_levels) check the
loop's properties through WholeBodyController; these pin the kernel itself: the same
torque columns, ranks and projector as control_core.linalg.psd_pinv's rule on random,
rank-deficient stacks, the stacking of the levels' rows (J* = J G, J v and the biases),
the yielding rows, the self-motion level, and bad arguments refused by name.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

from control_core._hierarchy import Hierarchy
from control_core.linalg import PHI_ENTER, RANK_RTOL, psd_pinv
from control_core.posture import PostureGains, self_motion_acceleration

N, NV = 12, 19


class Levels(NamedTuple):
    """What the controller hands the kernel: per level J_k (dim_k, NV) and Jdot_k v (dim_k,); G, v, phi*
    and the three columns' bias accelerations (N, 3)."""

    jacobians: list
    drifts: list
    unbar: np.ndarray
    v: np.ndarray
    phi: np.ndarray
    columns: np.ndarray


def numpy_loop(stack, levels, keep=None):
    """levels: (dim, threshold, a_ref, yields) per level; keep: None, or (level, the rank of its last Phi) for
    a self-motion level's Phi. Returns cols (N, 3), ranks, projectors, xdot, and the levels' metrics."""
    jac = np.concatenate(stack.jacobians)
    j_star, phi = jac @ stack.unbar, stack.phi
    biases = j_star @ stack.columns - np.concatenate(stack.drifts)[:, None]
    j_phi = j_star @ phi
    sizes = (j_phi * j_star).sum(axis=1)
    cols = np.zeros((N, 3))
    null = None
    ranks, projs, metrics = [], [], []
    row = 0
    for k, (dim, threshold, a_ref, yields) in enumerate(levels):
        sl = slice(row, row + dim)
        row += dim
        jp = j_star[sl] if null is None else j_star[sl] @ null
        metric = jp @ phi @ jp.T
        last = keep[1] if keep is not None and keep[0] == k else None
        lam, rank, proj = psd_pinv(metric, threshold, sizes[sl].sum(), with_projector=True, keep=last)
        metrics.append(metric)
        rhs = biases[sl] - j_phi[sl] @ cols
        mask = np.broadcast_to(np.asarray(yields), (dim,))
        rhs[mask, 0] = rhs[mask, 2]
        rhs[mask, 1] = rhs[mask, 2]
        rhs[:, 0] += a_ref
        cols += jp.T @ (lam @ rhs)
        if k < len(levels) - 1:
            jbar_j = phi @ jp.T @ lam @ jp
            null = np.eye(N) - jbar_j if null is None else null - jbar_j
        ranks.append(rank)
        projs.append(proj)
    return cols, ranks, projs, jac @ stack.v, metrics


def kernel_loop(stack, levels):
    h = Hierarchy(N, RANK_RTOL, PHI_ENTER)
    xdot = np.empty(sum(len(d) for d in stack.drifts))
    h.start(*stack, xdot)
    a_ref = np.concatenate([a for _, _, a, _ in levels])
    projs = [np.empty((dim, dim)) for dim, _, _, _ in levels]
    cols = np.empty((N, 3))
    ranks = h.solve([(dim, t, yields) for dim, t, _, yields in levels], a_ref, cols, None, projs)
    return cols, list(ranks), projs, xdot


def random_stack(rng, dims, duplicate_rows=()) -> Levels:
    """Random levels and a random SPD phi; rows in duplicate_rows repeat a higher level's row (rank loss)."""
    a = rng.normal(size=(N, N))
    phi = a @ a.T + 0.1 * np.eye(N)
    jac = rng.normal(size=(sum(dims), NV))
    for target, source in duplicate_rows:
        jac[target] = jac[source]
    splits = np.cumsum(dims)[:-1]
    drifts = np.split(rng.normal(size=sum(dims)), splits)
    return Levels(
        np.split(jac, splits), drifts, rng.normal(size=(NV, N)), rng.normal(size=NV), phi, rng.normal(size=(N, 3))
    )


@pytest.mark.parametrize("seed", range(6))
def test_kernel_matches_the_numpy_loop(seed):
    rng = np.random.default_rng(seed)
    dims = [2, 3, 1, 9, 3]  # goal mode's levels: 18 rows, more than the 12 torques: the last levels lose rank
    stack = random_stack(rng, dims, duplicate_rows=[(5, 0)])  # the heading row repeats a COM row
    levels = [
        (2, 0.0, rng.normal(size=2), False),
        (3, 0.05, rng.normal(size=3), False),
        (1, 0.0, rng.normal(size=1), False),
        (9, 0.01, rng.normal(size=9), False),
        (3, 0.0, rng.normal(size=3), np.array([True, True, False])),
    ]
    cols, ranks, projs, xdot = kernel_loop(stack, levels)
    ref_cols, ref_ranks, ref_projs, ref_xdot, _ = numpy_loop(stack, levels)
    np.testing.assert_allclose(xdot, ref_xdot, rtol=1e-12, atol=1e-12)
    assert ranks == ref_ranks
    assert ranks[:3] == [2, 3, 0]  # the repeated row left its level no room
    np.testing.assert_allclose(cols, ref_cols, rtol=1e-9, atol=1e-9 * np.abs(ref_cols).max())
    for proj, ref in zip(projs, ref_projs, strict=True):
        np.testing.assert_allclose(proj, ref, atol=1e-9)


def test_a_yielding_level_takes_the_external_free_column():
    rng = np.random.default_rng(7)
    stack = random_stack(rng, [2, 3])
    a_ref = rng.normal(size=3)
    for yields in (True, np.array([False, True, True])):
        cols = kernel_loop(stack, [(2, 0.0, np.zeros(2), False), (3, 0.0, a_ref, yields)])[0]
        ref = numpy_loop(stack, [(2, 0.0, np.zeros(2), False), (3, 0.0, a_ref, yields)])[0]
        np.testing.assert_allclose(cols, ref, rtol=1e-9, atol=1e-12)


def test_a_non_finite_level_gives_nan_not_a_crash():
    rng = np.random.default_rng(3)
    stack = random_stack(rng, [2, 3])
    stack.jacobians[1][1, 4] = np.nan
    cols = kernel_loop(stack, [(2, 0.0, np.zeros(2), False), (3, 0.0, np.zeros(3), False)])[0]
    assert np.isnan(cols).any()  # the controller's guard turns this into holding the last torque


def test_bad_arguments_are_refused_by_name():
    rng = np.random.default_rng(0)
    stack = random_stack(rng, [2, 3])
    xdot = np.empty(5)
    h = Hierarchy(N, RANK_RTOL, PHI_ENTER)
    with pytest.raises(ValueError, match="n_act 13"):
        Hierarchy(13, RANK_RTOL, PHI_ENTER)
    with pytest.raises(ValueError, match=r"rank_rtol 2: must be in \[0, 1\)"):
        Hierarchy(N, 2.0, PHI_ENTER)
    with pytest.raises(ValueError, match=r"phi_enter 0.5: must be in \[1, 1000\)"):
        Hierarchy(N, RANK_RTOL, 0.5)
    cols, a_ref = np.empty((N, 3)), np.zeros(5)
    with pytest.raises(RuntimeError, match="before start"):
        h.solve([(2, 0.0, False), (3, 0.0, False)], a_ref, cols, None, None)
    for bad, match in (
        (stack._replace(jacobians=[stack.jacobians[0].astype(np.float32), stack.jacobians[1]]), r"jacobians\[0\]"),
        (stack._replace(drifts=[stack.drifts[0], stack.drifts[1][:2]]), r"drifts\[1\]"),
        (stack._replace(unbar=stack.unbar[:, :11]), "unbar"),
        (stack._replace(v=stack.v[:5]), "v"),
        (stack._replace(phi=stack.phi[:, :11]), "phi"),
        (stack._replace(columns=stack.columns[:4]), "bias_columns"),
    ):
        with pytest.raises(TypeError, match=match):
            h.start(*bad, xdot)
    with pytest.raises(ValueError, match="2 jacobians and 1 drifts"):
        h.start(*stack._replace(drifts=stack.drifts[:1]), xdot)
    with pytest.raises(TypeError, match="xdot_out"):
        h.start(*stack, np.empty(4))
    h.start(*stack, xdot)
    good = [(2, 0.0, False), (3, 0.0, False)]
    for levels, error, match in (
        ([(6, 0.0, False)], ValueError, r"levels\[0\]: 6 rows at row 0"),
        ([(2, 0.0, False), (2, 0.0, False)], ValueError, "levels: 4 rows, the stacked rows are 5"),
        ([(2, 0.0, False), (3, 0.0, np.array([1, 0, 1]))], TypeError, r"levels\[1\] yields"),
        ([(2, 0.0, False), (3, 0.0, np.array([True, False]))], TypeError, r"levels\[1\] yields"),
        ([(2, 0.0)], TypeError, "3 arguments"),
    ):
        with pytest.raises(error, match=match):
            h.solve(levels, a_ref, cols, None, None)
    with pytest.raises(TypeError, match="a_ref"):
        h.solve(good, np.zeros(4), cols, None, None)
    with pytest.raises(TypeError, match="cols_out"):
        h.solve(good, a_ref, np.empty((N, 2)), None, None)
    with pytest.raises(ValueError, match="self_motion level 2"):
        h.solve(good, a_ref, cols, (2, np.zeros(3), 1.0, 1.0, 1.0, 1e-3), None)
    with pytest.raises(ValueError, match=r"self_motion kv 0, dt 0\.001"):
        h.solve(good, a_ref, cols, (1, np.zeros(3), 1.0, 0.0, 1.0, 1e-3), None)
    with pytest.raises(TypeError, match="self_motion error"):
        h.solve(good, a_ref, cols, (1, np.zeros(2), 1.0, 1.0, 1.0, 1e-3), None)
    with pytest.raises(ValueError, match="projectors: 1, one per level"):
        h.solve(good, a_ref, cols, None, [np.empty((2, 2))])
    with pytest.raises(TypeError, match=r"projectors\[1\]"):
        h.solve(good, a_ref, cols, None, [np.empty((2, 2)), np.empty((2, 2))])
    assert h.solve(good, a_ref, cols, None, None) == (2, 3)


def test_strided_inputs_are_read_by_value_and_outputs_must_be_contiguous():
    rng = np.random.default_rng(9)
    stack = random_stack(rng, [2, 3])
    levels = [(2, 0.0, rng.normal(size=2), False), (3, 0.01, rng.normal(size=3), False)]
    strided = stack._replace(
        jacobians=[np.asfortranarray(j) for j in stack.jacobians], phi=np.asfortranarray(stack.phi)
    )
    assert np.array_equal(kernel_loop(strided, levels)[0], kernel_loop(stack, levels)[0])
    h = Hierarchy(N, RANK_RTOL, PHI_ENTER)
    h.start(*stack, np.empty(5))
    with pytest.raises(TypeError, match="cols_out: a C-contiguous writable"):
        h.solve([(2, 0.0, False), (3, 0.0, False)], np.zeros(5), np.empty((3, N)).T, None, None)


def test_the_self_motion_level_runs_the_law_on_its_projector():
    """solve's self-motion level: the projector of an ordinary level, Phi_dot by a backward difference
    from the last tick (zero on the first tick, after forget() and across a rank change), the law of
    control_core.posture, written into the level's rows of a_ref."""
    rng = np.random.default_rng(11)
    first = random_stack(rng, [2, 3, 9])
    second = first._replace(jacobians=[j + 1e-3 * rng.normal(size=j.shape) for j in first.jacobians])
    error = rng.normal(size=9)
    gains, dt = PostureGains(20.0, 9.0, 5.0), 1e-3
    h = Hierarchy(N, RANK_RTOL, PHI_ENTER)
    levels = [(2, 0.0, False), (3, 0.0, False), (9, 1e-4, False)]

    def tick(stack):
        xdot = np.empty(14)
        h.start(*stack, xdot)
        a_ref, cols = np.zeros(14), np.empty((N, 3))
        ranks = h.solve(levels, a_ref, cols, (2, error, gains.kp, gains.kv, gains.ke, dt), None)
        plain = kernel_loop(
            stack, [(2, 0.0, np.zeros(2), False), (3, 0.0, np.zeros(3), False), (9, 1e-4, a_ref[5:], False)]
        )
        np.testing.assert_array_equal(cols, plain[0])  # the law's output is the level's reference
        return a_ref[5:], ranks[2], plain[2][2], xdot[5:]

    a1, rank1, proj1, xdot1 = tick(first)
    a2, rank2, proj2, xdot2 = tick(second)
    assert rank1 == rank2 == 7  # 12 torques, 5 rows above
    np.testing.assert_allclose(a1, self_motion_acceleration(proj1, np.zeros((9, 9)), error, xdot1, gains), atol=1e-9)
    expected = self_motion_acceleration(proj2, (proj2 - proj1) / dt, error, xdot2, gains)
    np.testing.assert_allclose(a2, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())
    h.forget()
    forgot, _, _, _ = tick(second)
    np.testing.assert_allclose(
        forgot, self_motion_acceleration(proj2, np.zeros((9, 9)), error, xdot2, gains), atol=1e-9
    )


def test_the_self_motion_levels_phi_leaves_the_damped_directions_out_with_hysteresis():
    """The self-motion level's Phi spans only directions it inverts exactly (a damped one delivers less than
    the law asks): one enters at PHI_ENTER t s_max and, once in, stays down to t s_max (psd_pinv's keep).
    One posture direction is moved through the band by the level's threshold, tick by tick."""
    rng = np.random.default_rng(5)
    stack = random_stack(rng, [2, 3, 9])
    error = rng.normal(size=9)
    gains = PostureGains(20.0, 9.0, 5.0)
    higher = [(2, 0.0, np.zeros(2), False), (3, 0.0, np.zeros(3), False)]
    metric = numpy_loop(stack, [*higher, (9, 0.0, np.zeros(9), False)])[4][2]
    ratios = np.linalg.eigvalsh(metric) / np.linalg.eigvalsh(metric)[-1]
    r = ratios[-4]  # a middle one of the 7 the levels above leave (12 torques, 5 rows)
    h = Hierarchy(N, RANK_RTOL, PHI_ENTER)
    last = 0
    phi_ranks = []
    # in the band, fresh: out; above the band: in; back in the band: kept; below the threshold: out
    for threshold in (r / 1.5, r / 2.5, r / 1.5, r * 1.5):
        xdot = np.empty(14)
        h.start(*stack, xdot)
        a_ref, cols = np.zeros(14), np.empty((N, 3))
        projs = [np.empty((d, d)) for d in (2, 3, 9)]
        levels = [(2, 0.0, False), (3, 0.0, False), (9, threshold, False)]
        h.solve(levels, a_ref, cols, (2, error, gains.kp, gains.kv, gains.ke, 1e-3), projs)
        ref = numpy_loop(stack, [*higher, (9, threshold, a_ref[5:], False)], keep=(2, last))
        np.testing.assert_allclose(projs[2], ref[2][2], atol=1e-9)
        # the first tick and every rank change: no Phi_dot (the same stack: none between the others either)
        np.testing.assert_allclose(
            a_ref[5:], self_motion_acceleration(ref[2][2], np.zeros((9, 9)), error, xdot[5:], gains), atol=1e-9
        )
        last = round(np.trace(projs[2]))
        phi_ranks.append(last)
    in_band_fresh, above, in_band_kept, below = phi_ranks
    assert above == in_band_kept == in_band_fresh + 1
    assert below == in_band_fresh
