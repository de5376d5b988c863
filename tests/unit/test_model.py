"""The pinocchio model against MuJoCo (same URDF): gravity, mass matrix and Jacobian agree to 1e-6;
J̇q̇ against finite differences; Lambda against its definition."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from tests.conftest import random_joints
from vilc.server import config as config_mod
from vilc.server.backends.mujoco import MujocoBackend
from vilc.server.model import RobotModel

TOL = 1e-6
WIDTH = 0.06  # gripper opening used on both sides [m]


@pytest.fixture(scope="module")
def sim(panda):
    cfg = config_mod.load(overrides=[{"mujoco": {"gripper_width": WIDTH}}])
    return MujocoBackend(panda, cfg)


@pytest.fixture(scope="module")
def model(panda):
    return RobotModel(panda, finger_width=WIDTH)


def _set(sim, q, dq=None):
    m, d = sim.m, sim.d
    d.qpos[sim.qadr] = q
    for adr in sim.finger_qadr:
        d.qpos[adr] = WIDTH / 2
    d.qvel[:] = 0.0
    if dq is not None:
        d.qvel[sim.vadr] = dq
    mujoco.mj_forward(m, d)


def test_gravity_mass_matrix_and_jacobian_match_mujoco(sim, model, panda, rng):
    m, d = sim.m, sim.d
    for _ in range(20):
        q = random_joints(panda, rng)
        _set(sim, q)
        model.update(q, np.zeros(7))
        # gravity: MuJoCo's bias force at rest is g(q)
        g_mj = d.qfrc_bias[sim.vadr]
        assert np.abs(model.gravity - g_mj).max() < TOL
        # mass matrix: the arm's 7x7 block of MuJoCo's full matrix
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        assert np.abs(model.M - M[np.ix_(sim.vadr, sim.vadr)]).max() < TOL
        # Jacobian of the end-effector (TCP) frame, base-frame axes, linear first
        jacp = np.zeros((3, m.nv))
        jacr = np.zeros((3, m.nv))
        mujoco.mj_jacBody(m, d, jacp, jacr, sim.ee_body)
        J_mj = np.vstack([jacp, jacr])[:, sim.vadr]
        assert np.abs(model.J - J_mj).max() < TOL
        # and the pose itself
        assert np.abs(model.position - d.xpos[sim.ee_body]).max() < TOL
        assert np.abs(model.rotation - d.xmat[sim.ee_body].reshape(3, 3)).max() < TOL


def test_coriolis_matches_mujoco_bias(sim, model, panda, rng):
    for _ in range(10):
        q = random_joints(panda, rng)
        dq = rng.normal(size=7)
        _set(sim, q, dq)
        model.update(q, dq)
        c_mj = sim.d.qfrc_bias[sim.vadr] - model.gravity
        assert np.abs(model.coriolis - c_mj).max() < 1e-5


def _rate_along(model, name, q, dq, h):
    """d/dt of the model output ``name`` moving along dq (a central difference); leaves the model at (q, dq)."""
    model.update(q + h * dq, dq, 1)
    ahead = getattr(model, name).copy()
    model.update(q - h * dq, dq, 2)
    behind = getattr(model, name).copy()
    model.update(q, dq, 3)
    return (ahead - behind) / (2 * h)


def test_dJ_dq_against_finite_differences(model, panda, rng):
    for _ in range(10):
        q = random_joints(panda, rng)
        dq = rng.normal(size=7)
        dJ = _rate_along(model, "J", q, dq, 1e-7)
        model.dynamics()
        assert np.abs(dJ @ dq - model.dJ_dq).max() < 1e-6


def test_lambda_is_the_operational_space_inertia(model, panda, rng):
    q = random_joints(panda, rng)
    model.update(q, np.zeros(7), 7)
    model.dynamics()
    Minv = np.linalg.inv(model.M)
    L = np.linalg.inv(model.J @ Minv @ model.J.T)
    assert np.allclose(model.Lambda, L, rtol=1e-6, atol=1e-6)
    assert np.allclose(model.Minv_Jt, Minv @ model.J.T, atol=1e-9)
    assert np.allclose(model.M_inv, Minv, atol=1e-9)


def test_the_coriolis_matrix_gives_C_dq_and_the_observers_C_transpose(model, panda, rng):
    """C from the model's one Coriolis pass: C dq is the Coriolis torque, and C + C^T = dM/dt (what
    the momentum observer's C^T dq relies on), against a central difference of M along dq."""
    for _ in range(5):
        q = random_joints(panda, rng)
        dq = rng.normal(size=7)
        dM = _rate_along(model, "M", q, dq, 1e-6)
        assert np.allclose(model.C @ dq, model.coriolis, atol=1e-12)
        assert np.abs(model.C + model.C.T - dM).max() < 1e-6


def test_update_is_memoised_on_the_joint_values_without_stale_results(panda, rng):
    """The memo skips only an evaluation at bitwise the same (q, dq): interleaved postures give what a
    fresh model gives, and a new tick at the same joints still recomputes Lambda on first use."""
    memo = RobotModel(panda)
    qs = [(random_joints(panda, rng), rng.normal(size=7)) for _ in range(3)]
    for seq, i in enumerate([0, 0, 1, 0, 2, 2, 1]):
        q, dq = qs[i]
        memo.update(q, dq, seq)
        fresh = RobotModel(panda)
        fresh.update(q.copy(), dq.copy(), seq)
        assert not memo.dynamics_ready
        memo.dynamics()
        fresh.dynamics()
        for name in ("M", "C", "coriolis", "gravity", "J", "O_T_EE", "twist", "Lambda", "dJ_dq"):
            assert np.array_equal(getattr(memo, name), getattr(fresh, name)), name
        assert np.array_equal(memo.link_positions(), fresh.link_positions())
