"""The drawing maths of ``vilc view``, free of any graphics library: what is drawn where, from one
state (a row of :func:`vilc.protocol.codec.state_columns`, live or from a recording).

Units: metres, newtons; poses 4x4 in the robot base frame O; quaternions (w, x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from vilc.protocol import geometry

#: ellipsoid semi-axis per unit of translational stiffness [m per N/m]: 1000 N/m draws an 8 cm semi-axis
ELLIPSOID_M_PER_N_PER_M = 8e-5
#: the shortest semi-axis drawn [m], so that a zero stiffness (guide mode) stays visible as a disc
ELLIPSOID_MIN_AXIS_M = 0.003
#: arrow length per newton of the estimated external force [m/N]: 10 N draws 10 cm
ARROW_M_PER_N = 0.01


@dataclass(frozen=True)
class Ellipsoid:
    """The translational stiffness ellipsoid: semi-axes ``lengths`` [m] (3,) along the columns of
    ``axes`` (3, 3, a right-handed rotation), the principal directions of K's translational block."""

    eigenvalues: np.ndarray  # [N/m] (3,), ascending
    axes: np.ndarray  # (3, 3) rotation: column i is the direction of eigenvalue i
    lengths: np.ndarray  # [m] (3,)

    @property
    def wxyz(self) -> np.ndarray:
        return geometry.matrix_to_quat(self.axes)


def stiffness_ellipsoid(K: np.ndarray, m_per_n_per_m: float = ELLIPSOID_M_PER_N_PER_M,
                        min_axis_m: float = ELLIPSOID_MIN_AXIS_M) -> Ellipsoid:
    """The ellipsoid of the translational block of a Cartesian stiffness ``K`` (6x6 or 3x3, or 36 / 9
    values row-major) [N/m]: K_t = R diag(λ) Rᵀ, semi-axis i along R[:, i] with length λ_i ·
    ``m_per_n_per_m`` (at least ``min_axis_m``). The field's convention: a stiff direction draws long."""
    K = np.asarray(K, dtype=float)
    if K.size in (36, 9):
        K = K.reshape((6, 6) if K.size == 36 else (3, 3))
    if K.shape not in ((6, 6), (3, 3)):
        raise ValueError(f"K: expected a 6x6 or 3x3 stiffness, got shape {K.shape}")
    Kt = K[:3, :3]
    if not np.all(np.isfinite(Kt)):
        Kt = np.zeros((3, 3))
    lam, R = np.linalg.eigh(0.5 * (Kt + Kt.T))  # symmetric part: K is SPD by construction, round-off aside
    if np.linalg.det(R) < 0:  # a rotation, not a reflection (a quaternion exists)
        R[:, 2] = -R[:, 2]
    lam = np.maximum(lam, 0.0)
    return Ellipsoid(lam, R, np.maximum(lam * m_per_n_per_m, min_axis_m))


def pose(row: dict, name: str = "O_T_EE") -> np.ndarray | None:
    """A 4x4 pose of a state row (column-major 16 values), None when it is NaN (a joint-space skill's
    desired pose)."""
    v = np.asarray(row[name], dtype=float)
    if v.size != 16 or not np.all(np.isfinite(v)):
        return None
    return geometry.from_column_major(v)


def wrench_arrow(row: dict, m_per_n: float = ARROW_M_PER_N) -> np.ndarray:
    """The estimated external force as an arrow (2, 3) [m] from the end effector. ``O_F_ext_hat_K`` has
    libfranka's sign (what the arm exerts), so the force the environment exerts on the arm is its
    negative: the arrow points the way the arm is pushed."""
    T = pose(row)
    start = np.zeros(3) if T is None else T[:3, 3]
    f = -np.asarray(row["O_F_ext_hat_K"], dtype=float)[:3]
    if not np.all(np.isfinite(f)):
        f = np.zeros(3)
    return np.stack([start, start + f * m_per_n])


def tracking_error(row: dict) -> float:
    """|p_d − p| [m] of a Cartesian skill, NaN when the skill has no desired pose."""
    T, Td = pose(row), pose(row, "O_T_EE_d")
    if T is None or Td is None:
        return float("nan")
    return float(np.linalg.norm(Td[:3, 3] - T[:3, 3]))


def translational_stiffness(row: dict) -> np.ndarray:
    """K's diagonal translational entries (k_x, k_y, k_z) [N/m]."""
    return np.asarray(row["K"], dtype=float).reshape(6, 6).diagonal()[:3].copy()


def contact_force(row: dict) -> float:
    """|f_ext| [N] of the estimated external wrench."""
    return float(np.linalg.norm(np.asarray(row["O_F_ext_hat_K"], dtype=float)[:3]))


def row_at(cols: dict[str, np.ndarray], i: int) -> dict:
    """Row ``i`` of state columns, as {name: value}."""
    return {k: v[i] for k, v in cols.items()}


class Plots:
    """Scrolling series for the page: time [s] and contact force [N], k_x, k_y, k_z [N/m], tracking error
    [mm], over the last ``window_s`` seconds, from state rows (whatever their rate)."""

    NAMES = ("force_N", "kx", "ky", "kz", "error_mm")

    def __init__(self, window_s: float = 10.0, capacity: int = 2000) -> None:
        self.window_s = window_s
        self._t = np.full(capacity, np.nan)
        self._v = np.full((capacity, len(self.NAMES)), np.nan)
        self._n = 0

    def clear(self) -> None:
        self._n = 0

    def add(self, row: dict) -> None:
        if self._n == self._t.size:  # drop the oldest half at once (amortised, no ring arithmetic per draw)
            half = self._n // 2
            self._t[:half] = self._t[half:self._n]
            self._v[:half] = self._v[half:self._n]
            self._n = half
        self._t[self._n] = float(row["time"])
        k = translational_stiffness(row)
        self._v[self._n] = (contact_force(row), k[0], k[1], k[2], tracking_error(row) * 1e3)
        self._n += 1

    def add_columns(self, cols: dict[str, np.ndarray], stride: int = 1) -> None:
        for i in range(0, cols["seq"].size, stride):
            self.add(row_at(cols, i))

    def series(self) -> tuple[np.ndarray, np.ndarray]:
        """(t (N,), values (N, 5)) of the window ending at the newest sample; t relative to it [s]."""
        if self._n == 0:
            return np.zeros(2), np.zeros((2, len(self.NAMES)))
        t = self._t[:self._n]
        keep = t >= t[-1] - self.window_s
        tt, vv = t[keep] - t[-1], self._v[:self._n][keep]
        if tt.size < 2:  # uPlot needs two points
            tt, vv = np.array([tt[0] - 1e-3, tt[0]]), np.vstack([vv, vv])
        return tt, np.nan_to_num(vv, nan=0.0)
