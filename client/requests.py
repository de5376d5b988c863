"""Pure request builders: keyword arguments → ``SkillRequest``, testable without a server.

:func:`skill_request` is the generic one: it puts each part's message into its member of the
request — a built-in message (``skill_pb2.MinJerkJoints``, ``skill_pb2.JointImpedance``, ...) into its
``oneof`` member, any other message (a server extension's, ``docs/adding_a_controller.md``) packed
into ``custom_trajectory`` / ``custom_controller``::

    req = skill_request(skill_pb2.Hold(), my_pb2.MySpring(q=q, stiffness=50), TimeLimit(2.0))
    arm.run_skill(req)
"""

from __future__ import annotations

from google.protobuf.message import Message

from vilc.client.terminations import Termination
from vilc.protocol import skill_pb2

__all__ = ["skill_request", "termination_proto"]


def _members(oneof: str) -> dict[str, str]:
    """Message full name → member name, for the ``SkillRequest`` oneof ``oneof``."""
    fields = skill_pb2.SkillRequest.DESCRIPTOR.oneofs_by_name[oneof].fields
    return {f.message_type.full_name: f.name for f in fields if f.message_type.full_name != "google.protobuf.Any"}


_TRAJECTORIES = _members("trajectory")
_CONTROLLERS = _members("controller")


def _place(req: skill_pb2.SkillRequest, msg: Message, members: dict[str, str], custom: str) -> None:
    member = members.get(msg.DESCRIPTOR.full_name)
    if member is not None:
        getattr(req, member).CopyFrom(msg)
    else:
        getattr(req, custom).Pack(msg)


def termination_proto(termination: Termination | skill_pb2.Termination | Message) -> skill_pb2.Termination:
    """A client :class:`~vilc.client.terminations.Termination`, a ``skill_pb2.Termination``, or an
    extension's termination message (packed into ``Termination.custom``) as a ``skill_pb2.Termination``."""
    if isinstance(termination, Termination):
        return termination.to_proto()
    if isinstance(termination, skill_pb2.Termination):
        return termination
    out = skill_pb2.Termination()
    out.custom.Pack(termination)
    return out


def skill_request(trajectory: Message, controller: Message,
                  termination: Termination | skill_pb2.Termination | Message | None = None, *,
                  name: str = "") -> skill_pb2.SkillRequest:
    """A ``SkillRequest`` of a trajectory generator's message, a feedback controller's message and an
    optional termination (None: the server's default — the time limit of a timed generator plus
    0.5 s, the stream timeout of a streaming one). ``name`` labels it in logs and recordings."""
    req = skill_pb2.SkillRequest(name=name)
    _place(req, trajectory, _TRAJECTORIES, "custom_trajectory")
    _place(req, controller, _CONTROLLERS, "custom_controller")
    if termination is not None:
        req.termination.CopyFrom(termination_proto(termination))
    return req
