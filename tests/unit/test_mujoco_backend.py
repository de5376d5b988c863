"""The simulated Panda: gravity is the backend's, torques are held, the external wrench is estimated
from joint torques with libfranka's sign, noise and inertia mismatch are what they say."""

from __future__ import annotations

import numpy as np
import pytest

from tests.unit.harness import Harness


def test_zero_torque_holds_still_under_gravity_compensation():
    h = Harness(mujoco={"noise": {"tau_J_std": 0.0}})
    q0 = h.state.q.copy()
    for _ in range(500):
        h.backend.write(np.zeros(7))
        h.backend.read()
    assert np.abs(h.backend.state.q - q0).max() < 1e-6
    # tau_J measures the motor torque: with zero command it is the gravity compensation itself
    assert np.allclose(h.backend.state.tau_J, h.model.gravity_at(h.backend.state.q), atol=1e-6)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_external_wrench_is_estimated_with_libfrankas_sign(axis):
    h = Harness(mujoco={"noise": {"tau_J_std": 0.0}})
    wrench = np.zeros(6)
    wrench[axis] = 10.0  # a push on the end effector along +axis
    h.backend.apply_wrench(wrench, "ee", 0.0)
    h.run(1500)
    est = h.state.O_F_ext_hat_K
    # O_F_ext_hat_K is the wrench the arm exerts on the environment: the opposite of the push
    assert est[axis] == pytest.approx(-10.0, abs=0.1)
    assert np.abs(np.delete(est[:3], axis)).max() < 0.1


def test_applied_wrench_expires_after_its_duration():
    h = Harness(mujoco={"noise": {"tau_J_std": 0.0}})
    h.backend.apply_wrench(np.array([0, 0, -5.0, 0, 0, 0]), "ee", 0.2)
    h.run(150)
    assert h.backend.wrench_active
    h.run(100)
    assert not h.backend.wrench_active
    h.run(500)
    assert np.abs(h.state.O_F_ext_hat_K[:3]).max() < 0.1


@pytest.mark.parametrize("after_s", [0.0, 250.0, 3600.0])
def test_a_wrench_lasts_its_ticks_however_long_the_server_has_run(after_s):
    """0.3 s is 300 ticks at any robot time: with the time a running sum, a push begun after 250 s of
    simulation lasted 301 (the sum's rounding), so a seeded episode depended on what ran before it."""
    h = Harness(mujoco={"noise": {"tau_J_std": 0.0}})
    b = h.backend
    b.ticks = int(round(after_s / b.tick_s))  # as if the server had run that long
    b.apply_wrench(np.array([5.0, 0, 0, 0, 0, 0]), "ee", 0.3)
    n = 0
    while b.wrench_active:
        b.write(np.zeros(7))
        b.read()
        n += 1
    assert n == 300
    assert b.time == pytest.approx(after_s + 0.3, abs=1e-9)


def test_noise_is_seeded_and_of_the_configured_size():
    def tau_J(seed):
        h = Harness(mujoco={"seed": seed, "noise": {"tau_J_std": 0.2}})
        out = []
        for _ in range(400):
            h.backend.write(np.zeros(7))
            out.append(h.backend.read().tau_J.copy())
        return np.array(out), h

    a, h = tau_J(3)
    b, _ = tau_J(3)
    c, _ = tau_J(4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    noise = a - h.model.gravity_at(h.backend.state.q)
    assert np.std(noise) == pytest.approx(0.2, rel=0.1)


def test_inertia_mismatch_biases_the_estimate_like_a_real_model_error():
    exact = Harness(mujoco={"noise": {"tau_J_std": 0.0}})
    off = Harness(mujoco={"noise": {"tau_J_std": 0.0}, "inertia_mismatch": 0.2, "seed": 1})
    assert off.backend.mismatch and all(0.5 <= f <= 1.5 for f in off.backend.mismatch.values())
    for h in (exact, off):
        h.run(1000)
    # gravity is compensated by the simulator's own (perturbed) bodies, so the arm still holds;
    # the estimator's nominal model is wrong under motion, not at rest
    assert np.abs(off.state.q - exact.state.q).max() < 1e-3
    q = [0.4, -0.3, 0.3, -2.0, 0.2, 1.9, 0.5]
    from vilc.protocol import skill_pb2

    for h in (exact, off):
        h.submit(skill_pb2.SkillRequest(min_jerk_joints=skill_pb2.MinJerkJoints(q_goal=q, duration=0.6),
                                        joint_impedance=skill_pb2.JointImpedance()))
    peak = []
    for h in (exact, off):
        m = 0.0
        for _ in range(600):
            h.run(1)
            m = max(m, np.abs(h.state.tau_ext_hat).max())
        peak.append(m)
    assert peak[0] < 0.2  # the exact model: (nearly) no phantom external torque while moving
    assert peak[1] > 2 * peak[0]


def test_noise_drawn_in_blocks_is_the_generators_sequence_one_tick_at_a_time():
    """The sensor noise comes from blocks of NOISE_BLOCK ticks: the same numbers, in the same order
    (tau_J, q, dq per tick), as one draw per quantity per tick; a seeded reset restarts the sequence."""
    from vilc.server.backends.mujoco import NOISE_BLOCK

    std = {"tau_J_std": 0.2, "q_std": 1e-3, "dq_std": 1e-2}
    h = Harness(mujoco={"seed": 5, "noise": std})
    b = h.backend
    ticks = NOISE_BLOCK + 40  # across a block boundary
    b.reset(seed=9)  # the reset's own measurement draws the first tick of noise
    draws = [b.state.tau_J - (b.d.actuator_force[b.act] + b.d.qfrc_gravcomp[b.vadr])]
    for _ in range(ticks):
        b.write(np.zeros(7))
        s = b.read()
        draws.append(s.tau_J - (b.d.actuator_force[b.act] + b.d.qfrc_gravcomp[b.vadr]))
    ref = np.random.default_rng([5, 9])
    expected = []
    for _ in range(ticks + 1):
        expected.append(0.2 * ref.standard_normal(7))
        ref.standard_normal(7)  # q's noise of the tick
        ref.standard_normal(7)  # dq's noise of the tick
    np.testing.assert_allclose(np.array(draws), np.array(expected), rtol=0, atol=1e-12)
    # and q's noise is the second draw of the tick, exactly
    b.reset(seed=9)
    ref = np.random.default_rng([5, 9])
    ref.standard_normal(7)
    np.testing.assert_allclose(b.state.q - b.d.qpos[b.qadr], 1e-3 * ref.standard_normal(7), rtol=0, atol=1e-15)


def test_the_server_model_is_the_observers_and_is_computed_once_per_tick():
    """With the fingers locked alike, the engine's model is the observer's own: the engine's update at
    the measured (q, dq) finds everything computed in backend.read()."""
    import pinocchio as pin

    h = Harness()
    assert h.model is h.backend.observer.model
    assert h.backend.make_model(0.05) is not h.model  # other fingers: a model of its own
    calls = []
    real = pin.computeCoriolisMatrix

    def counting(*args):
        calls.append(1)
        return real(*args)

    pin.computeCoriolisMatrix = counting
    try:
        h.run(10)
    finally:
        pin.computeCoriolisMatrix = real
    assert len(calls) == 10
