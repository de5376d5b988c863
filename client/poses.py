"""Poses as the client takes them: a 4x4 homogeneous matrix, or ``(position, quaternion)`` with the
quaternion as (w, x, y, z). Everything in the robot base frame, metres."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from vilc.protocol import common_pb2, geometry

PoseLike = npt.ArrayLike | tuple[npt.ArrayLike, npt.ArrayLike]


def as_matrix(pose: PoseLike) -> np.ndarray:
    """A 4x4 matrix from a 4x4 array or (position, quaternion); raises ValueError saying what is wrong."""
    if isinstance(pose, tuple) and len(pose) == 2:
        p = np.asarray(pose[0], dtype=float)
        q = np.asarray(pose[1], dtype=float)
        if p.shape != (3,) or q.shape not in ((4,), (3, 3)):
            raise ValueError(f"a pose tuple is (position (3,), quaternion (4,) w-x-y-z); got shapes {p.shape}, {q.shape}")
        if q.shape == (4,) and not abs(float(np.linalg.norm(q)) - 1.0) <= 1e-3:
            raise ValueError(f"quaternion {q.tolist()} is not a unit quaternion (norm {np.linalg.norm(q):.6g}); "
                             "give (w, x, y, z) with norm 1")
        R = q if q.shape == (3, 3) else geometry.quat_to_matrix(q / np.linalg.norm(q))
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = p
        return T
    T = np.asarray(pose, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"a pose is a 4x4 homogeneous matrix or (position, quaternion); got an array of shape {T.shape}")
    return T


def to_proto(pose: PoseLike) -> common_pb2.Pose:
    """The Pose message; a (position, quaternion) tuple is sent as given, so the server checks it."""
    if isinstance(pose, tuple) and len(pose) == 2 and np.shape(pose[1]) == (4,) and np.shape(pose[0]) == (3,):
        return common_pb2.Pose(position=np.asarray(pose[0], float).tolist(), quaternion=np.asarray(pose[1], float).tolist())
    T = as_matrix(pose)
    return common_pb2.Pose(position=T[:3, 3].tolist(), quaternion=geometry.matrix_to_quat(T[:3, :3]).tolist())


def rotation_to_quat(rotation: npt.ArrayLike | None) -> np.ndarray:
    """(w, x, y, z) from None (identity), a quaternion (4,), a rotation vector (3,) [rad] or a matrix (3, 3)."""
    if rotation is None:
        return np.array([1.0, 0.0, 0.0, 0.0])
    r = np.asarray(rotation, dtype=float)
    if r.shape == (4,):
        unit: np.ndarray = r / np.linalg.norm(r)
        return unit
    if r.shape == (3, 3):
        return geometry.matrix_to_quat(r)
    if r.shape == (3,):
        angle = float(np.linalg.norm(r))
        if angle < 1e-12:
            return np.array([1.0, 0.0, 0.0, 0.0])
        return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * r / angle])
    raise ValueError(f"a rotation is a quaternion (4,), a rotation vector (3,) or a matrix (3, 3); got shape {r.shape}")
