"""How damping follows from stiffness, per axis of a Cartesian impedance.

* ``sqrt`` (the thesis, §4.2): ``d = 2 sqrt(k)`` — critical damping of a unit mass;
* ``ratio``: ``d = 2 zeta sqrt(k lambda)`` with ``lambda`` the axis's apparent mass (the diagonal of
  the operational-space inertia Lambda), so the damping ratio is ``zeta`` whatever the posture;
* ``explicit``: the damping the client gave.

For a full (non-diagonal) stiffness, ``sqrt`` uses the matrix square root ``D = 2 K^(1/2)`` and
``ratio`` applies per diagonal element. Each rule also says which damping ratio and mass per axis
enter Theorem 1's stiffness rise-rate bound (SPEC §2).
"""

from __future__ import annotations

import numpy as np

from vilc.server import kernels
from vilc.server.skills.base import Impedance, TickContext


class DampingRule:
    def __init__(self, kind: str, zeta: float = 1.0, D: np.ndarray | None = None) -> None:
        if kind not in ("sqrt", "ratio", "explicit"):
            raise ValueError(f"unknown damping rule {kind!r}")
        if kind == "explicit" and D is None:
            raise ValueError("the explicit damping rule needs its D, shape (6, 6) [Ns/m, Nms/rad]")
        self.kind = kind
        self.zeta = float(zeta)
        self.D = None if D is None or kind != "explicit" else np.asarray(D, float)  # only the explicit rule reads it
        self._lam = np.ones(6)
        self._sqrt_key: bytes | None = None  # the full stiffness whose square root _sqrt_D holds
        self._sqrt_D = np.zeros((6, 6))
        self._fast = kernels.compiled()
        if self._fast:
            from vilc.server.kernels import impedance as kimp

            self._diagonal_damping, self._sqrt_damping, self._prepare = (kimp.diagonal_damping, kimp.sqrt_damping,
                                                                         kimp.prepare)
            self._kind = {"sqrt": kimp.SQRT, "ratio": kimp.RATIO, "explicit": kimp.EXPLICIT}[kind]
            self._D_explicit = np.eye(6) if self.D is None else np.ascontiguousarray(self.D)
            self._w, self._V, self._B = np.zeros(6), np.zeros((6, 6)), np.zeros((6, 6))

    def prepare(self, ctx: TickContext, imp: Impedance) -> None:
        """Phase 1: explicit damping, and the (zeta, mass) per axis for the rise-rate bound."""
        ctx.model.dynamics()
        if self._fast:
            self._prepare(ctx.model.Lambda, self._kind, self.zeta, imp.K, self._D_explicit, self._lam, imp.D,
                          imp.mass, imp.zeta)
            imp.derive_damping = self.kind != "explicit"
            return
        np.copyto(self._lam, ctx.model.Lambda.diagonal())
        if self.D is not None:  # the explicit rule (the only one with a D)
            imp.derive_damping = False
            imp.D[:] = self.D
            k = np.maximum(imp.K.diagonal(), 1e-9)
            imp.mass[:] = self._lam
            imp.zeta[:] = self.D.diagonal() / (2.0 * np.sqrt(k * self._lam))
        elif self.kind == "ratio":
            imp.derive_damping = True
            imp.mass[:] = self._lam
            imp.zeta[:] = self.zeta
        else:
            imp.derive_damping = True
            imp.mass[:] = 1.0
            imp.zeta[:] = 1.0

    def derive(self, imp: Impedance) -> None:
        """Phase 2: damping from the (bounded) stiffness."""
        if not imp.derive_damping:
            return
        if self._fast and (imp.diagonal or self.kind == "ratio"):
            self._diagonal_damping(imp.K, imp.D, self.kind == "ratio", self.zeta, self._lam)
            return
        if imp.diagonal:
            k = np.maximum(imp.K.diagonal(), 0.0)
            imp.D.fill(0.0)
            if self.kind == "ratio":
                _set_diagonal(imp.D, 2.0 * self.zeta * np.sqrt(k * self._lam))
            else:
                _set_diagonal(imp.D, 2.0 * np.sqrt(k))
            return
        if self.kind == "ratio":
            imp.D[:] = 0.0
            np.fill_diagonal(imp.D, 2.0 * self.zeta * np.sqrt(np.maximum(imp.K.diagonal(), 0.0) * self._lam))
        else:
            # 2 K^(1/2): decomposed once per new stiffness (a stream message), not once per tick
            key = imp.K.tobytes()
            if key != self._sqrt_key and self._fast:
                if np.count_nonzero(np.isfinite(imp.K)) != imp.K.size:  # as numpy's eigh fails (the engine holds)
                    raise np.linalg.LinAlgError("the stiffness is not finite")
                self._sqrt_damping(imp.K, self._sqrt_D, self._w, self._V, self._B)
                self._sqrt_key = key
            elif key != self._sqrt_key:
                w, v = np.linalg.eigh(imp.K)
                np.matmul(v * (2.0 * np.sqrt(np.maximum(w, 0.0))), v.T, out=self._sqrt_D)
                self._sqrt_key = key
            imp.D[:] = self._sqrt_D


def _set_diagonal(M: np.ndarray, values: np.ndarray) -> None:
    """np.fill_diagonal for the tick: through a strided view of a contiguous matrix (a third of the cost)."""
    if M.flags.c_contiguous:
        M.reshape(-1)[:: M.shape[1] + 1] = values
    else:
        np.fill_diagonal(M, values)
