"""Checks applied once, at the edge, to every number a client sends. Each failure is a
:class:`~vilc.server.errors.Refusal` naming the field (with the element index) and the reason;
written so that NaN cannot slip through (``not (x >= lo)`` rather than ``x < lo``)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from vilc.protocol import geometry
from vilc.server.description import RobotDescription
from vilc.server.errors import Refusal

UNIT_QUATERNION_TOLERANCE = 1e-3


def finite_number(field: str, value: float) -> float:
    v = float(value)
    if not np.isfinite(v):
        raise Refusal(field, f"{v} is not a finite number")
    return v


def positive(field: str, value: float, what: str = "a positive number") -> float:
    v = finite_number(field, value)
    if not v > 0:
        raise Refusal(field, f"{v} is not {what} (> 0)")
    return v


def non_negative(field: str, value: float) -> float:
    v = finite_number(field, value)
    if not v >= 0:
        raise Refusal(field, f"{v} is negative; it must be >= 0")
    return v


def vector(field: str, values: Sequence[float], n: int | tuple[int, ...], *, lower: float | None = None,
           upper: float | None = None) -> np.ndarray:
    """A finite float vector of length ``n`` (or one of the lengths in ``n``), optionally bounded."""
    vals = list(values)
    sizes = (n,) if isinstance(n, int) else n
    if len(vals) not in sizes:
        want = " or ".join(str(s) for s in sizes)
        raise Refusal(field, f"has {len(vals)} values; expected {want}")
    if len(vals) <= 64:  # stream messages: plain Python is several times faster than numpy here
        for i, x in enumerate(vals):
            x = float(x)
            if not math.isfinite(x):
                raise Refusal(f"{field}[{i}]", f"{x} is not a finite number")
            if lower is not None and not x >= lower:
                raise Refusal(f"{field}[{i}]", f"{x} is below the minimum {lower}")
            if upper is not None and not x <= upper:
                raise Refusal(f"{field}[{i}]", f"{x} is above the maximum {upper}")
        return np.array(vals, dtype=float)
    a = np.asarray(vals, dtype=float)
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise Refusal(f"{field}[{bad[0]}]", f"{a[bad[0]]} is not a finite number")
    if lower is not None:
        bad = np.flatnonzero(~(a >= lower))
        if bad.size:
            raise Refusal(f"{field}[{bad[0]}]", f"{a[bad[0]]} is below the minimum {lower}")
    if upper is not None:
        bad = np.flatnonzero(~(a <= upper))
        if bad.size:
            raise Refusal(f"{field}[{bad[0]}]", f"{a[bad[0]]} is above the maximum {upper}")
    return a


def quaternion(field: str, values: Sequence[float]) -> np.ndarray:
    """A unit quaternion (w, x, y, z); refused unless its norm is 1 within 1e-3; returned normalised."""
    q = vector(field, values, 4)
    norm = math.sqrt(float(q @ q))
    if not abs(norm - 1.0) <= UNIT_QUATERNION_TOLERANCE:
        raise Refusal(field, f"is not a unit quaternion (norm {norm:.6g}); send (w, x, y, z) with norm 1")
    return q / norm


def pose(field: str, msg) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and rotation matrix (3, 3) of a ``Pose`` message."""
    if not len(msg.position) and not len(msg.quaternion):
        raise Refusal(field, "is missing (a pose needs position (3) and quaternion (4))")
    p = vector(f"{field}.position", msg.position, 3)
    q = quaternion(f"{field}.quaternion", msg.quaternion)
    return p, geometry.quat_to_matrix(q)


def matrix6(field: str, values: Sequence[float]) -> tuple[np.ndarray, bool]:
    """A 6x6 impedance matrix from 6 (diagonal) or 36 (row-major, symmetric positive semi-definite)
    values, each >= 0 on the diagonal. Returns (matrix, is_diagonal)."""
    a = vector(field, values, (6, 36))
    if a.size == 6:
        bad = np.flatnonzero(~(a >= 0))
        if bad.size:
            raise Refusal(f"{field}[{bad[0]}]", f"{a[bad[0]]} is negative; impedance values must be >= 0")
        return np.diag(a), True
    m = a.reshape(6, 6)
    scale = max(1.0, float(np.abs(m).max()))
    if not np.allclose(m, m.T, rtol=0.0, atol=1e-9 * scale):
        i, j = np.unravel_index(np.argmax(np.abs(m - m.T)), m.shape)
        raise Refusal(field, f"is not symmetric (element [{i},{j}] = {m[i, j]} but [{j},{i}] = {m[j, i]}); "
                             "send a symmetric positive definite 6x6 matrix, row-major")
    eig = np.linalg.eigvalsh((m + m.T) / 2)
    if not eig[0] >= -1e-9 * scale:
        raise Refusal(field, f"is not positive (semi-)definite: smallest eigenvalue {eig[0]:.6g}")
    return (m + m.T) / 2, bool(np.count_nonzero(m - np.diag(np.diag(m))) == 0)


def joints(field: str, values: Sequence[float], desc: RobotDescription) -> np.ndarray:
    """Joint positions inside the robot's hard limits."""
    q = vector(field, values, desc.dof)
    low = np.flatnonzero(~(q >= desc.q_min))
    high = np.flatnonzero(~(q <= desc.q_max))
    if low.size:
        i = low[0]
        raise Refusal(f"{field}[{i}]", f"{q[i]:.4f} rad is below joint {i + 1}'s limit {desc.q_min[i]:.4f} rad "
                                       f"(range [{desc.q_min[i]:.4f}, {desc.q_max[i]:.4f}])")
    if high.size:
        i = high[0]
        raise Refusal(f"{field}[{i}]", f"{q[i]:.4f} rad is above joint {i + 1}'s limit {desc.q_max[i]:.4f} rad "
                                       f"(range [{desc.q_min[i]:.4f}, {desc.q_max[i]:.4f}])")
    return q


def per_joint(field: str, values: Sequence[float], desc: RobotDescription, default: np.ndarray | float,
              *, lower: float = 0.0, upper: float | None = None) -> np.ndarray:
    """7 values, or 1 value for all joints, or none (the default)."""
    if len(values) == 0:
        return np.broadcast_to(np.asarray(default, dtype=float), (desc.dof,)).copy()
    if len(values) == 1:
        v = vector(field, values, 1, lower=lower, upper=upper)
        return np.full(desc.dof, v[0])
    return vector(field, values, desc.dof, lower=lower, upper=upper)
