"""The compiled level loop (control_core/_hierarchy.cpp) against the same algebra written in numpy.

The controller's own tests (test_controller_exact, test_controller_levels) check the
loop's properties through WholeBodyController; these pin the kernel itself: the same
torque columns, ranks and projector as control_core.linalg.psd_pinv's rule on random,
rank-deficient stacks, the yielding rows, and bad arguments refused by name.
"""

from __future__ import annotations

import numpy as np
import pytest

from control_core._hierarchy import Hierarchy
from control_core.linalg import RANK_RTOL, psd_pinv

N = 12


def numpy_loop(j_star, phi, biases, levels):
    """levels: (dim, threshold, a_ref, yields) per level. Returns cols (N, 3), ranks, projectors."""
    j_phi = j_star @ phi
    sizes = (j_phi * j_star).sum(axis=1)
    cols = np.zeros((N, 3))
    null = None
    ranks, projs = [], []
    row = 0
    for k, (dim, threshold, a_ref, yields) in enumerate(levels):
        sl = slice(row, row + dim)
        row += dim
        jp = j_star[sl] if null is None else j_star[sl] @ null
        metric = jp @ phi @ jp.T
        lam, rank, proj = psd_pinv(metric, threshold, sizes[sl].sum(), with_projector=True)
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
    return cols, ranks, projs


def kernel_loop(j_star, phi, biases, levels):
    h = Hierarchy(N, RANK_RTOL)
    h.start(j_star, phi, biases)
    ranks, projs = [], []
    for k, (dim, threshold, a_ref, yields) in enumerate(levels):
        proj = np.empty((dim, dim))
        ranks.append(h.project(dim, threshold, proj))
        projs.append(proj)
        h.apply(a_ref, yields, k == len(levels) - 1)
    cols = np.empty((N, 3))
    h.columns(cols)
    return cols, ranks, projs


def random_stack(rng, dims, duplicate_rows=()):
    """A random SPD phi and stacked rows; rows in duplicate_rows repeat a higher level's row (rank loss)."""
    a = rng.normal(size=(N, N))
    phi = a @ a.T + 0.1 * np.eye(N)
    j_star = rng.normal(size=(sum(dims), N))
    for target, source in duplicate_rows:
        j_star[target] = j_star[source]
    biases = rng.normal(size=(sum(dims), 3))
    return j_star, phi, biases


@pytest.mark.parametrize("seed", range(6))
def test_kernel_matches_the_numpy_loop(seed):
    rng = np.random.default_rng(seed)
    dims = [2, 3, 1, 9, 3]  # goal mode's levels: 18 rows, more than the 12 torques: the last levels lose rank
    j_star, phi, biases = random_stack(rng, dims, duplicate_rows=[(5, 0)])  # the heading row repeats a COM row
    levels = [
        (2, 0.0, rng.normal(size=2), False),
        (3, 0.05, rng.normal(size=3), False),
        (1, 0.0, rng.normal(size=1), False),
        (9, 0.01, rng.normal(size=9), False),
        (3, 0.0, rng.normal(size=3), np.array([True, True, False])),
    ]
    cols, ranks, projs = kernel_loop(j_star, phi, biases, levels)
    ref_cols, ref_ranks, ref_projs = numpy_loop(j_star, phi, biases, levels)
    assert ranks == ref_ranks
    assert ranks[:3] == [2, 3, 0]  # the repeated row left its level no room
    np.testing.assert_allclose(cols, ref_cols, rtol=1e-9, atol=1e-9 * np.abs(ref_cols).max())
    for proj, ref in zip(projs, ref_projs, strict=True):
        np.testing.assert_allclose(proj, ref, atol=1e-9)


def test_a_yielding_level_takes_the_external_free_column():
    rng = np.random.default_rng(7)
    j_star, phi, biases = random_stack(rng, [2, 3])
    a_ref = rng.normal(size=3)
    for yields in (True, np.array([False, True, True])):
        cols, _, _ = kernel_loop(j_star, phi, biases, [(2, 0.0, np.zeros(2), False), (3, 0.0, a_ref, yields)])
        ref, _, _ = numpy_loop(j_star, phi, biases, [(2, 0.0, np.zeros(2), False), (3, 0.0, a_ref, yields)])
        np.testing.assert_allclose(cols, ref, rtol=1e-9, atol=1e-12)


def test_a_non_finite_level_gives_nan_not_a_crash():
    rng = np.random.default_rng(3)
    j_star, phi, biases = random_stack(rng, [2, 3])
    j_star[3, 4] = np.nan
    cols, _, _ = kernel_loop(j_star, phi, biases, [(2, 0.0, np.zeros(2), False), (3, 0.0, np.zeros(3), False)])
    assert np.isnan(cols).any()  # the controller's guard turns this into holding the last torque


def test_bad_arguments_are_refused_by_name():
    rng = np.random.default_rng(0)
    j_star, phi, biases = random_stack(rng, [2, 3])
    h = Hierarchy(N, RANK_RTOL)
    with pytest.raises(ValueError, match="n_act 13"):
        Hierarchy(13, RANK_RTOL)
    with pytest.raises(ValueError, match=r"rank_rtol 2: must be in \[0, 1\)"):
        Hierarchy(N, 2.0)
    with pytest.raises(TypeError, match="j_star"):
        h.start(j_star.astype(np.float32), phi, biases)
    with pytest.raises(TypeError, match="phi"):
        h.start(j_star, phi[:, :11], biases)
    with pytest.raises(TypeError, match="biases"):
        h.start(j_star, phi, biases[:4])
    with pytest.raises(TypeError, match="j_star"):
        h.start(np.asfortranarray(j_star), phi, biases)
    h.start(j_star, phi, biases)
    with pytest.raises(RuntimeError, match="before project"):
        h.apply(np.zeros(2), False, False)
    with pytest.raises(ValueError, match="level of 6 rows"):
        h.project(6, 0.0, None)
    with pytest.raises(TypeError, match="projector_out"):
        h.project(2, 0.0, np.empty((3, 3)))
    assert h.project(2, 0.0, None) == 2
    with pytest.raises(TypeError, match="a_ref"):
        h.apply(np.zeros(3), False, False)
    with pytest.raises(TypeError, match="yields"):
        h.apply(np.zeros(2), np.array([1, 0]), False)
    with pytest.raises(TypeError, match="out"):
        h.columns(np.empty((12, 2)))
