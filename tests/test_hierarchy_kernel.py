"""The compiled level loop (control_core/_hierarchy.cpp) against its numpy reference (control_core.reference).

The controller's own tests (test_controller_exact, test_controller_levels) check the
loop's properties through WholeBodyController; these pin the kernel itself: the same
torque columns, ranks and projector as control_core.linalg.psd_pinv's rule on random,
rank-deficient stacks, the stacking of the levels' rows (J* = J G, J v and the biases),
the yielding rows, the self-motion level, a torque space of another size (the dynamic-size
instantiation), and bad arguments refused by name, the same way by both.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

from control_core import reference
from control_core._hierarchy import Hierarchy
from control_core.errors import ConfigError, ShapeError
from control_core.linalg import PHI_ENTER, RANK_RTOL
from control_core.posture import PostureGains, self_motion_acceleration

N, NV = 12, 19
BOTH = pytest.mark.parametrize("kind", [Hierarchy, reference.Hierarchy], ids=["compiled", "numpy"])


class Levels(NamedTuple):
    """What the controller hands the kernel: per level J_k (dim_k, NV) and Jdot_k v (dim_k,); G, v, phi*
    and the three columns' bias accelerations (n, 3)."""

    jacobians: list
    drifts: list
    unbar: np.ndarray
    v: np.ndarray
    phi: np.ndarray
    columns: np.ndarray


def loop(kind, stack, levels, h=None):
    """levels: (dim, threshold, a_ref, yields) per level, through a new `kind` (or h): cols, ranks, projectors, xdot."""
    n = len(stack.phi)
    h = kind(n, RANK_RTOL, PHI_ENTER) if h is None else h
    xdot = np.empty(sum(len(d) for d in stack.drifts))
    h.start(*stack, xdot)
    a_ref = np.concatenate([a for _, _, a, _ in levels])
    projs = [np.empty((dim, dim)) for dim, _, _, _ in levels]
    cols = np.empty((n, 3))
    ranks = h.solve([(dim, t, yields) for dim, t, _, yields in levels], a_ref, cols, None, projs)
    return cols, list(ranks), projs, xdot


def assert_same(compiled, ref):
    cols, ranks, projs, xdot = compiled
    ref_cols, ref_ranks, ref_projs, ref_xdot = ref
    np.testing.assert_allclose(xdot, ref_xdot, rtol=1e-12, atol=1e-12)
    assert ranks == ref_ranks
    np.testing.assert_allclose(cols, ref_cols, rtol=1e-9, atol=1e-9 * np.abs(ref_cols).max())
    for proj, expected in zip(projs, ref_projs, strict=True):
        np.testing.assert_allclose(proj, expected, atol=1e-9)


def random_stack(rng, dims, duplicate_rows=(), n=N) -> Levels:
    """Random levels and a random SPD phi; rows in duplicate_rows repeat a higher level's row (rank loss)."""
    a = rng.normal(size=(n, n))
    phi = a @ a.T + 0.1 * np.eye(n)
    jac = rng.normal(size=(sum(dims), NV))
    for target, source in duplicate_rows:
        jac[target] = jac[source]
    splits = np.cumsum(dims)[:-1]
    drifts = np.split(rng.normal(size=sum(dims)), splits)
    return Levels(
        np.split(jac, splits), drifts, rng.normal(size=(NV, n)), rng.normal(size=NV), phi, rng.normal(size=(n, 3))
    )


@pytest.mark.parametrize("seed", range(6))
def test_kernel_matches_the_reference(seed):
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
    compiled = loop(Hierarchy, stack, levels)
    assert_same(compiled, loop(reference.Hierarchy, stack, levels))
    assert compiled[1][:3] == [2, 3, 0]  # the repeated row left its level no room


@pytest.mark.parametrize("n", [7, 16])
def test_other_torque_spaces_run_the_dynamic_size_loop(n):
    rng = np.random.default_rng(n)
    stack = random_stack(rng, [2, 3, 1, n - 2], n=n)
    levels = [
        (2, 0.0, rng.normal(size=2), False),
        (3, 0.05, rng.normal(size=3), np.array([True, False, True])),
        (1, 0.0, rng.normal(size=1), False),
        (n - 2, 0.01, rng.normal(size=n - 2), False),
    ]
    assert_same(loop(Hierarchy, stack, levels), loop(reference.Hierarchy, stack, levels))


