"""Trajectory generators: min-jerk boundary values and derivatives (against finite differences),
pose interpolation, playback with the goal offset, streams."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from vilc.server.backends.base import RobotState
from vilc.server.skills.base import Desired, StreamSample, TickContext
from vilc.server.skills.trajectory.min_jerk_joints import MinJerkJoints
from vilc.server.skills.trajectory.playback import PosePlayback
from vilc.server.skills.trajectory.pose_interpolation import LinearPose, MinJerkPose, RelativePose
from vilc.server.skills.trajectory.profiles import linear, min_jerk
from vilc.server.skills.trajectory.stream import PoseStream


def test_min_jerk_boundaries():
    T = 2.0
    assert min_jerk(0.0, T) == (0.0, 0.0, 0.0)
    assert min_jerk(T, T) == (1.0, 0.0, 0.0)
    assert min_jerk(-1.0, T) == (0.0, 0.0, 0.0) and min_jerk(5.0, T) == (1.0, 0.0, 0.0)
    s, ds, dds = min_jerk(T / 2, T)
    assert s == pytest.approx(0.5) and ds == pytest.approx(15 / 8 / T) and dds == pytest.approx(0.0, abs=1e-12)
    # velocity and acceleration vanish at both ends (continuously)
    for t in (1e-6, T - 1e-6):
        _, ds, dds = min_jerk(t, T)
        assert abs(ds) < 1e-9 and abs(dds) < 1e-4


def test_min_jerk_derivatives_match_finite_differences():
    T, h = 1.7, 1e-6
    for t in np.linspace(0.05, T - 0.05, 25):
        s0, ds0, dds0 = min_jerk(t - h, T)
        s1, ds1, dds1 = min_jerk(t + h, T)
        s, ds, dds = min_jerk(t, T)
        assert ds == pytest.approx((s1 - s0) / (2 * h), rel=1e-6)
        assert dds == pytest.approx((ds1 - ds0) / (2 * h), rel=1e-5, abs=1e-6)
    # jerk is continuous and peaks at the ends: d³s/dt³ = 60/T³ at t = 0
    eps = 1e-5
    assert (min_jerk(2 * eps, T)[2] - min_jerk(eps, T)[2]) / eps == pytest.approx(60 / T**3, rel=1e-3)


def test_linear_profile():
    assert linear(0.5, 2.0) == (0.25, 0.5, 0.0)


class _Model:
    def __init__(self, p, R):
        self.position = np.asarray(p, float)
        self.rotation = np.asarray(R, float)


def _ctx(t, q=None, p=(0.4, 0.0, 0.3), R=None):
    st = RobotState()
    if q is not None:
        st.q[:] = q
    ctx = TickContext(state=st, model=_Model(p, np.diag([1.0, -1.0, -1.0]) if R is None else R))
    ctx.t = t
    return ctx


def test_min_jerk_joints_from_start_to_goal():
    q0 = np.zeros(7)
    goal = np.linspace(-0.5, 0.5, 7)
    gen = MinJerkJoints(goal, 2.0)
    gen.start(_ctx(0.0, q0))
    out = Desired()
    gen.step(_ctx(0.0, q0), out)
    assert np.allclose(out.q, q0) and np.allclose(out.dq, 0) and not out.finished
    gen.step(_ctx(1.0, q0), out)
    assert np.allclose(out.q, 0.5 * goal) and np.allclose(out.dq, goal * 15 / 16)
    gen.step(_ctx(2.0, q0), out)
    assert np.allclose(out.q, goal) and out.finished and out.goal_q is gen.q_goal


def test_pose_interpolation_slerps_the_short_way_with_consistent_angular_velocity():
    R0 = np.diag([1.0, -1.0, -1.0])
    R1 = R0 @ pin.exp3(np.array([0.0, 0.0, 0.8]))
    gen = MinJerkPose(np.array([0.5, 0.1, 0.2]), R1, 2.0)
    gen.start(_ctx(0.0, R=R0))
    out = Desired()
    gen.step(_ctx(1.0, R=R0), out)
    assert np.allclose(out.position, [0.45, 0.05, 0.25])
    # halfway in time is halfway in angle (min-jerk is symmetric)
    assert np.allclose(pin.log3(R0.T @ out.rotation), [0, 0, 0.4])
    # the angular velocity is the numerical derivative of the orientation
    h = 1e-6
    a, b = Desired(), Desired()
    gen.step(_ctx(1.3 - h, R=R0), a)
    gen.step(_ctx(1.3 + h, R=R0), b)
    gen.step(_ctx(1.3, R=R0), out)
    w_fd = pin.log3(a.rotation.T @ b.rotation) / (2 * h)  # body frame
    assert np.allclose(out.rotation @ w_fd, out.twist[3:], atol=1e-6)
    assert np.allclose((b.position - a.position) / (2 * h), out.twist[:3], atol=1e-6)
    gen.step(_ctx(2.0, R=R0), out)
    assert np.allclose(out.rotation, R1) and out.finished


def test_linear_and_relative_pose_goals():
    R0 = np.diag([1.0, -1.0, -1.0])
    lin = LinearPose(np.array([0.4, 0.0, 0.1]), R0, 1.0)
    lin.start(_ctx(0.0, R=R0))
    out = Desired()
    lin.step(_ctx(0.25, R=R0), out)
    assert np.allclose(out.position, [0.4, 0.0, 0.25]) and np.allclose(out.twist[:3], [0, 0, -0.2])
    # relative in the EE frame: the EE's z points down, so +z in the EE frame is -z in the base frame
    rel = RelativePose(np.array([0.0, 0.0, 0.05]), np.eye(3), 1.0, in_ee_frame=True, linear_profile=False)
    rel.start(_ctx(0.0, R=R0))
    assert np.allclose(rel.p1, [0.4, 0.0, 0.25])
    rel_base = RelativePose(np.array([0.0, 0.0, 0.05]), np.eye(3), 1.0, in_ee_frame=False, linear_profile=False)
    rel_base.start(_ctx(0.0, R=R0))
    assert np.allclose(rel_base.p1, [0.4, 0.0, 0.35])


def test_playback_interpolates_samples_then_moves_to_the_offset_goal():
    n, rate = 5, 10.0
    pos = np.stack([np.linspace(0.4, 0.5, n), np.zeros(n), np.full(n, 0.2)], axis=1)
    rot = np.repeat(np.diag([1.0, -1.0, -1.0])[None], n, axis=0)
    stiff = np.tile([[100.0, 200.0, 300.0]], (n, 1)) * np.arange(1, n + 1)[:, None]
    gen = PosePlayback(pos, rot, rate, np.array([0.0, 0.0, -0.03]), 2.0, stiff)
    assert gen.duration == pytest.approx(0.4 + 2.0)
    out = Desired()
    gen.step(_ctx(0.15), out)  # between samples 1 and 2
    assert np.allclose(out.position, [0.4375, 0.0, 0.2]) and np.allclose(out.stiffness, [200, 400, 600])
    assert np.allclose(out.twist, 0.0)  # the thesis's zero desired velocity
    gen.step(_ctx(0.4 + 1.0), out)  # halfway through the extension
    assert np.allclose(out.position, [0.5, 0.0, 0.2 - 0.015])
    gen.step(_ctx(2.4), out)
    assert np.allclose(out.position, [0.5, 0.0, 0.17]) and out.finished
    assert np.allclose(gen.goal_position, [0.5, 0.0, 0.17])


def test_pose_stream_holds_until_the_first_sample_then_newest_wins():
    gen = PoseStream(velocity_feedforward=True)
    ctx = _ctx(0.0)
    gen.start(ctx)
    out = Desired()
    gen.step(ctx, out)
    assert np.allclose(out.position, [0.4, 0.0, 0.3])
    s = StreamSample(1, 1, 1, 0.0, position=np.array([0.5, 0.1, 0.2]), rotation=np.eye(3),
                     twist=np.array([0.1, 0, 0, 0, 0, 0]))
    ctx.stream = s
    gen.step(ctx, out)
    assert np.allclose(out.position, [0.5, 0.1, 0.2]) and np.allclose(out.twist[:3], [0.1, 0, 0])
    ctx.stream = None  # no newer sample: keep the last one
    gen.step(ctx, out)
    assert np.allclose(out.position, [0.5, 0.1, 0.2])
