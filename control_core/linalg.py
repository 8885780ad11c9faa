"""Inverses the controller needs, with their thresholds stated once.

- SPD and well conditioned (Lambda_c, phi* with the base free; condition ~1e3):
  a Cholesky solve against the identity; symmetry is restored explicitly.
- Possibly rank-deficient or near-singular (every task level: the posture
  after COM and hand by construction, the hand when the arm stretches): an
  eigen-decomposition pseudo-inverse of the symmetric PSD matrix. Directions
  below RANK_RTOL of the largest eigenvalue are dropped (rank); directions
  below `threshold` of it are damped with a damping that grows from zero at
  the threshold (singular-value dependent damped least squares), so the
  inverse is exact away from singularities and bounded, 1 / (2 threshold
  s_max) at most, near them.
At these sizes (2 to 12) a call's overhead is its cost: Eigen's decompositions
through eigenpy (Pinocchio's own binding) cost 3 us for a 12 x 12 Cholesky
solve and 9 us for its eigen-decomposition, numpy.linalg's inv and eigh 8 and
21 us on these machines (numpy's wrappers check types and set error states on
every call).
"""

from __future__ import annotations

import math

import eigenpy
import numpy as np

# Eigenvalues below this fraction of the largest are treated as zero (rank drop).
RANK_RTOL = 1e-8
# The self-motion law's Phi takes a direction in at PHI_ENTER times the damping threshold and keeps it down
# to the threshold (psd_pinv's keep): the hysteresis that stops an eigenvalue at the threshold from switching
# Phi's rank, and the law's V with it, tick by tick.
PHI_ENTER = 2.0


def spd_inverse(a: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive definite, well-conditioned matrix (symmetrised).

    A matrix that is not positive definite (or not finite) gives NaN, which the controller's
    guard turns into holding the last torque; nothing is raised inside the tick."""
    inv = spd_solve(a, _identity(len(a)))
    return (inv + inv.T) * 0.5


def spd_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with a x = b for a symmetric positive definite a (NaN if it is not, like spd_inverse)."""
    llt = eigenpy.LLT(a)
    if llt.info() != eigenpy.ComputationInfo.Success:
        return np.full(b.shape, np.nan)
    return llt.solve(b)


_IDENTITIES: dict[int, np.ndarray] = {}


def _identity(n: int) -> np.ndarray:
    eye = _IDENTITIES.get(n)
    if eye is None:
        eye = _IDENTITIES[n] = np.eye(n)
        eye.setflags(write=False)
    return eye


def psd_pinv(
    a: np.ndarray,
    threshold: float = 0.0,
    scale: float = 0.0,
    with_projector: bool = False,
    keep: int | None = None,
    rank_rtol: float = RANK_RTOL,
    phi_enter: float = PHI_ENTER,
) -> tuple[np.ndarray, int] | tuple[np.ndarray, int, np.ndarray]:
    """Damped pseudo-inverse of a symmetric PSD matrix and its numerical rank (and, with_projector, the
    orthogonal projector onto the directions it inverts exactly: those at or above t s_max).

    inv(s) = s / (s^2 + lam^2), lam^2 = (t s_max)^2 - s^2 below t s_max (t = threshold), else 0.
    a inv(a) is the identity on the projector's range and shrinks the damped directions (by (s / t s_max)^2):
    a law that needs its acceleration reached, the posture's self-motion law, acts in that range only.
    scale: the size the matrix would have unprojected (e.g. a task's metric before
    the higher levels' null space): a level the higher ones leave no room at all
    has only round-off eigenvalues, which must count as zero however they compare
    with each other.
    keep: the self-motion law's Phi instead, given the rank of the last tick's (0 for none): the largest
    directions at or above phi_enter t s_max, and of the last rank as many as are still at or above t s_max.
    rank_rtol: eigenvalues up to rank_rtol max(s_max, scale) count as zero.
    """
    decomposition = eigenpy.SelfAdjointEigenSolver(a)  # reads the lower triangle
    values = decomposition.eigenvalues().tolist()  # at most 12 of them: plain floats beat numpy calls here
    vecs = decomposition.eigenvectors()
    s_max = max(values[-1], 1e-300)
    cut = rank_rtol * max(s_max, scale)
    # s^2 + lam^2 = max(s^2, (t s_max)^2): one maximum instead of the damping term.
    floor = max((threshold * s_max) ** 2, 1e-300)
    rank = exact = entered = 0
    s_inv = [0.0] * len(values)
    for i, x in enumerate(values):
        if x > cut:
            s_inv[i] = x / max(x * x, floor)
            rank += 1
            exact += x * x >= floor
            entered += x * x >= phi_enter * phi_enter * floor
    inverse = (vecs * s_inv) @ vecs.T
    if keep is not None:
        exact = max(entered, min(keep, exact))
    if with_projector:  # from the same decomposition; sorted ascending, the directions it spans are the last
        kept = vecs[:, len(values) - exact :]
        return inverse, rank, kept @ kept.T
    return inverse, rank


def all_finite(*arrays: np.ndarray) -> bool:
    """Whether every entry of these 1-D arrays is finite (a sum that overflows counts as not finite).

    A sum is finite only if every term is; summed as Python floats, 12 entries cost 0.35 us where
    ndarray.sum() costs 1 us, and the 1 kHz path checks several arrays a tick."""
    total = 0.0
    for a in arrays:
        total += sum(a.tolist())
    return math.isfinite(total)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors; np.cross costs ~20 us a call, this ~1 us."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (..., 3) arrays, broadcasting (a (3,) with b (k, 3)); 3x faster than np.cross."""
    return a[..., _NEXT] * b[..., _AFTER] - a[..., _AFTER] * b[..., _NEXT]