@pytest.mark.parametrize("n", [12, 7])
def test_the_levels_shares_sum_to_the_law_beyond_the_hold_and_each_moves_no_strict_level_above_it(n):
    """level_cols_out: level k's share carries its reference through the levels below; the shares add up to
    the law's torque less the hold, compiled and numpy alike, and a share leaves every strict level above its
    own at zero acceleration (J*_j phi* share_k = 0 for j < k) and gives its own level its reference."""
    rng = np.random.default_rng(n)
    dims = [2, 3, 1, n - 6]
    stack = random_stack(rng, dims, n=n)
    stack.columns[:, 1] = stack.columns[:, 0]  # the law and the hold share their bias (the controller's columns)
    yields = np.array([True, False, True])
    refs = [rng.normal(size=d) for d in dims]
    levels = [(d, 0.0, a, yields if k == 1 else False) for k, (d, a) in enumerate(zip(dims, refs, strict=True))]
    shares = {}
    for kind in (Hierarchy, reference.Hierarchy):
        h = kind(n, RANK_RTOL, PHI_ENTER)
        xdot = np.empty(sum(dims))
        h.start(*stack, xdot)
        cols, out = np.empty((n, 3)), np.empty((n, len(dims)))
        h.solve([(d, t, y) for d, t, _, y in levels], np.concatenate(refs), cols, None, None, out)
        np.testing.assert_allclose(out.sum(axis=1), cols[:, 0] - cols[:, 1], atol=1e-9 * np.abs(cols).max())
        shares[kind] = out
    np.testing.assert_allclose(shares[Hierarchy], shares[reference.Hierarchy], atol=1e-9)
    j_star = np.concatenate(stack.jacobians) @ stack.unbar @ stack.phi
    rows = np.cumsum([0, *dims])
    for k in range(len(dims)):
        acc = j_star @ shares[Hierarchy][:, k]
        np.testing.assert_allclose(acc[rows[0] : rows[k]], 0.0, atol=1e-8)  # the strict levels above
        own = acc[rows[k] : rows[k + 1]]
        if k != 1:  # the yielding level's own rows are not all exact
            np.testing.assert_allclose(own, refs[k], atol=1e-8)


@BOTH
def test_shares_for_more_levels_than_the_kernel_gives_apart_are_refused(kind):
    rng = np.random.default_rng(1)
    dims = [1] * 9
    stack = random_stack(rng, dims)
    h = kind(N, RANK_RTOL, PHI_ENTER)
    h.start(*stack, np.empty(9))
    with pytest.raises(ConfigError, match="level_cols_out"):
        h.solve([(1, 0.0, False)] * 9, np.zeros(9), np.empty((N, 3)), None, None, np.empty((N, 9)))


def test_a_yielding_level_takes_the_external_free_column():
    rng = np.random.default_rng(7)
    stack = random_stack(rng, [2, 3])
    a_ref = rng.normal(size=3)
    for yields in (True, np.array([False, True, True])):
        levels = [(2, 0.0, np.zeros(2), False), (3, 0.0, a_ref, yields)]
        assert_same(loop(Hierarchy, stack, levels), loop(reference.Hierarchy, stack, levels))


