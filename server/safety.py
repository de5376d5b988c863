"""The safety layer, applied on every tick whatever the skill.

Impedance (before the controller turns it into torque):

* stiffness and damping bounded per block (translational / rotational; eigenvalues for full
  matrices), each clip counted;
* the rise of a *varying* stiffness limited by Theorem 1's diagonal condition (Kronander 2015,
  SPEC §2): ``dk/dt < 2 alpha sqrt(k)^3 / (sqrt(k) + zeta alpha sqrt(m))``. Stiffness may fall freely.
  The limit acts within a skill; a new skill starts from its own stiffness. For a learned
  impedance the guard also keeps each stiffness above condition 1's floor, ``k >= alpha² m / (4 zeta²)``.

Torque (after the controller), in this order:

* a non-finite command is never sent: the engine replaces the skill by a hold (counted here);
* soft joint-position limits push back inside a margin of each hard limit;
* soft joint-velocity limits add damping beyond a fraction of each joint's maximum;
* each torque is clamped to the joint's limit (87 / 12 Nm), then its rate to 1000 Nm/s.

Every clip increments a counter published in the state message (``SafetyCounters``).
"""

from __future__ import annotations

import numpy as np

from vilc.server import kernels
from vilc.server.config import SafetyConfig
from vilc.server.description import RobotDescription
from vilc.server.skills.base import Impedance

#: order of the counters in :attr:`Safety.counts` (names of ``SafetyCounters`` fields)
COUNTERS = ("torque_clamp", "torque_rate", "joint_position", "joint_velocity", "non_finite",
            "stiffness_bound", "damping_bound", "stiffness_rate", "model_output", "pose_error")
_I = {name: i for i, name in enumerate(COUNTERS)}

#: below this stiffness [N/m, Nm/rad] the rise-rate bound uses this value, so that a stiffness that
#: starts near zero can still rise (Theorem 1 assumes K_P positive definite)
RISE_FLOOR = 10.0

# Written for the 1 kHz tick: ``np.count_nonzero(mask)`` stands for ``mask.any()`` (a C call, where
# ``ndarray.any`` goes through a Python wrapper: a third of the cost), the same answer for any input.
_nz = np.count_nonzero


class BlockClip:
    """Clips the eigenvalues of a symmetric 3x3 block into [lo, hi], memoised on the block's bytes: a
    full stiffness changes only when a stream message arrives, so its two decompositions are made once
    per message, not once per tick (the same numbers either way)."""

    def __init__(self, lo: float, hi: float) -> None:
        self.lo, self.hi = float(lo), float(hi)
        self._key: bytes | None = None
        self._hit = False
        self._clipped = np.zeros((3, 3))
        self._fast = kernels.compiled()
        if self._fast:  # Jacobi rotations in a kernel (vilc.server.kernels.impedance)
            from vilc.server.kernels.impedance import clip_eigenvalues

            self._clip = clip_eigenvalues
            self._w, self._V, self._B = np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3))

    def __call__(self, block: np.ndarray) -> bool:
        """Clip ``block`` in place; True if anything changed."""
        key = block.tobytes()
        if key != self._key and self._fast:
            if _nz(np.isfinite(block)) != block.size:  # numpy's eigh fails on most such (the engine holds)
                raise np.linalg.LinAlgError(f"a stiffness or damping block is not finite: {block.tolist()}")
            self._hit = self._clip(block, self.lo, self.hi, self._clipped, self._w, self._V, self._B)
            self._key = key
        elif key != self._key:
            w, v = np.linalg.eigh(block)
            self._hit = not (np.all(w >= self.lo) and np.all(w <= self.hi))
            if self._hit:
                np.matmul(v * np.clip(w, self.lo, self.hi), v.T, out=self._clipped)
            self._key = key
        if self._hit:
            block[:] = self._clipped
        return self._hit


