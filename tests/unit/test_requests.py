"""The client's pure request builders: keyword arguments → SkillRequest, without a server; what the
server builds from them (validated by the same code as a request over the network)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.golden import samples as golden
from tests.unit.harness import Harness
from vilc.client import requests as rq
from vilc.client.terminations import Contact, TimeLimit, VirtualWalls
from vilc.protocol import codec, geometry, model_pb2, skill_pb2
from vilc.server.skills import build

HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]


def test_goto_pose_builds_the_golden_request_byte_for_byte():
    pose = (np.array([0.5, 0.0, 0.3]), np.array([0.0, 1.0, 0.0, 0.0]))
    req = rq.goto_pose(pose, 2.5, gains=rq.CartesianGains([800, 800, 800, 30, 30, 30], damping_ratio=0.9,
                                                          nullspace={"stiffness": [10.0]}),
                       termination=Contact(force=[0, 0, 15, 0, 0, 0]) | TimeLimit(0.0, 1.0), name="press")
    expected = golden.samples()["skill_start"].start
    assert codec.encode(skill_pb2.SkillCommand(start=req)) == codec.encode(skill_pb2.SkillCommand(start=expected))


def test_each_builder_fills_its_members_and_defaults():
    j = rq.goto_joints(HOME, 2.0, stiffness=[100] * 7)
    assert (j.WhichOneof("trajectory"), j.WhichOneof("controller")) == ("min_jerk_joints", "joint_impedance")
    assert list(j.joint_impedance.stiffness) == [100.0] * 7 and j.min_jerk_joints.duration == 2.0
    assert [t.WhichOneof("kind") for t in j.termination.any.items] == ["final_joints", "time"]
    assert j.termination.any.items[1].time.buffer_s == 2.0
    d = rq.goto_pose_delta([0, 0, -0.1], frame="ee", gains=rq.CartesianGains(damping=[40] * 6))
    assert d.relative_pose.frame == skill_pb2.POSE_FRAME_EE and not d.cartesian_impedance.HasField("damping_ratio")
    assert list(d.cartesian_impedance.damping) == [40.0] * 6
    with pytest.raises(ValueError, match="frame 'tool'"):
        rq.goto_pose_delta(frame="tool")
    s = rq.impedance_stream(timeout_s=0.2, walls=VirtualWalls([0, -1, 0], [1, 1, 1]))
    assert s.cartesian_impedance.variable and [t.WhichOneof("kind") for t in s.termination.any.items] == \
        ["stream_timeout", "walls"]
    g = rq.guide_mode(3.0, damping=[1] * 7)
    assert g.termination.time.seconds == 3.0 and list(g.guide_mode.damping) == [1.0] * 7
    assert not rq.hold().HasField("termination")
    assert rq.torque_stream(tau=[0.5] * 7).termination.stream_timeout.timeout_s == 0.1
    assert rq.joint_stream(velocity_feedforward=True).joint_stream.velocity_feedforward


def test_pose_playback_options_are_typed_and_its_duration_follows():
    Ts = np.repeat(np.eye(4)[None], 5, axis=0)
    Ts[:, :3, 3] = [[0.4, 0.0, 0.4 - 0.01 * i] for i in range(5)]
    Ts[:, :3, :3] = geometry.quat_to_matrix(np.array([0.0, 1.0, 0.0, 0.0]))
    req = rq.pose_playback(Ts, 100.0, goal=rq.PlaybackGoal((0, 0, -0.03)), stiffness_profile=np.full((5, 3), 500.0))
    assert req.pose_playback.extend_s == 2.0  # an offset without extend_s: 2 s to reach it
    assert rq.playback_duration(req) == pytest.approx(0.04 + 2.0)
    assert not req.cartesian_impedance.HasField("damping_ratio")  # the thesis's d = 2 sqrt(k)
    assert list(req.cartesian_impedance.stiffness) == list(rq.THESIS_STIFFNESS)
    learned = rq.pose_playback(Ts, 100.0, learned_model=model_pb2.ImpedanceModel(name="m"), stability_guard=False)
    assert learned.WhichOneof("controller") == "learned_impedance"
    assert list(learned.learned_impedance.rotational_stiffness) == [30.0] * 3
    assert learned.learned_impedance.disable_stability_guard
    with pytest.raises(ValueError, match=r"stiffness_profile: expected shape \(5, 3\)"):
        rq.pose_playback(Ts, 100.0, stiffness_profile=np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"expected \(N, 4, 4\) poses"):
        rq.pose_playback(np.zeros((3, 3)), 100.0)


def test_the_server_builds_what_the_builders_make():
    h = Harness()
    specs = [build.build(r, h.ctx) for r in (
        rq.goto_joints(HOME), rq.goto_pose(np.eye(4) @ np.diag([1, -1, -1, 1]) + np.pad([[0.4], [0], [0.4]], ((0, 1), (3, 0)))),
        rq.goto_pose_delta([0, 0, -0.05]), rq.guide_mode(1.0), rq.hold(), rq.impedance_stream(), rq.joint_stream(),
        rq.torque_stream())]
    assert [s.name for s in specs] == ["goto_joints", "goto_pose", "goto_pose_delta", "guide_mode", "hold",
                                       "impedance_stream", "joint_stream", "torque_stream"]
    assert specs[5].rise_limited and specs[5].controller.caps.cartesian


def test_a_state_handed_to_readers_is_read_only():
    from vilc.client.state import ArmState

    msg = golden.samples()["state"]
    s = ArmState.from_message(msg)
    for name in ("q", "dq", "O_T_EE", "K", "tau_c", "Lambda_diag"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(s, name)[0] = 1.0
    assert s.q.tolist() == list(msg.q)  # the values themselves are untouched
    assert not s.position.flags.writeable  # a view of a read-only array stays read-only


def test_get_joints_and_get_pose_hand_out_the_read_only_state_arrays_uncopied():
    import threading

    from vilc.client.link import ArmLink

    msg = golden.samples()["state"]
    link = object.__new__(ArmLink)  # no transport: the state cache only, filled by a state that arrived
    link._cond, link._raw, link._latest, link._cache = threading.Condition(), None, msg, None
    q, T = link.get_joints(), link.get_pose()
    assert q is link.state.q and T is link.state.O_T_EE  # the shared arrays themselves, no copy
    assert q.tolist() == list(msg.q) and T.shape == (4, 4)
    for a in (q, T, T[:3, 3]):
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 1.0
    target = T.copy()  # what a caller does to make a target from the pose
    target[2, 3] += 0.1
    assert target.flags.writeable and link.get_pose()[2, 3] == pytest.approx(target[2, 3] - 0.1)
