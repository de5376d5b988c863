"""The Zenoh key expressions of a robot, in one place.

============================  =====================================================  ==========================
key                           what                                                   payload
============================  =====================================================  ==========================
``vilc/<robot>/state``        every tick's state, 1 kHz (publication)                ``State``
``vilc/<robot>/skill``        submit or stop a skill (queryable)                     ``SkillCommand`` → ``SkillReply``
``vilc/<robot>/status``       skill status on change, stream notices (publication)   ``StatusUpdate``
``vilc/<robot>/stream``       targets for the running skill (publication)            ``StreamTarget``
``vilc/<robot>/history``      the last seconds of telemetry (queryable)              ``HistoryRequest`` → ``StateBatch``
``vilc/<robot>/info``         where the server comes from (queryable)                → ``ServerInfo``
``vilc/<robot>/alive``        liveliness token held by the server                    —
``vilc/<robot>/lease/<id>``   liveliness token held by the commanding client         —
``vilc/<robot>/robot``        error recovery, the gripper (queryable)                ``RobotRequest`` → ``RobotReply``
``vilc/<robot>/sim/<op>``     simulation only: reset, wrench, body poses, stepping   ``SimRequest`` → ``SimReply``
============================  =====================================================  ==========================
"""

from __future__ import annotations

import re
from dataclasses import dataclass

PREFIX = "vilc"
SIM_OPS = ("reset", "apply_wrench", "clear_wrench", "body_pose", "set_body_pose", "step", "release", "render")

_ROBOT_NAME = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_robot_name(robot: str) -> str:
    """Return ``robot`` if it is a valid single key chunk, else raise ``ValueError`` saying why."""
    if not isinstance(robot, str) or not _ROBOT_NAME.match(robot):
        raise ValueError(
            f"robot name {robot!r} is not valid: use 1-64 letters, digits, '_' or '-' (no '/', '*', '$' or spaces)"
        )
    return robot


@dataclass(frozen=True)
class Keys:
    """All key expressions of one robot."""

    robot: str

    def __post_init__(self) -> None:
        check_robot_name(self.robot)

    @property
    def root(self) -> str:
        return f"{PREFIX}/{self.robot}"

    @property
    def state(self) -> str:
        return f"{self.root}/state"

    @property
    def skill(self) -> str:
        return f"{self.root}/skill"

    @property
    def status(self) -> str:
        return f"{self.root}/status"

    @property
    def stream(self) -> str:
        return f"{self.root}/stream"

    @property
    def history(self) -> str:
        return f"{self.root}/history"

    @property
    def info(self) -> str:
        return f"{self.root}/info"

    @property
    def alive(self) -> str:
        return f"{self.root}/alive"

    @property
    def lease(self) -> str:
        """Prefix of the commanding client's liveliness token ``lease/<client-id>``."""
        return f"{self.root}/lease"

    @property
    def lease_all(self) -> str:
        return f"{self.root}/lease/**"

    @property
    def robot_ops(self) -> str:
        return f"{self.root}/robot"

    @property
    def sim_all(self) -> str:
        return f"{self.root}/sim/**"

    def sim(self, op: str) -> str:
        if op not in SIM_OPS:
            raise ValueError(f"unknown sim op {op!r}; valid: {', '.join(SIM_OPS)}")
        return f"{self.root}/sim/{op}"

    def sim_op_of(self, key: str) -> str | None:
        """The op named by a ``sim/<op>`` key of this robot, or None."""
        prefix = f"{self.root}/sim/"
        if not key.startswith(prefix):
            return None
        op = key[len(prefix):]
        return op if op in SIM_OPS else None


# --------------------------------------------------------------------------- Zenoh session settings
# moved to vilc.protocol.session (modes, TLS, access control); the old names still import from here
from vilc.protocol.session import check_endpoint, session_config  # noqa: E402,F401
