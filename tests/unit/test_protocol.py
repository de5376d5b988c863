"""The protocol: golden encodings both ways, the fixed State layout, version and size checks,
and that the generated code matches the .proto files."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from tests.golden import samples as golden
from vilc.protocol import codec, common_pb2, skill_pb2, state_pb2, stream_pb2
from vilc.protocol.keys import Keys, check_endpoint, check_robot_name, session_config


def _golden() -> dict:
    return json.loads(golden.GOLDEN.read_text())


@pytest.mark.parametrize("name", sorted(golden.samples()))
def test_sample_encodes_to_golden_bytes(name):
    msg = golden.samples()[name]
    assert codec.encode(msg).hex() == _golden()[name]["hex"]


@pytest.mark.parametrize("name", sorted(golden.samples()))
def test_golden_bytes_decode_to_sample(name):
    expected = golden.samples()[name]
    expected.protocol_version = codec.PROTOCOL_VERSION
    entry = _golden()[name]
    assert entry["type"] == expected.DESCRIPTOR.full_name
    assert codec.decode(type(expected), bytes.fromhex(entry["hex"])) == expected


def test_state_encoder_is_byte_identical_to_protobuf():
    rng = np.random.default_rng(3)
    enc = codec.StateEncoder()
    for _ in range(20):
        for name, view in enc.views.items():
            if name == "protocol_version":
                continue
            if view.dtype.kind == "f":
                view[:] = rng.normal(size=view.size) * 10.0 ** rng.integers(-6, 6)
            elif name == "skill_state":
                view[0] = rng.integers(0, 7)
            else:
                view[:] = rng.integers(0, np.iinfo(view.dtype).max, size=view.size, dtype=view.dtype)
        data = enc.tobytes()
        msg = codec.decode(state_pb2.State, data)
        assert msg.SerializeToString() == data
        assert np.array_equal(np.asarray(msg.q), enc.q)
        assert msg.seq == int(enc.seq[0])
        assert msg.safety.torque_rate == int(enc.safety_torque_rate[0])


def test_state_columns_equal_protobuf_decoding():
    enc = codec.StateEncoder()
    records = []
    for i in range(5):
        enc.seq[0] = 100 + i
        enc.q[:] = np.arange(7) * i
        enc.K[:] = i
        records.append(enc.u8.copy())
    recs = np.stack(records)
    cols = codec.state_columns(recs)
    assert cols["seq"].tolist() == [100, 101, 102, 103, 104]
    assert np.array_equal(cols["q"][3], np.arange(7) * 3.0)
    assert cols["K"].shape == (5, 36)
    batch = codec.state_batch(recs)
    decoded = codec.decode(state_pb2.StateBatch, batch)
    assert [s.seq for s in decoded.states] == [100, 101, 102, 103, 104]
    assert np.array_equal(codec.state_batch_records(batch), recs)


def test_state_batch_of_foreign_states_is_reencoded():
    batch = state_pb2.StateBatch(states=[state_pb2.State(protocol_version=1, seq=5, q=[1.0] * 7)])
    recs = codec.state_batch_records(codec.encode(batch))
    cols = codec.state_columns(recs)
    assert cols["seq"].tolist() == [5] and cols["q"][0].tolist() == [1.0] * 7


def test_decode_refuses_wrong_version_missing_version_garbage_and_size():
    cmd = skill_pb2.SkillCommand(protocol_version=99, stop=skill_pb2.StopSkill())
    with pytest.raises(codec.CodecError, match=f"protocol_version 99 is not this side's version {codec.PROTOCOL_VERSION}"):
        codec.decode(skill_pb2.SkillCommand, cmd.SerializeToString())
    with pytest.raises(codec.CodecError, match="protocol_version is missing"):
        codec.decode(skill_pb2.SkillCommand, skill_pb2.SkillCommand(stop=skill_pb2.StopSkill()).SerializeToString())
    with pytest.raises(codec.CodecError, match="not a valid vilc.SkillCommand"):
        codec.decode(skill_pb2.SkillCommand, b"\xff\xff\xff\xff\x0f garbage")
    with pytest.raises(codec.CodecError, match="over the 4096-byte limit"):
        codec.decode(stream_pb2.StreamTarget, b"\x00" * 5000)


def test_encode_stamps_version_and_refuses_non_top_level():
    msg = skill_pb2.SkillReply(skill_id=7)
    assert codec.decode(skill_pb2.SkillReply, codec.encode(msg)) == skill_pb2.SkillReply(protocol_version=codec.PROTOCOL_VERSION, skill_id=7)
    with pytest.raises(TypeError, match="not a top-level vilc message"):
        codec.encode(common_pb2.Pose())


def test_keys_and_loopback_only():
    k = Keys("panda")
    assert (k.state, k.skill, k.status, k.stream, k.history) == (
        "vilc/panda/state", "vilc/panda/skill", "vilc/panda/status", "vilc/panda/stream", "vilc/panda/history")
    assert k.sim("step") == "vilc/panda/sim/step" and k.sim_op_of("vilc/panda/sim/reset") == "reset"
    with pytest.raises(ValueError, match="unknown sim op"):
        k.sim("explode")
    with pytest.raises(ValueError, match="not valid"):
        check_robot_name("pan/da")
    with pytest.raises(ValueError, match="not on the loopback interface"):
        check_endpoint("tcp/10.0.0.2:7447")
    conf = session_config(listen=["tcp/127.0.0.1:7447"])
    assert conf["scouting"]["multicast"]["enabled"] is False and conf["scouting"]["gossip"]["enabled"] is False
    assert conf["connect"]["endpoints"] == []


@pytest.mark.skipif(importlib.util.find_spec("grpc_tools") is None, reason="needs grpcio-tools (the test extra)")
def test_generated_code_is_not_stale():
    from vilc.protocol import regen

    assert regen.main(["--check"]) == 0, "generated *_pb2.py are stale: run python -m vilc.protocol.regen"


def test_state_seq_is_read_without_decoding_and_only_from_our_layout():
    enc = codec.StateEncoder()
    enc.seq[0] = 123456789012
    data = enc.tobytes()
    assert codec.state_seq(data) == 123456789012 == state_pb2.State.FromString(data).seq
    assert codec.state_seq(data[:-1]) is None  # truncated
    assert codec.state_seq(b"\x00" + data[1:]) is None  # another version byte
    foreign = state_pb2.State(seq=5, q=[0.0] * 7)
    assert codec.state_seq(codec.encode(foreign)) is None  # a State in another layout: the caller decodes it


def test_a_recording_of_protocol_1_stays_readable_but_the_wire_takes_only_this_version():
    """Version 2 changed only the replies: stored States, statuses and stream targets of version 1 are
    read as they are; on the wire, and for the changed replies, only this side's version is taken."""
    assert codec.PROTOCOL_VERSION == 2
    v1 = state_pb2.State(protocol_version=1, seq=42, q=[0.1] * 7)
    data = v1.SerializeToString()
    with pytest.raises(codec.CodecError, match="protocol_version 1 is not this side's version 2"):
        codec.decode(state_pb2.State, data)
    assert codec.decode(state_pb2.State, data, stored=True).seq == 42
    reply = skill_pb2.SkillReply(protocol_version=1, skill_id=3).SerializeToString()
    with pytest.raises(codec.CodecError, match="protocol_version 1"):
        codec.decode(skill_pb2.SkillReply, reply, stored=True)
    # the fixed layout: a version-1 record matches only where stored versions are allowed
    record = np.frombuffer(codec.StateEncoder().tobytes(), np.uint8).copy()
    old = record.copy()
    old[codec.LAYOUT.version_offset] = 1
    rows = np.stack([record, old])
    assert codec.LAYOUT.matches(rows).tolist() == [True, False]
    assert codec.LAYOUT.matches(rows, codec.STORED_VERSIONS["vilc.State"]).tolist() == [True, True]
    assert codec.LAYOUT.columns(rows)["protocol_version"].tolist() == [2, 1]
