"""The safety layer: torque clamp and rate, soft joint limits, impedance bounds, Theorem 1's rise limit."""

from __future__ import annotations

import numpy as np
import pytest

from vilc.server.config import SafetyConfig
from vilc.server.safety import RISE_FLOOR, Safety
from vilc.server.skills.base import Impedance


@pytest.fixture
def safety(panda):
    return Safety(panda, SafetyConfig(), 0.001)


def _count(s, name):
    from vilc.server.safety import COUNTERS

    return int(s.counts[COUNTERS.index(name)])


def test_torque_clamp_then_rate_limit(safety, panda):
    q, dq = panda.home, np.zeros(7)
    tau = np.array([200.0, -200, 0, 0, 50, -50, 0])
    safety.filter_torque(tau, q, dq)
    # from zero, each joint moves at most 1000 Nm/s * 1 ms = 1 Nm per tick
    assert np.allclose(tau, [1, -1, 0, 0, 1, -1, 0])
    assert _count(safety, "torque_clamp") == 1 and _count(safety, "torque_rate") == 1
    for _ in range(200):
        tau = np.array([200.0, -200, 0, 0, 50, -50, 0])
        safety.filter_torque(tau, q, dq)
    assert np.allclose(tau, [87, -87, 0, 0, 12, -12, 0])  # clamped to 87 / 12 Nm


def test_soft_joint_position_limit_pushes_back(safety, panda):
    q = panda.home.copy()
    q[3] = panda.q_max[3] - 0.01  # inside the 0.05 rad soft zone of joint 4's upper limit
    safety.reset_torque(np.zeros(7))
    tau = np.zeros(7)
    for _ in range(10):
        tau = np.zeros(7)
        safety.filter_torque(tau, q, np.zeros(7))
    assert tau[3] < 0 and np.allclose(np.delete(tau, 3), 0)
    assert _count(safety, "joint_position") == 10


def test_soft_velocity_limit_damps(safety, panda):
    dq = np.zeros(7)
    dq[1] = panda.dq_max[1]  # above 90 % of the maximum
    tau = np.zeros(7)
    safety.filter_torque(tau, panda.home, dq)
    assert tau[1] < 0 and _count(safety, "joint_velocity") == 1


def test_stiffness_and_damping_bounds(safety):
    imp = Impedance()
    imp.K[:] = np.diag([5000.0, 100, 100, 500, 10, 10])
    safety.limit_stiffness(imp)
    assert np.allclose(np.diag(imp.K), [3000, 100, 100, 300, 10, 10])
    imp.D[:] = np.diag([1000.0, 10, 10, 100, 1, 1])
    safety.limit_damping(imp)
    assert np.allclose(np.diag(imp.D), [600, 10, 10, 60, 1, 1])
    assert _count(safety, "stiffness_bound") == 1 and _count(safety, "damping_bound") == 1
    # full matrices: eigenvalues of each block clipped, result still symmetric
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    imp.K[:] = 0
    imp.K[:3, :3] = A @ A.T * 4000
    imp.K[3:, 3:] = np.eye(3) * 50
    imp.diagonal = False
    safety.limit_stiffness(imp)
    assert np.linalg.eigvalsh(imp.K[:3, :3]).max() <= 3000 + 1e-6 and np.allclose(imp.K, imp.K.T)


def test_stiffness_rise_follows_theorem_1(safety):
    """A step from 100 to 1500 N/m rises no faster than 2 a sqrt(k)^3 / (sqrt(k) + zeta a sqrt(m)); falls freely."""
    safety.new_skill(rise_limited=True)
    imp = Impedance()
    ks = []
    for i in range(400):
        imp.K[:] = np.diag([100.0 if i == 0 else 1500.0] * 3 + [30.0] * 3)
        imp.zeta[:] = 1.0
        imp.mass[:] = 2.0
        safety.limit_stiffness(imp)
        ks.append(imp.K[0, 0])
    ks = np.array(ks)
    rates = np.diff(ks) / 0.001
    bound = safety.rise_bound(ks[:-1], np.ones_like(ks[:-1]), np.full_like(ks[:-1], 2.0))
    assert np.all(rates <= bound + 1e-6)
    assert ks[1] < 1500 and ks[-1] > ks[1] and _count(safety, "stiffness_rate") > 0
    imp.K[:] = np.diag([50.0] * 3 + [30.0] * 3)
    safety.limit_stiffness(imp)
    assert imp.K[0, 0] == 50.0  # falling is not limited
    # the bound itself, at k = 400, alpha = 20, zeta = 1, m = 2
    k, a = 400.0, 20.0
    assert safety.rise_bound(np.array([k]), np.array([1.0]), np.array([2.0]))[0] == pytest.approx(
        2 * a * np.sqrt(k) ** 3 / (np.sqrt(k) + a * np.sqrt(2.0)))
    assert RISE_FLOOR > 0