@BOTH
def test_a_row_yielding_a_fraction_blends_the_strict_and_the_yielding_solve(kind):
    """yields as fractions y in [0, 1]: the torque columns are affine in one row's y, so y = 0.3 gives 0.7 of the
    strict solve and 0.3 of the yielding one; the shares still sum to the law beyond the hold; y = 0 and 1 are
    the bool rows exactly; a fraction outside [0, 1] is refused naming the row."""
    rng = np.random.default_rng(11)
    dims = [2, 3, 7]
    stack = random_stack(rng, dims)
    stack.columns[:, 1] = stack.columns[:, 0]  # the law and the hold share their bias (the controller's columns)
    refs = [rng.normal(size=d) for d in dims]

    def solve(y):
        levels = [(d, 0.0, a, y if k == 1 else False) for k, (d, a) in enumerate(zip(dims, refs, strict=True))]
        h = kind(N, RANK_RTOL, PHI_ENTER)
        h.start(*stack, np.empty(sum(dims)))
        cols, shares = np.empty((N, 3)), np.empty((N, len(dims)))
        h.solve([(d, t, yl) for d, t, _, yl in levels], np.concatenate(refs), cols, None, None, shares)
        return cols, shares

    strict, yielding = (np.array([True, False, False]), np.array([True, False, True]))
    cols_0, _ = solve(strict)
    cols_1, _ = solve(yielding)
    assert np.array_equal(solve(strict.astype(float))[0], cols_0)
    assert np.array_equal(solve(yielding.astype(float))[0], cols_1)
    cols_y, shares_y = solve(np.array([1.0, 0.0, 0.3]))
    scale = np.abs(cols_0).max()
    np.testing.assert_allclose(cols_y, 0.7 * cols_0 + 0.3 * cols_1, atol=1e-9 * scale)
    np.testing.assert_allclose(shares_y.sum(axis=1), cols_y[:, 0] - cols_y[:, 1], atol=1e-9 * scale)
    h = kind(N, RANK_RTOL, PHI_ENTER)
    h.start(*stack, np.empty(sum(dims)))
    for bad in (1.5, -0.1, np.nan):
        levels = [(2, 0.0, False), (3, 0.0, np.array([0.0, bad, 0.0])), (7, 0.0, False)]
        with pytest.raises(ConfigError, match=r"levels\[1\] yields\[1\] = .*: expected a fraction in \[0, 1\]"):
            h.solve(levels, np.zeros(12), np.empty((N, 3)), None, None)


@BOTH
def test_a_non_finite_level_gives_nan_not_a_crash(kind):
    rng = np.random.default_rng(3)
    stack = random_stack(rng, [2, 3])
    stack.jacobians[1][1, 4] = np.nan
    cols = loop(kind, stack, [(2, 0.0, np.zeros(2), False), (3, 0.0, np.zeros(3), False)])[0]
    assert np.isnan(cols).any()  # the controller's guard turns this into holding the last torque


@BOTH
def test_bad_arguments_are_refused_by_name(kind):
    rng = np.random.default_rng(0)
    stack = random_stack(rng, [2, 3])
    xdot = np.empty(5)
    h = kind(N, RANK_RTOL, PHI_ENTER)
    with pytest.raises(ConfigError, match=r"n_act = 17: expected 1\.\.16"):
        kind(17, RANK_RTOL, PHI_ENTER)
    with pytest.raises(ConfigError, match=r"rank_rtol = 2.0: expected a number in \[0, 1\)"):
        kind(N, 2.0, PHI_ENTER)
    with pytest.raises(ConfigError, match=r"phi_enter = 0.5: expected a number in \[1, 1000\)"):
        kind(N, RANK_RTOL, 0.5)
    cols, a_ref = np.empty((N, 3)), np.zeros(5)
    with pytest.raises(RuntimeError, match="before start"):
        h.solve([(2, 0.0, False), (3, 0.0, False)], a_ref, cols, None, None)
    for bad, match in (
        (stack._replace(jacobians=[stack.jacobians[0][:, :5], stack.jacobians[1]]), r"jacobians\[0\]"),
        (stack._replace(drifts=[stack.drifts[0], stack.drifts[1][:2]]), r"drifts\[1\]"),
        (stack._replace(unbar=stack.unbar[:, :11]), "unbar"),
        (stack._replace(v=stack.v[:5]), "v"),
        (stack._replace(phi=stack.phi[:, :11]), "phi"),
        (stack._replace(columns=stack.columns[:4]), "bias_columns"),
    ):
        with pytest.raises(ShapeError, match=match):
            h.start(*bad, xdot)
    with pytest.raises(ConfigError, match=r"drifts = '1 arrays': expected one per jacobian \(2\)"):
        h.start(*stack._replace(drifts=stack.drifts[:1]), xdot)
    with pytest.raises(ShapeError, match="xdot_out"):
        h.start(*stack, np.empty(4))
    h.start(*stack, xdot)
    good = [(2, 0.0, False), (3, 0.0, False)]
    for levels, error, match in (
        ([(6, 0.0, False)], ConfigError, r"levels\[0\] dim = 6: expected 1..12 rows at row 0 of the 5"),
        ([(2, 0.0, False), (2, 0.0, False)], ConfigError, "levels = '4 rows': expected the 5 stacked rows"),
        ([(2, 0.0, False), (3, 0.0, np.array([1, 0, 1]))], ShapeError, r"levels\[1\] yields"),
        ([(2, 0.0, False), (3, 0.0, np.array([True, False]))], ShapeError, r"levels\[1\] yields"),
        ([(2, 0.0)], ShapeError, r"levels\[0\]: a \(dim, threshold, yields\) tuple"),
    ):
        with pytest.raises(error, match=match):
            h.solve(levels, a_ref, cols, None, None)
    with pytest.raises(ShapeError, match="a_ref"):
        h.solve(good, np.zeros(4), cols, None, None)
    with pytest.raises(ShapeError, match="cols_out"):
        h.solve(good, a_ref, np.empty((N, 2)), None, None)
    with pytest.raises(ConfigError, match="self_motion level = 2"):
        h.solve(good, a_ref, cols, (2, np.zeros(3), 1.0, 1.0, 1.0, 1e-3), None)
    with pytest.raises(ConfigError, match=r"self_motion kv, dt = \(0.0, 0.001\)"):
        h.solve(good, a_ref, cols, (1, np.zeros(3), 1.0, 0.0, 1.0, 1e-3), None)
    with pytest.raises(ShapeError, match="self_motion error"):
        h.solve(good, a_ref, cols, (1, np.zeros(2), 1.0, 1.0, 1.0, 1e-3), None)
    with pytest.raises(ConfigError, match=r"projectors = 1: expected one per level \(2\)"):
        h.solve(good, a_ref, cols, None, [np.empty((2, 2))])
    with pytest.raises(ShapeError, match=r"projectors\[1\]"):
        h.solve(good, a_ref, cols, None, [np.empty((2, 2)), np.empty((2, 2))])
    assert h.solve(good, a_ref, cols, None, None) == (2, 3)


