"""One shape for every refusal: each reply type's flag, then field and reason, in that order on both sides."""

from __future__ import annotations

import pytest

from vilc.client.errors import NotInControl, ProtocolError, Refused
from vilc.client.transport import decode_reply, raise_refusal
from vilc.protocol import codec, common_pb2, lease_pb2, robot_pb2, sim_pb2, skill_pb2
from vilc.server.errors import Refusal


@pytest.mark.parametrize("cls", sorted(codec.REPLY_FLAG, key=lambda c: c.DESCRIPTOR.full_name))
def test_every_reply_type_refuses_with_field_then_reason(cls):
    flag = codec.REPLY_FLAG[cls]
    granted = cls(**{flag: True})
    assert codec.refusal_of(granted) is None
    assert decode_reply(cls, codec.encode(granted), "a reply") == granted
    refused = cls(field="start.min_jerk_joints.duration", reason="-1 is not a positive duration")
    assert codec.refusal_of(refused) == ("start.min_jerk_joints.duration", "-1 is not a positive duration")
    with pytest.raises(Refused) as err:
        decode_reply(cls, codec.encode(refused), "a reply")
    assert (err.value.field, err.value.reason) == ("start.min_jerk_joints.duration", "-1 is not a positive duration")
    assert str(err.value) == "refused: start.min_jerk_joints.duration: -1 is not a positive duration"


def test_the_reply_types_are_the_ones_with_a_flag():
    assert set(codec.REPLY_FLAG) == {skill_pb2.SkillReply, sim_pb2.SimReply, robot_pb2.RobotReply, lease_pb2.LeaseReply}


def test_an_error_reply_carries_the_same_refusal_and_the_lease_is_not_in_control():
    server_side = Refusal("seconds", "-1.0 is negative; it must be >= 0")
    payload = codec.refusal_bytes(server_side.field, server_side.reason)
    assert codec.refusal_of(codec.decode(common_pb2.Refusal, payload)) == (server_side.field, server_side.reason)
    with pytest.raises(Refused) as err:
        raise_refusal("vilc/panda/history", payload)
    assert (err.value.field, err.value.reason) == (server_side.field, server_side.reason)
    with pytest.raises(NotInControl):
        decode_reply(lease_pb2.LeaseReply, codec.encode(lease_pb2.LeaseReply(field="lease", reason="held by ws1")), "lease")
    with pytest.raises(ProtocolError):
        decode_reply(sim_pb2.SimReply, b"\xff\xff", "sim reply")
