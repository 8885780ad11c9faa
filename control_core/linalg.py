"""Inverses the controller needs, with their thresholds stated once.

- SPD and well conditioned (the mass matrix, Lambda_c, phi* with the base free):
  Cholesky solves.
- Possibly rank-deficient by construction (the posture level after COM and
  hand; any level near a singularity): an eigen-decomposition pseudo-inverse
  of the symmetric PSD matrix that drops directions below RANK_RTOL of the
  largest eigenvalue and damps the rest (Tikhonov, DAMPING^2 relative), so
  the torque stays bounded as a task approaches a singularity.
"""

from __future__ import annotations

import numpy as np

# Eigenvalues below this fraction of the largest are treated as zero (rank drop).
RANK_RTOL = 1e-8
# Relative Tikhonov damping of the kept eigenvalues: inv(s) -> s / (s^2 + (DAMPING s_max)^2).
DAMPING = 1e-6


def spd_inverse(a: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive definite matrix by Cholesky; raises LinAlgError if not SPD."""
    lower = np.linalg.cholesky(a)
    inv_lower = np.linalg.solve(lower, np.eye(a.shape[0]))
    return inv_lower.T @ inv_lower


def psd_pinv(a: np.ndarray) -> tuple[np.ndarray, int]:
    """Damped pseudo-inverse of a symmetric PSD matrix and its numerical rank."""
    s, vecs = np.linalg.eigh(a)
    s_max = max(float(s[-1]), 1e-300)
    keep = s > RANK_RTOL * s_max
    s_inv = np.zeros_like(s)
    s_inv[keep] = s[keep] / (s[keep] ** 2 + (DAMPING * s_max) ** 2)
    return (vecs * s_inv) @ vecs.T, int(keep.sum())


def range_projector(a: np.ndarray) -> np.ndarray:
    """Orthogonal projector onto the range of a symmetric PSD matrix (A A^+ with the same rank cut)."""
    s, vecs = np.linalg.eigh(a)
    keep = s > RANK_RTOL * max(float(s[-1]), 1e-300)
    v = vecs[:, keep]
    return v @ v.T