def test_strided_and_float32_inputs_are_read_by_value_and_outputs_must_be_contiguous():
    rng = np.random.default_rng(9)
    stack = random_stack(rng, [2, 3])
    levels = [(2, 0.0, rng.normal(size=2), False), (3, 0.01, rng.normal(size=3), False)]
    strided = stack._replace(
        jacobians=[np.asfortranarray(j) for j in stack.jacobians], phi=np.asfortranarray(stack.phi)
    )
    float32 = stack._replace(v=stack.v.astype(np.float32))
    assert np.array_equal(loop(Hierarchy, strided, levels)[0], loop(Hierarchy, stack, levels)[0])
    assert np.array_equal(
        loop(Hierarchy, float32, levels)[0], loop(Hierarchy, stack._replace(v=float32.v.astype(float)), levels)[0]
    )
    h = Hierarchy(N, RANK_RTOL, PHI_ENTER)
    h.start(*stack, np.empty(5))
    with pytest.raises(ShapeError, match="cols_out: a writable C-contiguous float64 array of shape"):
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
    h, ref = Hierarchy(N, RANK_RTOL, PHI_ENTER), reference.Hierarchy(N, RANK_RTOL, PHI_ENTER)
    levels = [(2, 0.0, False), (3, 0.0, False), (9, 1e-4, False)]

    def tick(stack):
        xdot = np.empty(14)
        h.start(*stack, xdot)
        a_ref, cols = np.zeros(14), np.empty((N, 3))
        ranks = h.solve(levels, a_ref, cols, (2, error, gains.kp, gains.kv, gains.ke, dt), None)
        plain = loop(
            Hierarchy, stack, [(2, 0.0, np.zeros(2), False), (3, 0.0, np.zeros(3), False), (9, 1e-4, a_ref[5:], False)]
        )
        np.testing.assert_array_equal(cols, plain[0])  # the law's output is the level's reference
        ref_a, ref_cols = np.zeros(14), np.empty((N, 3))
        ref.start(*stack, np.empty(14))
        assert ref.solve(levels, ref_a, ref_cols, (2, error, gains.kp, gains.kv, gains.ke, dt), None) == ranks
        np.testing.assert_allclose(ref_a, a_ref, rtol=1e-6, atol=1e-6 * np.abs(a_ref).max())
        return a_ref[5:], ranks[2], plain[2][2], xdot[5:]

    a1, rank1, proj1, xdot1 = tick(first)
    a2, rank2, proj2, xdot2 = tick(second)
    assert rank1 == rank2 == 7  # 12 torques, 5 rows above
    np.testing.assert_allclose(a1, self_motion_acceleration(proj1, np.zeros((9, 9)), error, xdot1, gains), atol=1e-9)
    expected = self_motion_acceleration(proj2, (proj2 - proj1) / dt, error, xdot2, gains)
    np.testing.assert_allclose(a2, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())
    h.forget()
    ref.forget()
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
    ref = reference.Hierarchy(N, RANK_RTOL, PHI_ENTER)
    loop(None, stack, [(2, 0.0, np.zeros(2), False), (3, 0.0, np.zeros(3), False), (9, 0.0, np.zeros(9), False)], ref)
    metric = ref.metrics[2]
    ratios = np.linalg.eigvalsh(metric) / np.linalg.eigvalsh(metric)[-1]
    r = ratios[-4]  # a middle one of the 7 the levels above leave (12 torques, 5 rows)
    h, ref = Hierarchy(N, RANK_RTOL, PHI_ENTER), reference.Hierarchy(N, RANK_RTOL, PHI_ENTER)
    phi_ranks = []
    # in the band, fresh: out; above the band: in; back in the band: kept; below the threshold: out
    for threshold in (r / 1.5, r / 2.5, r / 1.5, r * 1.5):
        xdot = np.empty(14)
        h.start(*stack, xdot)
        a_ref, cols = np.zeros(14), np.empty((N, 3))
        projs = [np.empty((d, d)) for d in (2, 3, 9)]
        levels = [(2, 0.0, False), (3, 0.0, False), (9, threshold, False)]
        h.solve(levels, a_ref, cols, (2, error, gains.kp, gains.kv, gains.ke, 1e-3), projs)
        ref_a, ref_projs = np.zeros(14), [np.empty((d, d)) for d in (2, 3, 9)]
        ref.start(*stack, np.empty(14))
        ref.solve(levels, ref_a, np.empty((N, 3)), (2, error, gains.kp, gains.kv, gains.ke, 1e-3), ref_projs)
        np.testing.assert_allclose(projs[2], ref_projs[2], atol=1e-9)
        # the first tick and every rank change: no Phi_dot (the same stack: none between the others either)
        np.testing.assert_allclose(
            a_ref[5:], self_motion_acceleration(projs[2], np.zeros((9, 9)), error, xdot[5:], gains), atol=1e-9
        )
        np.testing.assert_allclose(ref_a, a_ref, atol=1e-9)
        phi_ranks.append(round(np.trace(projs[2])))
    in_band_fresh, above, in_band_kept, below = phi_ranks
    assert above == in_band_kept == in_band_fresh + 1
    assert below == in_band_fresh


