"""Stream messages → validated samples for the running skill (newest wins).

Called on the network thread for every message; a message is refused — counted, and reported on the
status key at most once per reason per 100 ms — when it is for another skill, carries a field the
running skill does not take, or a value that is not finite, not unit, not positive semi-definite,
negative, or outside the skill's virtual walls. Values above the safety bounds are not refused:
the safety layer clips them and counts the clip.
"""

from __future__ import annotations

import time

import numpy as np

from vilc.protocol import stream_pb2
from vilc.server.errors import Refusal
from vilc.server.skills import validate as v
from vilc.server.skills.base import StreamSample
from vilc.server.skills.engine import IDLE_ID, Skill

FIELDS = ("pose", "twist", "q", "dq", "stiffness", "damping", "tau")


def present_fields(msg: stream_pb2.StreamTarget) -> list[str]:
    out = []
    if msg.HasField("pose"):
        out.append("pose")
    for name in ("twist", "q", "dq", "stiffness", "damping", "tau"):
        if len(getattr(msg, name)):
            out.append(name)
    return out


def to_sample(msg: stream_pb2.StreamTarget, skill: Skill, dof: int) -> StreamSample:
    """Validate ``msg`` for the running ``skill``; raise Refusal naming the field."""
    if skill.id == IDLE_ID:
        raise Refusal("skill_id", f"no skill is running (message for skill {msg.skill_id}); start a streaming skill first")
    if msg.skill_id != skill.id:
        raise Refusal("skill_id", f"skill {msg.skill_id} is not running (skill {skill.id} '{skill.name}' is)")
    fields = present_fields(msg)
    if not fields:
        raise Refusal("", "the message carries no target (pose, twist, q, dq, stiffness, damping or tau)")
    accepted = skill.spec.stream_fields
    for f in fields:
        if f not in accepted:
            takes = ", ".join(sorted(accepted)) or "nothing (it does not stream)"
            raise Refusal(f, f"skill {skill.id} '{skill.name}' does not take {f}; it takes: {takes}")
    if msg.seq == 0:
        raise Refusal("seq", "must start at 1 and increase per sender")
    s = StreamSample(msg.skill_id, msg.sender, msg.seq, msg.sent_time)
    if "pose" in fields:
        s.position, s.rotation = v.pose("pose", msg.pose)
        for wall in skill.spec.walls:
            if not wall.contains(s.position):
                raise Refusal("pose.position", f"{np.round(s.position, 4).tolist()} is outside the skill's virtual walls")
    if "twist" in fields:
        s.twist = v.vector("twist", msg.twist, 6)
    if "q" in fields:
        s.q = v.vector("q", msg.q, dof)
    if "dq" in fields:
        s.dq = v.vector("dq", msg.dq, dof)
    if "stiffness" in fields:
        s.stiffness, s.stiffness_diagonal = v.matrix6("stiffness", msg.stiffness)
    if "damping" in fields:
        if "stiffness" not in fields:
            raise Refusal("damping", "is only taken together with a stiffness")
        s.damping, diag = v.matrix6("damping", msg.damping)
        s.stiffness_diagonal = s.stiffness_diagonal and diag
    if "tau" in fields:
        s.tau = v.vector("tau", msg.tau, dof)
    return s


class NoticeLimiter:
    """At most one notice per reason per ``interval_s``; counts what it held back."""

    def __init__(self, interval_s: float = 0.1) -> None:
        self.interval_s = interval_s
        self._last: dict[str, float] = {}

    def allow(self, key: str) -> bool:
        now = time.monotonic()
        if now - self._last.get(key, -1e9) >= self.interval_s:
            self._last[key] = now
            return True
        return False

