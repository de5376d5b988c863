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
``vilc/<robot>/lease``        take or release the commander lease (queryable)        ``LeaseRequest`` → ``LeaseReply``
``vilc/<robot>/lease/<id>``   liveliness token of a commanding client                —
============================  =====================================================  ==========================

A query that is refused, on any queryable, is answered with an error reply carrying a ``Refusal``
(field, then reason); the reply types above mean granted.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

PREFIX = "vilc"
#: where a server listens and a client connects unless told otherwise (loopback only)
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
SIM_OPS = ("reset", "apply_wrench", "clear_wrench", "body_pose", "set_body_pose", "step", "release", "render")

_ROBOT_NAME = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_robot_name(robot: str) -> str:
    """Return ``robot`` if it is a valid single key chunk, else raise ``ValueError`` saying why."""
    if not isinstance(robot, str) or not _ROBOT_NAME.match(robot):
        raise ValueError(
            f"robot name {robot!r} is not valid: use 1-64 letters, digits, '_' or '-' (no '/', '*', '$' or spaces)"
        )
    return robot


# --------------------------------------------------------------------------- client identity
#: ``<host>.<pid>.<zid>``: one per client process and endpoint (every Arm and Sim of a process shares it), with
#: its Zenoh session's id in hex. It is the suffix of the client's lease token and travels as the attachment
#: of each command it sends; the zid lets the server tie the lease to the client's network link.
_CLIENT_ID = re.compile(r"^[A-Za-z0-9_\-.]{1,64}\.[0-9]{1,10}\.[0-9a-f]{1,32}$")


def make_client_id(host: str, pid: int, nonce: str) -> str:
    """A client id ``<host>.<pid>.<nonce>`` (the host's odd characters replaced by ``-``, at most 64 of
    them; ``nonce``: 1–32 hex digits, the Zenoh session id); ValueError when it is not valid."""
    host = re.sub(r"[^A-Za-z0-9_\-.]", "-", host)[:64] or "host"
    return check_client_id(f"{host}.{int(pid)}.{nonce}")


def check_client_id(client_id: str) -> str:
    """Return ``client_id`` if it is ``<host>.<pid>.<1-32 hex digits>``, else raise ValueError saying so."""
    if not isinstance(client_id, str) or not _CLIENT_ID.match(client_id):
        raise ValueError(f"client id {client_id!r} is not <host>.<pid>.<session id: 1-32 hex digits>")
    return client_id


def parse_client_id(client_id: str) -> tuple[str, int, str]:
    """(host, pid, Zenoh session id) of a client id made by :func:`make_client_id`."""
    host, pid, zid = check_client_id(client_id).rsplit(".", 2)
    return host, int(pid), zid


@dataclass(frozen=True)
class Keys:
    """All key expressions of one robot."""

    robot: str

    def __post_init__(self) -> None:
        check_robot_name(self.robot)

    @property
    def root(self) -> str:
        """``vilc/<robot>``: the prefix of every key of this robot."""
        return f"{PREFIX}/{self.robot}"

    @property
    def state(self) -> str:
        """``vilc/<robot>/state``: every tick's State (publication, 1 kHz)."""
        return f"{self.root}/state"

    @property
    def skill(self) -> str:
        """``vilc/<robot>/skill``: submit or stop a skill (queryable: SkillCommand → SkillReply)."""
        return f"{self.root}/skill"

    @property
    def status(self) -> str:
        """``vilc/<robot>/status``: skill status, accepted requests, stream notices, lease changes (StatusUpdate)."""
        return f"{self.root}/status"

    @property
    def stream(self) -> str:
        """``vilc/<robot>/stream``: targets for the running skill (StreamTarget)."""
        return f"{self.root}/stream"

    @property
    def history(self) -> str:
        """``vilc/<robot>/history``: the last seconds of telemetry (queryable: HistoryRequest → StateBatch)."""
        return f"{self.root}/history"

    @property
    def info(self) -> str:
        """``vilc/<robot>/info``: where the server comes from (queryable → ServerInfo)."""
        return f"{self.root}/info"

    @property
    def alive(self) -> str:
        """``vilc/<robot>/alive``: the server's liveliness token."""
        return f"{self.root}/alive"

    @property
    def robot_ops(self) -> str:
        """``vilc/<robot>/robot``: error recovery and the gripper (queryable: RobotRequest → RobotReply)."""
        return f"{self.root}/robot"

    @property
    def lease(self) -> str:
        """The lease queryable (take, release); commanders' tokens live under it, ``lease/<client-id>``."""
        return f"{self.root}/lease"

    @property
    def lease_all(self) -> str:
        """``vilc/<robot>/lease/**``: every commander's liveliness token (what the server watches)."""
        return f"{self.root}/lease/**"

    def lease_token(self, client_id: str) -> str:
        """``vilc/<robot>/lease/<client_id>``: the liveliness token a commanding client holds."""
        return f"{self.root}/lease/{check_client_id(client_id)}"

    def client_of_token(self, key: str) -> str | None:
        """The client id of a ``lease/<id>`` token key of this robot, or None."""
        prefix = f"{self.root}/lease/"
        if not key.startswith(prefix):
            return None
        cid = key[len(prefix):]
        return cid if _CLIENT_ID.match(cid) else None

    @property
    def sim_all(self) -> str:
        """``vilc/<robot>/sim/**``: every simulator operation (what the server declares)."""
        return f"{self.root}/sim/**"

    def sim(self, op: str) -> str:
        """``vilc/<robot>/sim/<op>`` for one of :data:`SIM_OPS`; ValueError for another ``op``."""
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
