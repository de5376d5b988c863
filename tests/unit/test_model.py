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


def test_dJ_dq_against_finite_differences(model, panda, rng):
    for _ in range(10):
        q = random_joints(panda, rng)
        dq = rng.normal(size=7)
        h = 1e-7
        model.update(q + h * dq, dq, 1)
        J1 = model.J.copy()
        model.update(q - h * dq, dq, 2)
        J0 = model.J.copy()
        model.update(q, dq, 3)
        model.dynamics()
        assert np.abs((J1 - J0) / (2 * h) @ dq - model.dJ_dq).max() < 1e-6


def test_lambda_is_the_operational_space_inertia(model, panda, rng):
    q = random_joints(panda, rng)
    model.update(q, np.zeros(7), 7)
    model.dynamics()
    Minv = np.linalg.inv(model.M)
    L = np.linalg.inv(model.J @ Minv @ model.J.T)
    assert np.allclose(model.Lambda, L, rtol=1e-6, atol=1e-6)
    assert np.allclose(model.Minv_Jt, Minv @ model.J.T, atol=1e-9)
    assert np.allclose(model.M_inv, Minv, atol=1e-9)
