"""Checks applied once, at the edge, to every number a client sends. Each failure is a
:class:`~vilc.server.errors.Refusal` naming the field (with the element index) and the reason;
written so that NaN cannot slip through (``not (x >= lo)`` rather than ``x < lo``)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from vilc.protocol import common_pb2, geometry, limits
from vilc.server.description import RobotDescription
from vilc.server.errors import Refusal

UNIT_QUATERNION_TOLERANCE = 1e-3


def finite_number(field: str, value: float) -> float:
    """``value`` as a float; Refusal(``field``) when it is NaN or infinite."""
    v = float(value)
    if not np.isfinite(v):
        raise Refusal(field, f"{v} is not a finite number")
    return v


def positive(field: str, value: float, what: str = "a positive number") -> float:
    """``value`` as a float > 0; Refusal(``field``) naming ``what`` otherwise."""
    v = finite_number(field, value)
    if not v > 0:
        raise Refusal(field, f"{v} is not {what} (> 0)")
    return v


def non_negative(field: str, value: float) -> float:
    """``value`` as a float >= 0; Refusal(``field``) otherwise."""
    v = finite_number(field, value)
    if not v >= 0:
        raise Refusal(field, f"{v} is negative; it must be >= 0")
    return v


def at_most(field: str, value: float, upper: float, unit: str = "") -> float:
    """A finite number ``<= upper`` (an absurd-value bound from :mod:`vilc.protocol.limits`)."""
    v = finite_number(field, value)
    if not v <= upper:
        raise Refusal(field, f"{v:g}{unit} is above the limit {upper:g}{unit}")
    return v


def in_range(field: str, value: float, lower: float, upper: float, unit: str = "", *, open_lower: bool = False,
             name: str = "") -> float:
    """A finite number in [lower, upper] (or (lower, upper] with ``open_lower``); ``name`` opens the reason."""
    v = finite_number(field, value)
    if not (v > lower if open_lower else v >= lower) or not v <= upper:
        lo = "(" if open_lower else "["
        raise Refusal(field, f"{name + ' ' if name else ''}{v:g}{unit} is outside {lo}{lower:g}, {upper:g}]{unit}")
    return v


def duration(field: str, value: float, *, positive_only: bool = False) -> float:
    """A duration [s]: finite, >= 0 (> 0 with ``positive_only``), at most limits.MAX_DURATION_S."""
    v = positive(field, value, "a positive duration [s]") if positive_only else non_negative(field, value)
    if not v <= limits.MAX_DURATION_S:
        raise Refusal(field, f"{v:g} s is longer than the limit {limits.MAX_DURATION_S:g} s")
    return v


def name(field: str, text: str) -> str:
    """A label or a body/camera/frame name, at most limits.MAX_NAME_CHARS characters."""
    if len(text) > limits.MAX_NAME_CHARS:
        raise Refusal(field, f"has {len(text)} characters; the limit is {limits.MAX_NAME_CHARS}")
    return text


def norm_at_most(field: str, values: np.ndarray, upper: float, unit: str) -> None:
    """Refusal(``field``) when the Euclidean norm of ``values`` is above ``upper`` [``unit``]."""
    n = math.hypot(*values.tolist())  # scaled: no overflow for 1e308
    if not n <= upper:
        raise Refusal(field, f"its norm {n:g} {unit} is above the limit {upper:g} {unit}")


def position(field: str, values: Sequence[float]) -> np.ndarray:
    """A position [m], shape (3,), within limits.MAX_POSITION_M of the base frame's origin."""
    p = vector(field, values, 3)
    norm_at_most(field, p, limits.MAX_POSITION_M, "m from the base frame's origin")
    return p