class Safety:
    def __init__(self, desc: RobotDescription, cfg: SafetyConfig, dt: float) -> None:
        self.desc = desc
        self.cfg = cfg
        self.dt = dt
        self.counts = np.zeros(len(COUNTERS), dtype=np.uint64)
        self.tau_prev = np.zeros(desc.dof)
        self._dtau = cfg.torque_rate_limit * dt
        self.k_lo = np.array([cfg.stiffness_translational[0]] * 3 + [cfg.stiffness_rotational[0]] * 3)
        self.k_hi = np.array([cfg.stiffness_translational[1]] * 3 + [cfg.stiffness_rotational[1]] * 3)
        self.d_lo = np.array([cfg.damping_translational[0]] * 3 + [cfg.damping_rotational[0]] * 3)
        self.d_hi = np.array([cfg.damping_translational[1]] * 3 + [cfg.damping_rotational[1]] * 3)
        self._clip_K = (BlockClip(self.k_lo[0], self.k_hi[0]), BlockClip(self.k_lo[3], self.k_hi[3]))
        self._clip_D = (BlockClip(self.d_lo[0], self.d_hi[0]), BlockClip(self.d_lo[3], self.d_hi[3]))
        self.q_soft_lo = desc.q_min + cfg.joint_position_margin
        self.q_soft_hi = desc.q_max - cfg.joint_position_margin
        self.dq_soft = desc.dq_max * cfg.joint_velocity_fraction
        self.alpha = cfg.stiffness_rate_alpha
        self.K_prev = np.zeros((6, 6))
        self.rise_limited = False  # set per skill by the engine: True for varying stiffness
        self.floor = False  # and the learned-impedance guard's condition-1 floor
        self._has_prev = False
        # Theorem 1's per-axis terms depend only on (zeta, mass): constant for the sqrt rule, so computed
        # once per new value rather than every tick (the same numbers)
        self._axes_key: bytes | None = None
        self._floor = np.zeros(3)
        self._damping_term = np.zeros(6)
        self._tmp = np.zeros(desc.dof)
        self._tmp2 = np.zeros(desc.dof)
        self._fast = kernels.compiled()
        if self._fast:
            from vilc.server.kernels import impedance as kimp
            from vilc.server.kernels import torque as ktorque

            self._kt, self._ki = ktorque, kimp
            # a kernel's result bits → the counters they increment (the floor and the rise both count as rate)
            self._torque_bits = ((ktorque.JOINT_POSITION, _I["joint_position"]),
                                 (ktorque.JOINT_VELOCITY, _I["joint_velocity"]),
                                 (ktorque.TORQUE_CLAMP, _I["torque_clamp"]), (ktorque.TORQUE_RATE, _I["torque_rate"]))
            self._stiffness_bits = ((kimp.BOUND, _I["stiffness_bound"]), (kimp.FLOOR, _I["stiffness_rate"]),
                                    (kimp.RISE, _I["stiffness_rate"]))

    def _count_bits(self, hit: int, bits: tuple[tuple[int, int], ...]) -> None:
        for bit, i in bits:
            if hit & bit:
                self.counts[i] += 1

    def count(self, name: str, n: int = 1) -> None:
        """Add ``n`` to the safety counter ``name`` (reported in every state)."""
        self.counts[_I[name]] += n

    # ------------------------------------------------------------------ impedance
    def new_skill(self, rise_limited: bool, floor: bool = False) -> None:
        """A new skill starts: its stiffness is not rate-limited against the previous skill's.
        ``floor``: also keep each stiffness above Theorem 1's condition 1 (the learned-impedance guard)."""
        self.rise_limited = rise_limited
        self.floor = floor and rise_limited
        self._has_prev = False

    def limit_stiffness(self, imp: Impedance) -> None:
        """Bound the stiffness ``imp.K`` (6, 6) in place: each axis within [k_lo, k_hi] [N/m, Nm/rad] (a full
        matrix's eigenvalues), and its rise per tick within Theorem 1's rate for a rise-limited skill; counted."""
        K = imp.K
        if self._fast:
            if not imp.diagonal and (self._clip_K[0](K[:3, :3]) | self._clip_K[1](K[3:, 3:])):
                self.count("stiffness_bound")
            ki = self._ki
            hit = ki.limit_stiffness(K, imp.diagonal, self.k_lo, self.k_hi, self.floor and self.alpha > 0,
                                     self.rise_limited and self.alpha > 0 and self._has_prev, self.K_prev, imp.zeta,
                                     imp.mass, self.alpha, self.dt, RISE_FLOOR)
            if hit:
                self._count_bits(hit, self._stiffness_bits)
            self._has_prev = True
            return
        if imp.diagonal:
            k = K.diagonal()
            if _nz(k < self.k_lo) or _nz(k > self.k_hi):
                self.count("stiffness_bound")
                np.fill_diagonal(K, np.clip(k, self.k_lo, self.k_hi))
        else:
            hit = self._clip_K[0](K[:3, :3])
            hit |= self._clip_K[1](K[3:, 3:])
            if hit:
                self.count("stiffness_bound")
        if self.floor and self.alpha > 0:
            self._limit_floor(imp)
        if self.rise_limited and self.alpha > 0 and self._has_prev:
            self._limit_rise(imp)
        self.K_prev[:] = K
        self._has_prev = True

    def stiffness_floor(self, zeta: np.ndarray, mass: np.ndarray) -> np.ndarray:
        """Theorem 1's condition 1, alpha K_M <= K_D with d = 2 zeta sqrt(m k): k >= alpha² m / (4 zeta²)."""
        floor: np.ndarray = self.alpha**2 * mass / (4.0 * zeta**2)
        return floor

    def _axis_terms(self, zeta: np.ndarray, mass: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(condition 1's floor (3,), zeta alpha sqrt(m) (6,)) for the impedance's (6,) zeta and mass."""
        key = zeta.tobytes() + mass.tobytes()
        if key != self._axes_key:
            self._floor[:] = self.stiffness_floor(zeta[:3], mass[:3])
            self._damping_term[:] = zeta * self.alpha * np.sqrt(mass)
            self._axes_key = key
        return self._floor, self._damping_term

    def _limit_floor(self, imp: Impedance) -> None:
        """On the translational axes (the learned ones); rotational stiffness is the skill's constant."""
        k = imp.K.diagonal()[:3]
        floor, _ = self._axis_terms(imp.zeta, imp.mass)
        if _nz(k < floor):
            self.count("stiffness_rate")
            for i in range(3):
                imp.K[i, i] = max(imp.K[i, i], floor[i])

    def rise_bound(self, k: np.ndarray, zeta: np.ndarray, mass: np.ndarray) -> np.ndarray:
        """Theorem 1's largest allowed dk/dt per axis [stiffness unit / s]."""
        return self._rise_bound(k, zeta * self.alpha * np.sqrt(mass))

    def _rise_bound(self, k: np.ndarray, damping_term: np.ndarray) -> np.ndarray:
        """:meth:`rise_bound` with its zeta alpha sqrt(m) given."""
        k = np.maximum(k, RISE_FLOOR)
        sk = np.sqrt(k)
        bound: np.ndarray = 2.0 * self.alpha * sk ** 3 / (sk + damping_term)
        return bound

    def _limit_rise(self, imp: Impedance) -> None:
        K = imp.K
        k_prev = self.K_prev.diagonal()
        rise = K.diagonal() - k_prev
        if _nz(rise <= 0.0) == rise.size:  # constant or falling: nothing to limit
            return
        allowed = self._rise_bound(k_prev, self._axis_terms(imp.zeta, imp.mass)[1]) * self.dt
        over = rise > allowed
        if not _nz(over):
            return
        self.count("stiffness_rate")
        if imp.diagonal:
            np.fill_diagonal(K, np.where(over, k_prev + allowed, K.diagonal()))
        else:
            # blend towards the request: K_prev + s (K - K_prev) stays symmetric positive definite
            s = float(np.min(np.where(over, allowed / np.maximum(rise, 1e-12), 1.0)))
            K[:] = self.K_prev + s * (K - self.K_prev)

    def limit_damping(self, imp: Impedance) -> None:
        """Bound the damping ``imp.D`` (6, 6) in place to [d_lo, d_hi] [Ns/m, Nms/rad] per axis; counted."""
        D = imp.D
        if self._fast:
            hit = self._ki.limit_damping_diagonal(D, imp.diagonal, self.d_lo, self.d_hi)
            if hit < 0:
                hit = self._clip_D[0](D[:3, :3]) | self._clip_D[1](D[3:, 3:])
            if hit:
                self.count("damping_bound")
            return
        d = D.diagonal()
        # a diagonal damping (also the ratio rule's for a full stiffness) has its diagonal as eigenvalues
        if imp.diagonal or np.count_nonzero(D) == np.count_nonzero(d):
            if _nz(d < self.d_lo) or _nz(d > self.d_hi):
                self.count("damping_bound")
                np.fill_diagonal(D, np.clip(d, self.d_lo, self.d_hi))
        else:
            hit = self._clip_D[0](D[:3, :3])
            hit |= self._clip_D[1](D[3:, 3:])
            if hit:
                self.count("damping_bound")

    # ------------------------------------------------------------------ torque
    def filter_torque(self, tau: np.ndarray, q: np.ndarray, dq: np.ndarray) -> None:
        """Soft joint limits, torque clamp, torque rate — in place on ``tau`` (finite by now)."""
        cfg = self.cfg
        if self._fast:
            kt = self._kt
            hit = kt.filter_torque(tau, q, dq, self.q_soft_lo, self.q_soft_hi, cfg.joint_position_stiffness,
                                   self.dq_soft, cfg.joint_velocity_damping, self.desc.tau_max, self.tau_prev,
                                   self._dtau)
            if hit:
                self._count_bits(hit, self._torque_bits)
            return
        tmp = self._tmp
        # soft position limits: a spring back into the allowed range
        if _nz(q < self.q_soft_lo) or _nz(q > self.q_soft_hi):
            self.count("joint_position")
            np.subtract(self.q_soft_lo, q, out=tmp)
            np.maximum(tmp, 0.0, out=tmp)  # > 0 only below the soft lower limit
            tau += cfg.joint_position_stiffness * tmp
            np.subtract(self.q_soft_hi, q, out=tmp)
            np.minimum(tmp, 0.0, out=tmp)  # < 0 only above the soft upper limit
            tau += cfg.joint_position_stiffness * tmp
        # soft velocity limits: damping beyond the soft limit
        np.abs(dq, out=tmp)
        if _nz(tmp > self.dq_soft):
            self.count("joint_velocity")
            tmp -= self.dq_soft
            np.maximum(tmp, 0.0, out=tmp)
            tau -= cfg.joint_velocity_damping * np.sign(dq) * tmp
        # torque clamp
        lim = self.desc.tau_max
        np.abs(tau, out=tmp)
        if _nz(tmp > lim):
            self.count("torque_clamp")
            np.clip(tau, -lim, lim, out=tau)
        # torque rate
        np.subtract(tau, self.tau_prev, out=tmp)
        np.abs(tmp, out=self._tmp2)
        if _nz(self._tmp2 > self._dtau):
            self.count("torque_rate")
            np.clip(tmp, -self._dtau, self._dtau, out=tmp)
            np.add(self.tau_prev, tmp, out=tau)
        self.tau_prev[:] = tau

    def reset_torque(self, tau: np.ndarray) -> None:
        """The torque the robot currently holds (at start-up or after a robot error)."""
        self.tau_prev[:] = tau
