"""One shape for every refusal: an error reply carrying a ``Refusal``, field then reason, on both sides.
A normal reply always means granted: no reply type has a flag, a field or a reason of its own."""

from __future__ import annotations

import types

import pytest

from vilc.client.errors import NotInControl, ProtocolError, Refused
from vilc.client.transport import decode_reply, raise_refusal
from vilc.protocol import codec, keys, lease_pb2, robot_pb2, sim_pb2, skill_pb2
from vilc.server.errors import Refusal
from vilc.server.ratelimit import Admission
from vilc.server.transport import ServerTransport

REPLIES = [skill_pb2.SkillReply, sim_pb2.SimReply, robot_pb2.RobotReply, lease_pb2.LeaseReply]


@pytest.mark.parametrize("cls", REPLIES, ids=lambda c: c.DESCRIPTOR.name)
def test_no_reply_type_carries_a_refusal_of_its_own(cls):
    fields = set(cls.DESCRIPTOR.fields_by_name)
    assert not fields & {"accepted", "ok", "granted", "field", "reason"}, fields
    granted = cls()  # an empty reply is a granted one (encode stamps its protocol_version)
    assert decode_reply(cls, codec.encode(granted), "a reply") == granted


def test_an_error_reply_carries_field_then_reason_and_the_lease_is_not_in_control():
    server_side = Refusal("start.min_jerk_joints.duration", "-1 is not a positive duration")
    payload = codec.refusal_bytes(server_side.field, server_side.reason)
    with pytest.raises(Refused) as err:
        raise_refusal("vilc/panda/skill", payload)
    assert type(err.value) is Refused
    assert (err.value.field, err.value.reason) == (server_side.field, server_side.reason)
    assert str(err.value) == "refused: start.min_jerk_joints.duration: -1 is not a positive duration"
    with pytest.raises(NotInControl, match="held by ws1"):
        raise_refusal("vilc/panda/lease", codec.refusal_bytes("lease", "held by ws1"))
    with pytest.raises(ProtocolError, match="not a vilc Refusal"):
        raise_refusal("vilc/panda/sim/step", b"Timeout")
    with pytest.raises(ProtocolError):
        decode_reply(sim_pb2.SimReply, b"\xff\xff", "sim reply")


class _Payload(bytes):
    def to_bytes(self) -> bytes:
        return bytes(self)


class _Query:
    """What the server transport touches of a Zenoh query: what it answered, and how."""

    def __init__(self, payload: bytes = b"", key: str = "vilc/panda/robot") -> None:
        self.payload = _Payload(payload)
        self.key_expr = key
        self.attachment = self.source_info = None
        self.answers: list[tuple[str, bytes]] = []

    def reply(self, key, data: bytes) -> None:
        self.answers.append(("ok", data))

    def reply_err(self, data: bytes) -> None:
        self.answers.append(("err", data))

    def drop(self) -> None:
        pass


def _transport(**handlers) -> ServerTransport:
    """A ServerTransport without a session: its answering code only, replying on the calling thread."""
    t = object.__new__(ServerTransport)
    t.admission = Admission(keys.Keys("panda").root)
    t.handlers = types.SimpleNamespace(**handlers)
    t.reply_here = True
    return t


def _client_side(answer: tuple[str, bytes]) -> Refused:
    kind, data = answer
    assert kind == "err"
    with pytest.raises(Refused) as err:
        raise_refusal("vilc/panda/x", data)
    return err.value


def test_every_handler_path_sends_a_refusal_as_an_error_reply():
    def refuses_now(payload, client):
        raise Refusal("start.controller", "is not set")

    q = _Query(key="vilc/panda/skill")
    _transport(skill=refuses_now)._on_skill(q)
    r = _client_side(q.answers[0])
    assert (r.field, r.reason) == ("start.controller", "is not set")

    def refuses_later(payload, reply, client):  # a deferred handler hands its Refusal to the reply
        reply(Refusal("gripper_move.speed", "is below the slowest"))

    def raises_before_answering(payload, reply, client):
        raise Refusal("lease", "robot 'panda' is commanded by host ws1")

    def grants(payload, reply, client):
        reply(codec.encode(robot_pb2.RobotReply(gripper_width=0.04)))

    for handler, field in ((refuses_later, "gripper_move.speed"), (raises_before_answering, "lease")):
        q = _Query()
        _transport(robot=handler)._on_robot(q)
        assert len(q.answers) == 1
        assert _client_side(q.answers[0]).field == field
    assert isinstance(_client_side(q.answers[0]), NotInControl)
    q = _Query()
    _transport(robot=grants)._on_robot(q)
    assert q.answers[0][0] == "ok"
    assert decode_reply(robot_pb2.RobotReply, q.answers[0][1], "robot reply").gripper_width == 0.04
