"""Stream messages → validated samples for the running skill (newest wins).

Called on the network thread for every message; a message is refused — counted, and reported on the
status key at most once per reason per 100 ms — when it is for another skill, carries a field the
running skill does not take, a ``seq`` not above the last one accepted from its sender, or a value
that is not finite, not unit, not positive semi-definite, negative, beyond a joint's hard limit, or
outside the skill's virtual walls. Then the target gate (:class:`StreamGate`, franka-node's and
franky's): a streamed pose may move at most ``max_jump`` from the previous target and lead the
measured pose by at most ``max_lead``, clipped onto the limit or refused (``stream_gate.mode``),
each counted in the state. Stiffness or damping above the safety bounds is not refused: the safety
layer clips it and counts the clip.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from vilc.protocol import limits, stream_pb2
from vilc.server.bounded import LRU
from vilc.server.config import StreamGateConfig
from vilc.server.description import RobotDescription
from vilc.server.errors import Refusal
from vilc.server.skills import validate as v
from vilc.server.skills.base import StreamSample
from vilc.server.skills.engine import IDLE_ID, Inbox, Skill

FIELDS = ("pose", "twist", "q", "dq", "stiffness", "damping", "tau", "pose_offset")


def present_fields(msg: stream_pb2.StreamTarget) -> list[str]:
    """The StreamTarget fields a message sets (of :data:`FIELDS`)."""
    out = []
    if msg.HasField("pose"):
        out.append("pose")
    for name in FIELDS[1:]:
        if len(getattr(msg, name)):
            out.append(name)
    return out


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """The angle [rad] of the rotation from ``R_a`` to ``R_b``, in [0, pi]."""
    c = (float(np.vdot(R_a, R_b)) - 1.0) / 2.0  # (trace(R_a^T R_b) - 1) / 2
    return math.acos(max(-1.0, min(1.0, c)))


def clip_pose(p_ref: np.ndarray, R_ref: np.ndarray, p: np.ndarray, R: np.ndarray, max_m: float,
              max_rad: float) -> tuple[np.ndarray, np.ndarray, bool, bool]:
    """``(p, R)`` moved toward ``(p_ref, R_ref)`` until within ``max_m`` [m] and ``max_rad`` [rad]
    of it (along the straight line and the geodesic); and whether each part was clipped."""
    d = p - p_ref
    dist2 = float(d @ d)
    clip_p = dist2 > max_m * max_m
    if clip_p:
        p = p_ref + d * (max_m / math.sqrt(dist2))
    # cos(angle) below cos(max_rad) means beyond it: no acos unless needed
    cos_angle = (float(np.vdot(R_ref, R)) - 1.0) / 2.0
    clip_r = cos_angle < math.cos(max_rad)
    if clip_r:
        angle = rotation_angle(R_ref, R)
        R = R_ref @ pin.exp3(pin.log3(R_ref.T @ R) * (max_rad / angle))
    return p, R, clip_p, clip_r


class StreamGate:
    """Limits on a streamed pose target relative to the previous one and to the measured pose.

    ``measured()`` gives the arm's pose now, ``(position (3,), rotation (3, 3))``. Used by one thread
    (the stream thread); the previous target is kept for the skill it belongs to only.
    """

    def __init__(self, cfg: StreamGateConfig, measured: Callable[[], tuple[np.ndarray, np.ndarray]]) -> None:
        self.cfg = cfg
        self.measured = measured
        self._prev: tuple[int, np.ndarray, np.ndarray] | None = None

    def check(self, skill_id: int, p: np.ndarray, R: np.ndarray, inbox: Inbox) -> tuple[np.ndarray, np.ndarray]:
        """The pose to use (clipped in "clip" mode); Refusal in "refuse" mode. Counts in ``inbox``."""
        cfg = self.cfg
        prev = self._prev
        if prev is not None and prev[0] == skill_id:
            p, R = self._limit(prev[1], prev[2], p, R, cfg.max_jump_m, cfg.max_jump_rad, inbox, "jump",
                               "from the previous target", "send targets closer together")
        p_arm, R_arm = self.measured()
        return self._limit(p_arm, R_arm, p, R, cfg.max_lead_m, cfg.max_lead_rad, inbox, "lead",
                           "from the arm's measured pose", "stream targets near where the arm is")

    def _limit(self, p_ref: np.ndarray, R_ref: np.ndarray, p: np.ndarray, R: np.ndarray, max_m: float, max_rad: float,
               inbox: Inbox, kind: str, where: str, advice: str) -> tuple[np.ndarray, np.ndarray]:
        """``(p, R)`` within the limits of ``(p_ref, R_ref)``, clipped or refused; counted as ``inbox.<kind>``."""
        q, Rq, cp, cr = clip_pose(p_ref, R_ref, p, R, max_m, max_rad)
        if not (cp or cr):
            return p, R
        setattr(inbox, kind, getattr(inbox, kind) + 1)
        key = f"max_{kind}"
        if self.cfg.mode == "refuse":
            if cp:
                field, off, limit, unit = "pose.position", float(np.linalg.norm(p - p_ref)), max_m, "m"
            else:
                field, off, limit, unit = "pose.quaternion", rotation_angle(R_ref, R), max_rad, "rad"
            raise Refusal(field, f"is {off:.3f} {unit} {where}; the limit (stream_gate.{key}_{unit}) is "
                                 f"{limit} {unit}: {advice}")
        return q, Rq

    def accepted(self, skill_id: int, p: np.ndarray, R: np.ndarray) -> None:
        """Remember the pose the running skill ``skill_id`` was given: position [m] (3,), rotation (3, 3)."""
        self._prev = (skill_id, p, R)


def to_sample(msg: stream_pb2.StreamTarget, skill: Skill, desc: RobotDescription, inbox: Inbox | None = None,
              gate: StreamGate | None = None) -> StreamSample:
    """Validate ``msg`` for the running ``skill``; raise Refusal naming the field. With ``inbox``, a
    ``seq`` not above the sender's last accepted one is refused (and counted); with ``gate``, a pose
    goes through the target gate."""
    if skill.id == IDLE_ID:
        raise Refusal("skill_id", f"no skill is running (message for skill {msg.skill_id}); start a streaming skill first")
    if msg.skill_id != skill.id:
        raise Refusal("skill_id", f"skill {msg.skill_id} is not running (skill {skill.id} '{skill.name}' is)")
    fields = present_fields(msg)
    if not fields:
        raise Refusal("", "the message carries no target (pose, twist, q, dq, stiffness, damping, tau or pose_offset)")
    accepted = skill.spec.stream_fields
    for f in fields:
        if f not in accepted:
            takes = ", ".join(sorted(accepted)) or "nothing (it does not stream)"
            raise Refusal(f, f"skill {skill.id} '{skill.name}' does not take {f}; it takes: {takes}")
    if msg.seq == 0:
        raise Refusal("seq", "must start at 1 and increase per sender")
    if inbox is not None:
        last = inbox.accepted_seq.get(msg.sender, 0)
        if msg.seq <= last:
            inbox.stale += 1
            raise Refusal("seq", f"{msg.seq} is not above {last}, the last one accepted from sender {msg.sender:x}: "
                                 "a replayed or reordered message")
    s = StreamSample(msg.skill_id, msg.sender, msg.seq, v.finite_number("sent_time", msg.sent_time))
    if "pose" in fields:
        p, R = v.pose("pose", msg.pose)
        for wall in skill.spec.walls:  # what was asked; a clip below stays inside (the boxes are convex)
            if not wall.contains(p):
                raise Refusal("pose.position", f"{np.round(p, 4).tolist()} is outside the skill's virtual walls")
        if gate is not None:
            p, R = gate.check(skill.id, p, R, inbox if inbox is not None else Inbox())
        s.position, s.rotation = p, R
    if "twist" in fields:
        s.twist = v.twist("twist", msg.twist)
    if "q" in fields:
        s.q = v.joints("q", msg.q, desc)
    if "dq" in fields:
        s.dq = v.joint_velocities("dq", msg.dq, desc)
    if "stiffness" in fields:
        s.stiffness, s.stiffness_diagonal = v.matrix6("stiffness", msg.stiffness)
    if "damping" in fields:
        if "stiffness" not in fields:
            raise Refusal("damping", "is only taken together with a stiffness")
        s.damping, diag = v.matrix6("damping", msg.damping)
        s.stiffness_diagonal = s.stiffness_diagonal and diag
    if "tau" in fields:
        s.tau = v.joint_torques("tau", msg.tau, desc)
    if "pose_offset" in fields:
        s.pose_offset = v.vector("pose_offset", msg.pose_offset, 3, lower=-limits.MAX_POSE_OFFSET_M,
                                 upper=limits.MAX_POSE_OFFSET_M)
    if gate is not None and s.position is not None and s.rotation is not None:  # a pose: both or neither
        gate.accepted(skill.id, s.position, s.rotation)
    return s


_NUMBERS = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|nan|inf")


def notice_key(field: str, reason: str) -> str:
    """What a notice is rate-limited by: the field and the reason with its numbers left out, so that a
    flood of messages that differ only in their values (a seq, a position) counts as one reason."""
    return field + "|" + _NUMBERS.sub("#", reason)[:80]


class NoticeLimiter:
    """At most one notice per reason per ``interval_s``, for the ``limits.MAX_NOTICE_KEYS`` reasons
    seen most recently (a reason quotes the sender's values, so there is no end to distinct ones)."""

    def __init__(self, interval_s: float = 0.1, cap: int = limits.MAX_NOTICE_KEYS) -> None:
        self.interval_s = interval_s
        self._last: LRU[str, float] = LRU(cap)

    def allow(self, key: str) -> bool:
        """Whether a notice for reason ``key`` may go out now (and, if so, count it as sent)."""
        now = time.monotonic()
        if now - self._last.get(key, -1e9) >= self.interval_s:
            self._last.set(key, now)
            return True
        return False

    def __len__(self) -> int:
        return len(self._last)
