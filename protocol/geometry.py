"""What the protocol's poses and model features mean, as numpy — used alike by server and client.

A ``Pose`` is a position [m] and a unit quaternion ``(w, x, y, z)``; ``O_T_EE`` is a 4x4
homogeneous matrix stored column-major (libfranka's order). The learned impedance model's 18
input features (model.proto) are defined here once, so the training code and the server's 1 kHz
controller compute the very same numbers.

Every function takes one sample or a stack of them (leading axes broadcast).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FEATURE_NAMES: tuple[str, ...] = (
    "x", "y", "z", "rx", "ry", "rz",
    "vx", "vy", "vz", "wx", "wy", "wz",
    "fx", "fy", "fz", "mx", "my", "mz",
)


def quat_to_matrix(quat: npt.ArrayLike) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z). Shape (..., 4) → (..., 3, 3)."""
    q = np.asarray(quat, dtype=float)
    if q.shape == (4,):  # one quaternion: plain floats
        w, x, y, z = q.tolist()
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def _matrix_to_quat_one(r: np.ndarray) -> np.ndarray:
    """One matrix, in Python floats (20x faster than the vectorised path for a single pose)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = r.tolist()
    tr = m00 + m11 + m22
    if tr >= m00 and tr >= m11 and tr >= m22:
        s = 2.0 * math.sqrt(max(1.0 + tr, 1e-12))
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 1e-12))
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 >= m22:
        s = 2.0 * math.sqrt(max(1.0 - m00 + m11 - m22, 1e-12))
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(max(1.0 - m00 - m11 + m22, 1e-12))
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    sign = -1.0 if q[0] < 0 else 1.0
    n = sign / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return np.array([q[0] * n, q[1] * n, q[2] * n, q[3] * n])


def matrix_to_quat(rot: npt.ArrayLike) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix. Shape (..., 3, 3) → (..., 4)."""
    r = np.asarray(rot, dtype=float)
    if r.shape == (3, 3):
        return _matrix_to_quat_one(r)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    d21, d02, d10 = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]
    s21, s02, s10 = r[..., 2, 1] + r[..., 1, 2], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 0] + r[..., 0, 1]
    # Shepperd's method: four candidate formulas, each exact; keep the best-conditioned one per sample.
    t = np.stack([m00 + m11 + m22, m00 - m11 - m22, -m00 + m11 - m22, -m00 - m11 + m22], axis=-1)
    s = 2.0 * np.sqrt(np.maximum(1.0 + t, 1e-12))  # s_i = 4 * (the large component of branch i)
    s0, s1, s2, s3 = (s[..., i] for i in range(4))
    cands = np.stack(
        [
            np.stack([0.25 * s0, d21 / s0, d02 / s0, d10 / s0], axis=-1),
            np.stack([d21 / s1, 0.25 * s1, s10 / s1, s02 / s1], axis=-1),
            np.stack([d02 / s2, s10 / s2, 0.25 * s2, s21 / s2], axis=-1),
            np.stack([d10 / s3, s02 / s3, s21 / s3, 0.25 * s3], axis=-1),
        ],
        axis=-2,
    )
    k = np.argmax(t, axis=-1)
    q = np.take_along_axis(cands, k[..., None, None], axis=-2)[..., 0, :]
    q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    unit: np.ndarray = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return unit


def pose_matrix(position: npt.ArrayLike, quat: npt.ArrayLike) -> np.ndarray:
    """4x4 homogeneous transform. Shapes (..., 3), (..., 4) → (..., 4, 4)."""
    p = np.asarray(position, dtype=float)
    rot = quat_to_matrix(quat)
    out = np.zeros(rot.shape[:-2] + (4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = p
    out[..., 3, 3] = 1.0
    return out


def from_column_major(flat: npt.ArrayLike) -> np.ndarray:
    """libfranka's column-major 16-vector (O_T_EE) as a 4x4 matrix. Shape (..., 16) → (..., 4, 4)."""
    a = np.asarray(flat, dtype=float)
    return np.swapaxes(a.reshape(a.shape[:-1] + (4, 4)), -1, -2)


def to_column_major(mat: npt.ArrayLike) -> np.ndarray:
    """A 4x4 matrix as libfranka's column-major 16-vector. Shape (..., 4, 4) → (..., 16)."""
    m = np.asarray(mat, dtype=float)
    return np.swapaxes(m, -1, -2).reshape(m.shape[:-2] + (16,))


def rotation_log(rot: npt.ArrayLike) -> np.ndarray:
    """Rotation vector (axis * angle, angle in [0, pi]) of a rotation matrix. (..., 3, 3) → (..., 3)."""
    return quat_log(matrix_to_quat(rot))


def rotation_log_one(rot: np.ndarray) -> np.ndarray:
    """:func:`rotation_log` of one matrix, in Python floats (for a 1 kHz loop). (3, 3) → (3,)."""
    w, x, y, z = _matrix_to_quat_one(rot).tolist()
    s = math.sqrt(x * x + y * y + z * z)
    scale = 2.0 * math.atan2(s, w) / s if s > 1e-12 else 2.0
    return np.array([x * scale, y * scale, z * scale])


def quat_log(quat: npt.ArrayLike) -> np.ndarray:
    """Rotation vector of a unit quaternion, taking the short way. (..., 4) → (..., 3)."""
    q = np.asarray(quat, dtype=float)
    q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    # angle / s → 2 as s → 0 (first-order series)
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0)
    out: np.ndarray = v * scale[..., None]
    return out


def impedance_features(
    O_T_EE: npt.ArrayLike, O_dP_EE: npt.ArrayLike, O_F_ext_hat_K: npt.ArrayLike, R_ref: npt.ArrayLike
) -> np.ndarray:
    """The learned model's 18 inputs (model.proto): position, log(R_ref^T R), twist, external wrench.

    O_T_EE: (..., 4, 4) pose matrices; O_dP_EE: (..., 6); O_F_ext_hat_K: (..., 6); R_ref: (3, 3).
    Returns (..., 18).
    """
    T = np.asarray(O_T_EE, dtype=float)
    rel = np.einsum("ji,...jk->...ik", np.asarray(R_ref, dtype=float), T[..., :3, :3])
    return np.concatenate(
        [T[..., :3, 3], rotation_log(rel), np.asarray(O_dP_EE, dtype=float), np.asarray(O_F_ext_hat_K, dtype=float)],
        axis=-1,
    )