def test_new_skill_is_not_rate_limited_against_the_previous(safety):
    imp = Impedance()
    imp.K[:] = np.diag([10.0] * 6)
    safety.new_skill(rise_limited=True)
    safety.limit_stiffness(imp)
    safety.new_skill(rise_limited=True)
    imp.K[:] = np.diag([800.0] * 3 + [30.0] * 3)
    safety.limit_stiffness(imp)
    assert imp.K[0, 0] == 800.0


def _full(rng, diag):
    A = rng.normal(size=(6, 6)) * 30.0
    K = np.diag(diag) + A @ A.T
    K[:3, 3:] = K[3:, :3] = 0.0
    return K


def test_full_stiffness_and_damping_bounds_are_memoised_per_value(panda, rng):
    """A full stiffness is decomposed once per new value: a sequence that repeats and changes values in
    the same arrays gives, every tick, what a fresh safety layer gives, clip counts included."""
    memo = Safety(panda, SafetyConfig(), 0.001)
    hi = memo.k_hi[0]
    values = [_full(rng, [hi + 500.0, 800, 800, 400, 50, 50]), _full(rng, [800.0] * 3 + [50.0] * 3),
              _full(rng, [5.0, 800, 800, 50, 50, 0.0])]
    imp = Impedance(diagonal=False)
    for i in [0, 0, 1, 1, 0, 2, 2, 1]:
        imp.K[:] = values[i]
        imp.D[:] = 2.0 * values[i]
        ref = Impedance(diagonal=False, K=imp.K.copy(), D=imp.D.copy())
        fresh = Safety(panda, SafetyConfig(), 0.001)
        before = memo.counts.copy()
        for s, x in ((memo, imp), (fresh, ref)):
            s.limit_stiffness(x)
            s.limit_damping(x)
        assert np.array_equal(imp.K, ref.K) and np.array_equal(imp.D, ref.D)
        assert np.array_equal(memo.counts - before, fresh.counts)
    assert _count(memo, "stiffness_bound") >= 3 and _count(memo, "damping_bound") >= 3  # clips were exercised


def test_a_diagonal_damping_of_a_full_stiffness_is_clipped_like_its_eigenvalues(panda):
    s = Safety(panda, SafetyConfig(), 0.001)
    imp = Impedance(diagonal=False)
    d = np.array([1e6, 5.0, 40.0, -1.0, 2.0, 1e5])
    np.fill_diagonal(imp.D, d)
    s.limit_damping(imp)
    lo, hi = s.d_lo, s.d_hi
    assert np.array_equal(imp.D, np.diag(np.clip(d, lo, hi)))
    assert _count(s, "damping_bound") == 1
    # the eigen path gives the same matrix
    from vilc.server.safety import BlockClip

    ref = np.diag(d)
    BlockClip(lo[0], hi[0])(ref[:3, :3])
    BlockClip(lo[3], hi[3])(ref[3:, 3:])
    assert np.allclose(imp.D, ref, atol=1e-9)


def test_the_rise_limit_follows_a_changing_apparent_mass_tick_by_tick(panda):
    """Theorem 1's per-axis terms are kept per (zeta, mass) value: with the mass changing every other tick
    (the ratio rule's Lambda) each tick's limited stiffness is k_prev + rise_bound(k_prev, zeta, m) dt."""
    s = Safety(panda, SafetyConfig(), 0.001)
    s.new_skill(rise_limited=True, floor=True)
    imp = Impedance()
    k_prev = None
    for i in range(40):
        imp.K[:] = np.diag([150.0 if i == 0 else 1500.0] * 3 + [30.0] * 3)
        imp.zeta[:] = 0.7
        imp.mass[:] = [2.0, 3.0, 4.0, 0.1, 0.1, 0.1] if (i // 2) % 2 else [5.0, 1.0, 2.0, 0.2, 0.2, 0.2]
        s.limit_stiffness(imp)
        k = imp.K.diagonal().copy()
        if k_prev is not None:
            bound = s.rise_bound(k_prev, imp.zeta, imp.mass) * 0.001
            expected = np.where(np.diag([1500.0] * 3 + [30.0] * 3).diagonal() - k_prev > bound, k_prev + bound,
                                [1500.0] * 3 + [30.0] * 3)
            np.testing.assert_array_equal(k, expected)
        else:  # the first tick: condition 1's floor for these masses raises the 150 N/m asked for
            np.testing.assert_array_equal(k[:3], np.maximum(150.0, s.stiffness_floor(imp.zeta[:3], imp.mass[:3])))
        k_prev = k
    assert _count(s, "stiffness_rate") >= 5  # the limit (and the floor) acted on several ticks