def wrench(field: str, values: Sequence[float]) -> np.ndarray:
    """A wrench (f, m) [N, Nm], shape (6,), with |f| and |m| within the limits of a simulated push."""
    w = vector(field, values, 6)
    norm_at_most(field, w[:3], limits.MAX_WRENCH_FORCE_N, "N (force)")
    norm_at_most(field, w[3:], limits.MAX_WRENCH_TORQUE_NM, "Nm (torque)")
    return w


def twist(field: str, values: Sequence[float]) -> np.ndarray:
    """A twist (v, w) [m/s, rad/s], shape (6,), within Franka's Cartesian velocity limits."""
    t = vector(field, values, 6)
    norm_at_most(field, t[:3], limits.MAX_LINEAR_VELOCITY, "m/s (linear velocity)")
    norm_at_most(field, t[3:], limits.MAX_ANGULAR_VELOCITY, "rad/s (angular velocity)")
    return t


def vector(field: str, values: Sequence[float], n: int | tuple[int, ...], *, lower: float | None = None,
           upper: float | None = None) -> np.ndarray:
    """A finite float vector of length ``n`` (or one of the lengths in ``n``), optionally bounded."""
    sizes = (n,) if isinstance(n, int) else n
    if len(values) not in sizes:  # before any copy: a hostile 100 000 values took 2 ms of GIL to list
        want = " or ".join(str(s) for s in sizes)
        raise Refusal(field, f"has {len(values)} values; expected {want}")
    vals = list(values)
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
    norm = math.hypot(*q.tolist())
    if not abs(norm - 1.0) <= UNIT_QUATERNION_TOLERANCE:
        raise Refusal(field, f"is not a unit quaternion (norm {norm:.6g}); send (w, x, y, z) with norm 1")
    unit: np.ndarray = q / norm
    return unit


def pose(field: str, msg: common_pb2.Pose) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and rotation matrix (3, 3) of a ``Pose`` message."""
    if not len(msg.position) and not len(msg.quaternion):
        raise Refusal(field, "is missing (a pose needs position (3) and quaternion (4))")
    p = position(f"{field}.position", msg.position)
    q = quaternion(f"{field}.quaternion", msg.quaternion)
    return p, geometry.quat_to_matrix(q)


def matrix6(field: str, values: Sequence[float]) -> tuple[np.ndarray, bool]:
    """A 6x6 impedance matrix from 6 (diagonal) or 36 (row-major, symmetric positive semi-definite)
    values, each >= 0 on the diagonal and within limits.MAX_IMPEDANCE. Returns (matrix, is_diagonal)."""
    a = vector(field, values, (6, 36), lower=-limits.MAX_IMPEDANCE, upper=limits.MAX_IMPEDANCE)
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
        out: np.ndarray = np.broadcast_to(np.asarray(default, dtype=float), (desc.dof,)).copy()
        return out
    if len(values) == 1:
        v = vector(field, values, 1, lower=lower, upper=upper)
        return np.full(desc.dof, v[0])
    return vector(field, values, desc.dof, lower=lower, upper=upper)


def _within_joint_limits(field: str, values: Sequence[float], desc: RobotDescription, limit: np.ndarray,
                         what: str, unit: str) -> np.ndarray:
    x = vector(field, values, desc.dof)
    over = np.flatnonzero(~(np.abs(x) <= limit))
    if over.size:
        i = over[0]
        raise Refusal(f"{field}[{i}]", f"{x[i]:.4f} {unit} is beyond joint {i + 1}'s {what} limit {limit[i]:.4f} {unit}")
    return x


def joint_velocities(field: str, values: Sequence[float], desc: RobotDescription) -> np.ndarray:
    """Joint velocities [rad/s], shape (7,), within each joint's maximum speed."""
    return _within_joint_limits(field, values, desc, desc.dq_max, "velocity", "rad/s")


def joint_torques(field: str, values: Sequence[float], desc: RobotDescription) -> np.ndarray:
    """Joint torques [Nm], shape (7,), within each joint's torque limit."""
    return _within_joint_limits(field, values, desc, desc.tau_max, "torque", "Nm")
