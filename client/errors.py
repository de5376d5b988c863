"""The client's exceptions — one small family; each message says what to do next."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from vilc.client.state import SkillResult


class VilcError(Exception):
    """Base of every vilc.client exception."""


class Refused(VilcError):
    """The server refused a request; ``field`` names what was wrong and ``reason`` why."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"refused: {field}: {reason}" if field else f"refused: {reason}")
        self.field = field
        self.reason = reason


class NotInControl(Refused):
    """Another client holds the robot's commander lease; ``reason`` names it (host, pid, since when)
    and says how to take over (``arm.take_control(force=True)``)."""


def refusal(field: str, reason: str) -> Refused:
    """The exception for a server's refusal of ``field`` for ``reason``: :class:`NotInControl` for the
    lease, else :class:`Refused`."""
    return NotInControl(field, reason) if field == "lease" else Refused(field, reason)


class Timeout(VilcError):
    """Something did not happen in time (a reply, a skill's end)."""


class ServerGone(VilcError):
    """No server answers for this robot (never started, stopped, or the connection was lost)."""


class ProtocolError(VilcError):
    """Bytes from the server that are not a valid vilc message of this version."""


class SkillFailed(VilcError):
    """A skill ended in failure (safety, a robot error); ``result`` has the reason and detail."""

    def __init__(self, result: SkillResult) -> None:
        super().__init__(f"skill {result.skill_id} '{result.name}' failed: {result.reason}: {result.detail}")
        self.result = result
