"""Stiffness from the variability of demonstrations (Calinon, Sardellitti & Caldwell 2010): where the
demonstrations agree the task is constrained and the arm should be stiff; where they spread it may
be compliant. A baseline that learns a varying stiffness from the demonstrations themselves, beside
imitation (which, on demonstrations executed at a constant 800 N/m, learns that constant) and RL.

The demonstrations are aligned by time (each is recorded for the same duration at the same rate);
``Σ(t)`` is the covariance of their positions across demonstrations at each instant, with a floor
``floor_m²·I`` (the spread of a handful of demonstrations is itself uncertain, and a zero spread is
not an infinite stiffness); the stiffness ``K(t) = V diag(k) Vᵀ`` has the eigenvectors of ``Σ(t)`` and
eigenvalues ``k`` mapped linearly from the precisions ``1/σ²`` (over every instant and axis, lowest
to highest) into ``[k_min, k_max]``. No torch: numpy only.
"""

from __future__ import annotations

import numpy as np


def stiffness_from_variability(positions: np.ndarray, k_min: float, k_max: float, floor_m: float = 2e-3) -> np.ndarray:
    """(N, 3, 3) [N/m] along time from demonstrated positions (D, N, 3) [m], D >= 2 aligned in time."""
    p = np.asarray(positions, float)
    if p.ndim != 3 or p.shape[2] != 3 or p.shape[0] < 2:
        raise ValueError(f"positions of shape {p.shape}: expected (demonstrations >= 2, samples, 3)")
    if not np.isfinite(p).all():
        raise ValueError("positions: not all finite")
    if not 0 <= k_min < k_max:
        raise ValueError(f"k_min {k_min}, k_max {k_max}: need 0 <= k_min < k_max")
    d = p - p.mean(axis=0)
    sigma = np.einsum("dni,dnj->nij", d, d) / (p.shape[0] - 1) + floor_m**2 * np.eye(3)
    var, V = np.linalg.eigh(sigma)  # (N, 3), (N, 3, 3)
    precision = 1.0 / var
    lo, hi = precision.min(), precision.max()
    scale = (precision - lo) / (hi - lo) if hi > lo else np.ones_like(precision)
    k = k_min + (k_max - k_min) * scale
    return np.einsum("nij,nj,nkj->nik", V, k, V)
