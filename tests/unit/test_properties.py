"""Property tests (hypothesis) of the edge: messages of every type, built from the proto descriptors
with hostile values (NaN, infinities, 1e308, every integer width's ends, unknown enum values, odd
lengths), go through the codec and every validator. The codec round-trips and turns any bytes into a
message or a CodecError; each validator returns a value or raises a Refusal — nothing else, and fast."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
from google.protobuf import message_factory
from google.protobuf.descriptor import FieldDescriptor as F
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vilc.protocol import codec, common_pb2, geometry, model_pb2, robot_pb2, sim_pb2, skill_pb2, state_pb2, stream_pb2
from vilc.server import config as config_mod
from vilc.server import description
from vilc.server.errors import Refusal
from vilc.server.robot_ops import check_gripper
from vilc.server.skills import build
from vilc.server.skills import validate as v
from vilc.server.skills.engine import Inbox, Skill
from vilc.server.streams import StreamGate, to_sample

#: every top-level message (those that carry protocol_version)
TOP_LEVEL = [skill_pb2.SkillCommand, skill_pb2.SkillReply, skill_pb2.StatusUpdate, stream_pb2.StreamTarget,
             state_pb2.State, state_pb2.StateBatch, state_pb2.HistoryRequest, sim_pb2.SimRequest, sim_pb2.SimReply,
             robot_pb2.RobotRequest, robot_pb2.RobotReply, common_pb2.ServerInfo, common_pb2.Refusal,
             model_pb2.ImpedanceModel]
#: examples per property: modest for CI; VILC_HYPOTHESIS_EXAMPLES=5000 for a long search
EXAMPLES = int(os.environ.get("VILC_HYPOTHESIS_EXAMPLES", "60"))
FAST = settings(max_examples=EXAMPLES, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
PANDA = description.panda()
CTX = build.BuildContext(PANDA, config_mod.load())

HOSTILE_FLOATS = st.one_of(st.floats(-3.0, 3.0), st.sampled_from([0.0, -0.0, 1.0, 1e-300, 1e308, -1e308, math.inf,
                                                                   -math.inf, math.nan, 5e3]), st.floats())
FINITE_FLOATS = st.floats(allow_nan=False)
#: lengths a repeated field gets: the sizes the protocol uses, and some it does not
LENGTHS = st.sampled_from([0, 1, 2, 3, 4, 6, 7, 8, 12, 36])
_INT_RANGES = {
    F.TYPE_INT32: (-(1 << 31), (1 << 31) - 1), F.TYPE_SINT32: (-(1 << 31), (1 << 31) - 1),
    F.TYPE_SFIXED32: (-(1 << 31), (1 << 31) - 1), F.TYPE_UINT32: (0, (1 << 32) - 1), F.TYPE_FIXED32: (0, (1 << 32) - 1),
    F.TYPE_INT64: (-(1 << 63), (1 << 63) - 1), F.TYPE_SINT64: (-(1 << 63), (1 << 63) - 1),
    F.TYPE_SFIXED64: (-(1 << 63), (1 << 63) - 1), F.TYPE_UINT64: (0, (1 << 64) - 1), F.TYPE_FIXED64: (0, (1 << 64) - 1),
}


def _int(lo: int, hi: int):
    return st.one_of(st.integers(lo, hi), st.sampled_from([lo, hi, 0, 1, min(hi, 7)]))


def _scalar(f, floats):
    if f.type in (F.TYPE_DOUBLE, F.TYPE_FLOAT):
        return floats if f.type == F.TYPE_DOUBLE else st.floats(width=32, allow_nan=floats is not FINITE_FLOATS)
    if f.type in _INT_RANGES:
        return _int(*_INT_RANGES[f.type])
    if f.type == F.TYPE_BOOL:
        return st.booleans()
    if f.type == F.TYPE_STRING:
        return st.text(max_size=12)
    if f.type == F.TYPE_BYTES:
        return st.binary(max_size=12)
    if f.type == F.TYPE_ENUM:  # open enums: an unknown value is a valid encoding
        return st.one_of(st.sampled_from([e.number for e in f.enum_type.values]), st.integers(-3, 40))
    raise AssertionError(f"unhandled field type {f.type}")  # pragma: no cover


@st.composite
def messages(draw, desc, depth: int = 0, floats=HOSTILE_FLOATS):
    """A message of ``desc`` with fields set at random (nested up to depth 3, oneofs: one member or none)."""
    msg = message_factory.GetMessageClass(desc)()
    fields = [f for f in desc.fields if f.containing_oneof is None]
    for oneof in desc.oneofs:
        choice = draw(st.sampled_from([None, *oneof.fields]))
        if choice is not None:
            fields.append(choice)
    for f in fields:
        if f.name == "protocol_version":
            continue
        if f.message_type is not None:
            if depth >= 3:
                continue
            if f.is_repeated:
                for _ in range(draw(st.integers(0, 2))):
                    getattr(msg, f.name).add().CopyFrom(draw(messages(f.message_type, depth + 1, floats)))
            elif draw(st.booleans()) or f.containing_oneof is not None:
                getattr(msg, f.name).CopyFrom(draw(messages(f.message_type, depth + 1, floats)))
            continue
        if f.is_repeated:
            n = draw(LENGTHS)
            getattr(msg, f.name).extend(draw(st.lists(_scalar(f, floats), min_size=n, max_size=n)))
        elif draw(st.booleans()) or f.containing_oneof is not None:
            setattr(msg, f.name, draw(_scalar(f, floats)))
    return msg


def _valid_bytes():
    return st.sampled_from(TOP_LEVEL).flatmap(lambda cls: messages(cls.DESCRIPTOR).map(
        lambda m: (cls, codec.encode(m))))


# ------------------------------------------------------------------------------ codec
@FAST
@given(st.sampled_from(TOP_LEVEL).flatmap(lambda cls: messages(cls.DESCRIPTOR, floats=FINITE_FLOATS)))
def test_every_message_round_trips_through_the_codec(msg):
    data = codec.encode(msg)
    assert codec.decode(type(msg), data) == msg


@FAST
@given(st.sampled_from(TOP_LEVEL), st.binary(max_size=600))
def test_decoding_arbitrary_bytes_gives_a_message_or_a_codec_error(cls, data):
    try:
        msg = codec.decode(cls, data)
    except codec.CodecError:
        return
    assert msg.protocol_version == codec.PROTOCOL_VERSION


@FAST
@given(_valid_bytes(), st.data())
def test_truncated_and_bit_flipped_messages_give_a_message_or_a_codec_error(cls_data, data):
    cls, raw = cls_data
    raw = bytearray(raw)
    if raw and data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    for _ in range(data.draw(st.integers(0, 4))):
        if raw:
            i = data.draw(st.integers(0, len(raw) - 1))
            raw[i] ^= 1 << data.draw(st.integers(0, 7))
    try:
        codec.decode(cls, bytes(raw))
    except codec.CodecError:
        pass


# ------------------------------------------------------------------------------ validators
def _refused_or(fn, *args):
    try:
        return fn(*args)
    except Refusal as r:
        assert isinstance(r.field, str) and r.reason
        return None


@FAST
@given(st.lists(HOSTILE_FLOATS, max_size=40), st.sampled_from([1, 3, 4, 6, 7, (6, 36)]))
def test_vector_validators_return_finite_values_or_refuse(values, n):
    out = _refused_or(v.vector, "x", values, n)
    if out is not None:
        assert np.all(np.isfinite(out))
    for fn, args in ((v.quaternion, ("q", values)), (v.matrix6, ("K", values)), (v.joints, ("q", values, PANDA)),
                     (v.position, ("p", values)), (v.wrench, ("w", values)), (v.twist, ("t", values)),
                     (v.joint_velocities, ("dq", values, PANDA)), (v.joint_torques, ("tau", values, PANDA)),
                     (v.per_joint, ("k", values, PANDA, 1.0))):
        out = _refused_or(fn, *args)
        if out is not None:
            a = out[0] if isinstance(out, tuple) else out
            assert np.all(np.isfinite(a))


@FAST
@given(HOSTILE_FLOATS)
def test_scalar_validators_return_finite_values_or_refuse(x):
    for fn, args in ((v.finite_number, ("x", x)), (v.positive, ("x", x)), (v.non_negative, ("x", x)),
                     (v.duration, ("d", x)), (v.at_most, ("x", x, 10.0)), (v.in_range, ("x", x, 0.0, 1.0))):
        out = _refused_or(fn, *args)
        assert out is None or math.isfinite(out)


@FAST
@given(messages(robot_pb2.RobotRequest.DESCRIPTOR))
def test_gripper_requests_are_checked_or_refused(req):
    which = req.WhichOneof("op")
    if which is None:
        return
    if _refused_or(check_gripper, which, req, PANDA) is None and which in ("gripper_move", "gripper_grasp"):
        try:
            check_gripper(which, req, PANDA)
        except Refusal:
            return
        m = getattr(req, which)
        assert 0 <= m.width <= PANDA.gripper_max_width and 0 < m.speed <= 0.2


# ------------------------------------------------------------------------------ skills and streams
@settings(max_examples=EXAMPLES + 20, deadline=1000, suppress_health_check=[HealthCheck.too_slow])
@given(messages(skill_pb2.SkillRequest.DESCRIPTOR))
def test_build_returns_a_spec_or_refuses_and_is_quick(req):
    t0 = time.perf_counter()
    try:
        spec = build.build(req, CTX)
    except Refusal as r:
        assert r.field.startswith("start") and r.reason
    else:
        assert isinstance(spec, build.SkillSpec)
    assert time.perf_counter() - t0 < 0.5


def _valid_requests() -> list[skill_pb2.SkillRequest]:
    pose = common_pb2.Pose(position=[0.4, 0.0, 0.4], quaternion=[0.0, 1.0, 0.0, 0.0])
    cart = skill_pb2.CartesianImpedance(stiffness=[800] * 3 + [30] * 3, damping_ratio=0.9,
                                        nullspace=skill_pb2.NullSpace(stiffness=[10.0]))
    reqs = [
        skill_pb2.SkillRequest(min_jerk_joints=skill_pb2.MinJerkJoints(q_goal=list(PANDA.home), duration=1.0),
                               joint_impedance=skill_pb2.JointImpedance()),
        skill_pb2.SkillRequest(min_jerk_pose=skill_pb2.MinJerkPose(goal=pose, duration=2.0), cartesian_impedance=cart),
        skill_pb2.SkillRequest(pose_playback=skill_pb2.PosePlayback(rate_hz=100, positions=[0.4, 0, 0.4] * 3,
                                                                    quaternions=[0, 1, 0, 0] * 3), cartesian_impedance=cart),
        skill_pb2.SkillRequest(pose_stream=skill_pb2.PoseStream(), cartesian_impedance=cart),
    ]
    reqs[1].termination.any.items.add().contact.wrench.extend([0, 0, 10, 0, 0, 0])
    reqs[1].termination.any.items.add().time.buffer_s = 1.0
    for r in reqs:
        build.build(r, CTX)  # valid as they stand
    return reqs


VALID = _valid_requests()


@settings(max_examples=EXAMPLES + 20, deadline=1000, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(VALID), messages(skill_pb2.SkillRequest.DESCRIPTOR))
def test_build_of_a_valid_request_with_hostile_fields_merged_in_returns_a_spec_or_refuses(base, noise):
    req = skill_pb2.SkillRequest()
    req.CopyFrom(base)
    req.MergeFrom(noise)  # near-valid requests: most fields sane, some hostile
    test_build_returns_a_spec_or_refuses_and_is_quick.hypothesis.inner_test(req)


def _streaming_skills() -> list[Skill]:
    pose = skill_pb2.SkillRequest(pose_stream=skill_pb2.PoseStream(velocity_feedforward=True),
                                  cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[500] * 6, variable=True))
    pose.termination.walls.lower.extend([-1, -1, 0])
    pose.termination.walls.upper.extend([1, 1, 1.5])
    joint = skill_pb2.SkillRequest(joint_stream=skill_pb2.JointStream(velocity_feedforward=True),
                                   joint_impedance=skill_pb2.JointImpedance())
    torque = skill_pb2.SkillRequest(hold=skill_pb2.Hold(), torque=skill_pb2.TorquePassThrough())
    return [Skill(i + 1, build.build(r, CTX)) for i, r in enumerate((pose, joint, torque))]


SKILLS = _streaming_skills()
ARM = (np.array([0.3, 0.0, 0.5]), geometry.quat_to_matrix(np.array([0.0, 1.0, 0.0, 0.0])))


@FAST
@given(messages(stream_pb2.StreamTarget.DESCRIPTOR), st.sampled_from(SKILLS), st.sampled_from(["clip", "refuse"]))
def test_to_sample_returns_a_finite_sample_or_refuses(msg, skill, mode):
    msg.skill_id = skill.id
    inbox = Inbox()
    gate = StreamGate(config_mod.StreamGateConfig(mode=mode), lambda: (ARM[0].copy(), ARM[1].copy()))
    sample = _refused_or(to_sample, msg, skill, PANDA, inbox, gate)
    if sample is None:
        return
    for name in ("position", "rotation", "twist", "q", "dq", "stiffness", "damping", "tau"):
        value = getattr(sample, name)
        assert value is None or np.all(np.isfinite(value))
    if sample.q is not None:
        assert np.all(sample.q >= PANDA.q_min) and np.all(sample.q <= PANDA.q_max)
    if sample.position is not None:  # the gate kept it within the lead of the measured pose
        assert np.linalg.norm(sample.position - ARM[0]) <= 0.1 + 1e-9


def _pose_stream_request() -> skill_pb2.SkillRequest:
    return skill_pb2.SkillRequest(pose_stream=skill_pb2.PoseStream(velocity_feedforward=True),
                                  cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[500] * 6, variable=True))


@pytest.fixture(scope="module")
def harness():
    """An in-process engine (MuJoCo backend, no network)."""
    from tests.unit.harness import Harness

    return Harness()


@FAST
@given(messages(stream_pb2.StreamTarget.DESCRIPTOR), st.sampled_from([0, 1, (1 << 32) - 1, (1 << 63), (1 << 64) - 1]))
def test_whatever_stream_message_arrives_the_tick_never_raises(harness, msg, seq):
    """The probe's crash class: a value the edge accepted that the tick (telemetry included) cannot store."""
    h = harness
    if h.engine.current.id == 0:  # none yet, or a hostile sample ended the last one: stream to a new one
        h.submit(_pose_stream_request())
        h.run(1)
    msg.skill_id = h.engine.current.id
    msg.seq = msg.seq or seq
    inbox = h.engine.inbox
    gate = StreamGate(config_mod.StreamGateConfig(), lambda: (h.model.position.copy(), h.model.rotation.copy()))
    try:
        inbox.offer(to_sample(msg, h.engine.stream_target(msg.skill_id), PANDA, inbox, gate))
    except Refusal:
        inbox.refused += 1
    inbox.arrived(msg.sender, msg.seq)
    h.run(3)  # raises if the tick cannot take it
    cols = codec.state_columns(h.telemetry.history(seconds=0.003))
    assert np.all(np.isfinite(cols["tau_c"])) and np.all(np.abs(cols["tau_c"]) <= PANDA.tau_max + 1e-9)


@pytest.mark.parametrize("cls", [sim_pb2.SimRequest, state_pb2.HistoryRequest])
def test_the_descriptor_strategy_reaches_every_field(cls):
    """A guard on the strategy itself: each field of the request types gets set in some example."""
    seen: set[str] = set()

    # derandomized: a fixed sequence of examples (80 random ones once missed one of SimRequest's 8 fields,
    # body_pose, in a fresh clone's CI), and enough of them to reach every field
    @settings(max_examples=400, deadline=None, derandomize=True, database=None)
    @given(messages(cls.DESCRIPTOR))
    def collect(msg):
        seen.update(f.name for f, _ in msg.ListFields())

    collect()
    assert seen >= {f.name for f in cls.DESCRIPTOR.fields if f.name != "protocol_version"}