@pytest.mark.parametrize(("phi_enter", "enters"), [(PHI_ENTER, True), (3.0, False)])
def test_both_kernels_take_a_direction_into_phi_at_their_own_phi_enter(phi_enter, enters):
    """A direction 2.5 times the self-motion level's threshold enters Phi fresh at phi_enter 2, not at 3: the
    numpy reference runs the settings it is built with, as the compiled kernel does."""
    rng = np.random.default_rng(5)
    stack = random_stack(rng, [2, 3, 9])
    probe = reference.Hierarchy(N, RANK_RTOL, PHI_ENTER)
    loop(None, stack, [(2, 0.0, np.zeros(2), False), (3, 0.0, np.zeros(3), False), (9, 0.0, np.zeros(9), False)], probe)
    values = np.linalg.eigvalsh(probe.metrics[2])
    r = values[-4] / values[-1]
    error, gains = rng.normal(size=9), PostureGains(20.0, 9.0, 5.0)
    ranks = {}
    for kind in (Hierarchy, reference.Hierarchy):
        h = kind(N, 1e-6, phi_enter)
        h.start(*stack, np.empty(14))
        projs = [np.empty((d, d)) for d in (2, 3, 9)]
        levels = [(2, 0.0, False), (3, 0.0, False), (9, r / 2.5, False)]
        h.solve(levels, np.zeros(14), np.empty((N, 3)), (2, error, gains.kp, gains.kv, gains.ke, 1e-3), projs)
        ranks[kind] = round(np.trace(projs[2]))
    assert ranks[Hierarchy] == ranks[reference.Hierarchy] == 3 + enters  # the three above r, and the probe's
