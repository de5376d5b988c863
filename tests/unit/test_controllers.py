"""Feedback controllers against hand computations and the properties of their laws."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tests.conftest import random_joints
from vilc.server.backends.base import RobotState
from vilc.server.model import RobotModel
from vilc.server.skills.base import Command, Desired, Impedance, Space, TickContext
from vilc.server.skills.control.cartesian_impedance import CartesianImpedance
from vilc.server.skills.control.cartesian_law import CartesianLaw, orientation_error
from vilc.server.skills.control.damping import DampingRule
from vilc.server.skills.control.guide_mode import GuideMode
from vilc.server.skills.control.joint_impedance import JointImpedance


@pytest.fixture(scope="module")
def model(panda):
    return RobotModel(panda)


def _ctx(model, q, dq, wrench=None):
    st = RobotState()
    st.q[:] = q
    st.dq[:] = dq
    if wrench is not None:
        st.O_F_ext_hat_K[:] = wrench
    model.update(st.q, st.dq, np.random.randint(1 << 30))
    return TickContext(state=st, model=model)


def test_joint_impedance_matches_hand_computation(model, panda, rng):
    q = random_joints(panda, rng)
    dq = rng.normal(size=7) * 0.2
    ctx = _ctx(model, q, dq)
    K = np.array([600, 600, 600, 600, 250, 150, 50.0])
    D = np.array([50, 50, 50, 20, 20, 20, 10.0])
    ctrl = JointImpedance(K, D)
    des = Desired(space=Space.JOINT)
    des.q[:] = q + 0.01 * np.arange(7)
    des.dq[:] = 0.1
    imp, cmd = Impedance(), Command()
    ctrl.impedance(ctx, des, imp)
    ctrl.torque(ctx, des, imp, cmd)
    # tau = K (q_d - q) + D (dq_d - dq) + C(q, dq) dq, by hand with pinocchio's Coriolis matrix
    data = model.model.createData()
    C = pin.computeCoriolisMatrix(model.model, data, q, dq)
    expected = K * (des.q - q) + D * (des.dq - dq) + C @ dq
    assert np.allclose(cmd.tau, expected, atol=1e-9)
    # default damping is critical per joint: 2 sqrt(k m_ii)
    ctrl2 = JointImpedance(K)
    ctrl2.impedance(ctx, des, imp)
    assert np.allclose(imp.D_q, 2 * np.sqrt(K * np.diag(model.M)))


def test_orientation_error_is_the_difference_quaternion_vector_part():
    R_e = pin.exp3(np.array([0.2, -0.1, 0.3]))
    for angle in (0.1, 1.0, 2.9):  # the last one takes the fallback branch (trace < -0.9)
        axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
        R_d = R_e @ pin.exp3(axis * angle)
        eta, eps = orientation_error(R_e, R_d)
        assert eta == pytest.approx(np.cos(angle / 2))
        assert np.allclose(eps, axis * np.sin(angle / 2))


def _cartesian(model, K, rule, **law):
    return CartesianImpedance(K, bool(np.count_nonzero(K - np.diag(np.diag(K))) == 0), rule, CartesianLaw(**law))


def test_cartesian_impedance_torque_is_the_law(model, panda, rng):
    """tau = J^T (K dx + D dv - Lambda Jdot dq) + C dq + N tau_null, and the task-space wrench
    seen through the dynamically consistent inverse is exactly K dx + D dv (2.14)."""
    q = random_joints(panda, rng)
    dq = rng.normal(size=7) * 0.1
    ctx = _ctx(model, q, dq)
    K = np.diag([800, 700, 600, 30, 40, 50.0])
    ctrl = _cartesian(model, K, DampingRule("sqrt"), K_null=np.full(7, 10.0), q_null=q + 0.1)
    ctrl.start(ctx)
    des = Desired(space=Space.CARTESIAN)
    des.position[:] = model.position + [0.01, -0.02, 0.005]
    des.rotation[:] = model.rotation @ pin.exp3(np.array([0.02, 0.0, -0.03]))
    imp, cmd = Impedance(), Command()
    ctrl.impedance(ctx, des, imp)
    ctrl.damping(ctx, imp)
    assert np.allclose(np.diag(imp.D), 2 * np.sqrt(np.diag(K)))  # the thesis's d = 2 sqrt(k)
    ctrl.torque(ctx, des, imp, cmd)
    eta, eps = orientation_error(model.rotation, des.rotation)
    dx = np.concatenate([des.position - model.position, model.rotation @ eps])
    h = K @ dx + imp.D @ (-model.twist)
    assert np.allclose(cmd.wrench, h)
    model.dynamics()
    Minv = np.linalg.inv(model.M)
    Jbar = Minv @ model.J.T @ model.Lambda  # dynamically consistent generalised inverse
    tau_task = cmd.tau - model.coriolis
    assert np.allclose(Jbar.T @ tau_task, h - model.Lambda @ model.dJ_dq, atol=1e-8)


def test_damping_ratio_rule_uses_the_apparent_mass(model, panda, rng):
    q = random_joints(panda, rng)
    ctx = _ctx(model, q, np.zeros(7))
    imp = Impedance()
    imp.K[:] = np.diag([500.0] * 3 + [50.0] * 3)
    rule = DampingRule("ratio", zeta=0.7)
    rule.prepare(ctx, imp)
    rule.derive(imp)
    lam = np.diag(model.Lambda)
    assert np.allclose(np.diag(imp.D), 2 * 0.7 * np.sqrt(np.diag(imp.K) * lam))
    assert np.allclose(imp.zeta, 0.7) and np.allclose(imp.mass, lam)
    # a full SPD stiffness with the sqrt rule: D = 2 K^(1/2)
    A = rng.normal(size=(6, 6))
    imp.K[:] = A @ A.T + np.eye(6)
    imp.diagonal = False
    DampingRule("sqrt").derive(imp)
    assert np.allclose(imp.D @ imp.D, 4 * imp.K)
    # one rule over changing and repeating values (the square root is kept per value): each D is the new K's
    rule = DampingRule("sqrt")
    values = [A @ A.T + np.eye(6), 2.0 * (A @ A.T) + 3.0 * np.eye(6)]
    for i in [0, 0, 1, 0, 1, 1]:
        imp.K[:] = values[i]
        imp.D[:] = 0.0
        rule.derive(imp)
        assert np.allclose(imp.D @ imp.D, 4 * values[i])


def test_inertia_shaping_closed_loop(model, panda, rng):
    """With inertia shaping the commanded task acceleration is alpha = K_M^-1 (K dx + D dv - h_e)."""
    q = random_joints(panda, rng)
    ctx = _ctx(model, q, np.zeros(7), wrench=np.array([1.0, -2.0, 3.0, 0.1, 0.0, -0.1]))
    K_M = np.diag([2.0, 2.0, 2.0, 0.1, 0.1, 0.1])
    ctrl = _cartesian(model, np.diag([400.0] * 3 + [20.0] * 3), DampingRule("sqrt"), inertia_shaping=True, K_M=K_M,
                      coriolis=False)
    ctrl.start(ctx)
    des = Desired(space=Space.CARTESIAN)
    des.position[:] = model.position + [0.0, 0.0, -0.01]
    des.rotation[:] = model.rotation
    imp, cmd = Impedance(), Command()
    ctrl.impedance(ctx, des, imp)
    ctrl.damping(ctx, imp)
    ctrl.torque(ctx, des, imp, cmd)
    h_e = ctx.state.O_F_ext_hat_K
    dx = np.concatenate([des.position - model.position, np.zeros(3)])
    alpha = np.linalg.solve(K_M, imp.K @ dx - h_e)
    assert np.allclose(cmd.wrench, model.Lambda @ alpha + h_e)


def test_geometric_stiffness_against_plain_stiffness_for_small_errors(model, panda, rng):
    """For small errors (2.17)-(2.18) give the same force as K dx, and twice its moment: the plain law
    acts on eps = sin(theta/2) axis, the geometric one on 2 E^T eps ~ theta axis."""
    q = random_joints(panda, rng)
    ctx = _ctx(model, q, np.zeros(7))
    R_e = model.rotation
    Kt, Ko = np.diag([500.0, 600.0, 700.0]), np.diag([20.0, 30.0, 40.0])
    # stiffness given in the EE frame for the geometric law, rotated to the base frame for the plain one
    K_ee = np.block([[Kt, np.zeros((3, 3))], [np.zeros((3, 3)), Ko]])
    K_base = np.block([[R_e @ Kt @ R_e.T, np.zeros((3, 3))], [np.zeros((3, 3)), R_e @ Ko @ R_e.T]])
    des = Desired(space=Space.CARTESIAN)
    des.position[:] = model.position + [1e-4, -2e-4, 1e-4]
    des.rotation[:] = R_e @ pin.exp3(np.array([1e-4, 2e-4, -1e-4]))
    out_g, out_p = Command(), Command()
    for K, geometric, out in ((K_ee, True, out_g), (K_base, False, out_p)):
        ctrl = _cartesian(model, K, DampingRule("explicit", D=np.zeros((6, 6))), geometric=geometric, coriolis=False)
        ctrl.start(ctx)
        imp = Impedance()
        ctrl.impedance(ctx, des, imp)
        ctrl.damping(ctx, imp)
        ctrl.torque(ctx, des, imp, out)
    assert np.allclose(out_g.wrench[:3], out_p.wrench[:3], rtol=1e-3, atol=1e-7)
    assert np.allclose(out_g.wrench[3:], 2 * out_p.wrench[3:], rtol=1e-3, atol=1e-7)


def test_guide_mode_commands_only_damping(model, panda):
    ctx = _ctx(model, panda.home, np.full(7, 0.1))
    cmd, imp = Command(), Impedance()
    GuideMode(np.zeros(7)).torque(ctx, Desired(), imp, cmd)
    assert np.allclose(cmd.tau, 0.0)  # gravity is the backend's: tau = g(q) is "command nothing"
    GuideMode(np.full(7, 2.0)).torque(ctx, Desired(), imp, cmd)
    assert np.allclose(cmd.tau, -0.2)
