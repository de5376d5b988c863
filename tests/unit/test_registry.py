"""The one registry of skill parts: an extension controller added by one module plus its proto
message (tests/plugins/joint_spring.py) is built, run, held and refused like a built-in one; the
engine reads what parts declare."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from tests.plugins import joint_spring_pb2
from tests.unit.harness import Harness
from vilc.client.requests import skill_request
from vilc.client.terminations import TimeLimit
from vilc.protocol import common_pb2, model_pb2, skill_pb2
from vilc.server.errors import Refusal
from vilc.server.skills import build
from vilc.server.skills.registry import REGISTRY, PartType, Registry, register

SPRING = "vilc_test.JointSpring"


@pytest.fixture
def spring():
    """The extension registered for one test (and unregistered after it, so other tests see the built-ins only)."""
    module = importlib.import_module("tests.plugins.joint_spring")
    if SPRING not in REGISTRY.names("controller"):
        importlib.reload(module)
    yield module
    REGISTRY.remove("controller", SPRING)


def _refusal(request: skill_pb2.SkillRequest, h: Harness) -> Refusal:
    with pytest.raises(Refusal) as err:
        build.build(request, h.ctx)
    return err.value


def test_an_extension_controller_runs_and_its_own_hold_takes_over(spring):
    h = Harness()
    q0 = h.state.q.copy()
    target = q0 + np.array([0.25, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    req = skill_request(skill_pb2.Hold(), joint_spring_pb2.JointSpring(q=target.tolist(), stiffness=60, damping=12),
                        TimeLimit(0.2), name="spring")
    assert req.WhichOneof("controller") == "custom_controller" and req.WhichOneof("trajectory") == "hold"
    skill_id = h.submit(req)
    h.run(260)  # the time limit ends it after 0.2 s, well before the spring has arrived
    status = h.last_status(skill_id)
    assert status.state == common_pb2.SKILL_DONE and status.reason == common_pb2.TERMINATION_TIME
    assert np.abs(h.state.q - target).max() > 0.05
    # the idle hold asked the finished controller for its hold: the same spring, still pulling to the target
    assert isinstance(h.engine.current.controller, spring.JointSpring)
    h.run(4000)
    assert np.abs(h.state.q - target).max() < 0.01, h.state.q - target


def test_an_extension_is_refused_with_its_field_and_the_registered_names(spring):
    h = Harness()
    bad = skill_request(skill_pb2.Hold(), joint_spring_pb2.JointSpring(q=h.state.q.tolist(), stiffness=float("nan")))
    r = _refusal(bad, h)
    assert r.field == "start.custom_controller.stiffness" and "(0, 500]" in r.reason
    far = skill_request(skill_pb2.Hold(), joint_spring_pb2.JointSpring(q=[0, 0, 0, 0.5, 0, 0, 0], stiffness=10))
    assert _refusal(far, h).field == "start.custom_controller.q[3]"
    unknown = skill_pb2.SkillRequest(hold=skill_pb2.Hold())
    unknown.custom_controller.Pack(model_pb2.DenseLayer())  # a message no extension registered
    r = _refusal(unknown, h)
    assert r.field == "start.custom_controller.type_url" and SPRING in r.reason and "vilc.DenseLayer" in r.reason
    garbage = skill_pb2.SkillRequest(hold=skill_pb2.Hold())
    garbage.custom_controller.type_url = f"type.googleapis.com/{SPRING}"
    garbage.custom_controller.value = b"\xff\xff\xff"
    assert _refusal(garbage, h).field == "start.custom_controller.value"
    # a built-in message sent as an extension is not a way around its oneof member
    builtin = skill_pb2.SkillRequest(hold=skill_pb2.Hold())
    builtin.custom_controller.Pack(skill_pb2.GuideMode())
    assert _refusal(builtin, h).field == "start.custom_controller.type_url"


def test_a_joint_extension_cannot_follow_pose_targets_and_the_valid_ones_are_listed(spring):
    h = Harness()
    req = skill_request(skill_pb2.MinJerkPose(goal=common_pb2.Pose(position=[0.4, 0, 0.4], quaternion=[0, 1, 0, 0]),
                                              duration=1.0),
                        joint_spring_pb2.JointSpring(q=h.state.q.tolist(), stiffness=10))
    r = _refusal(req, h)
    assert r.field == "start.trajectory" and r.reason.endswith("use one of: min_jerk_joints, joint_stream, hold")


def test_without_the_plugin_the_extension_is_unknown():
    assert SPRING not in REGISTRY.names("controller")
    h = Harness()
    req = skill_request(skill_pb2.Hold(), joint_spring_pb2.JointSpring(q=h.state.q.tolist(), stiffness=10))
    assert "registered: none" in _refusal(req, h).reason


def test_the_engine_reads_declared_capabilities():
    h = Harness()
    variable = skill_pb2.SkillRequest(pose_stream=skill_pb2.PoseStream(), cartesian_impedance=skill_pb2.CartesianImpedance(
        stiffness=[500] * 6, variable=True))
    spec = build.build(variable, h.ctx)
    assert spec.controller.caps.cartesian and spec.controller.caps.varying and spec.rise_limited
    assert {"stiffness", "damping", "pose", "twist"} <= spec.stream_fields
    const = build.build(skill_pb2.SkillRequest(hold=skill_pb2.Hold(), cartesian_impedance=skill_pb2.CartesianImpedance(
        stiffness=[500] * 6)), h.ctx)
    assert const.controller.caps.cartesian and not const.rise_limited
    profile = build.build(skill_pb2.SkillRequest(
        pose_playback=skill_pb2.PosePlayback(rate_hz=100, positions=[0.4, 0, 0.4], quaternions=[0, 1, 0, 0],
                                             stiffness=[300, 300, 300]),
        cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[500] * 6)), h.ctx)
    assert profile.generator.caps.varying and profile.rise_limited  # the generator's own profile varies
    joint = build.build(skill_pb2.SkillRequest(hold=skill_pb2.Hold(), joint_impedance=skill_pb2.JointImpedance()), h.ctx)
    assert not joint.controller.caps.cartesian and joint.generator.space.name == "JOINT"


def test_a_registry_refuses_a_second_part_of_the_same_name():
    reg = Registry()
    register("controller", joint_spring_pb2.JointSpring, registry=reg)(lambda m, ctx: None)
    with pytest.raises(ValueError, match="registered already"):
        reg.add(PartType("controller", SPRING, joint_spring_pb2.JointSpring, lambda m, ctx: None))
    assert reg.names("controller") == [SPRING] and reg.names("trajectory") == []
