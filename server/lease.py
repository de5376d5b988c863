"""The commander lease: one client at a time may command the robot.

A client that commands holds a liveliness token ``vilc/<robot>/lease/<client_id>`` and attaches its
client id to every command (skill, stream, sim, robot). The first client to command while nobody
holds the lease gets it (implicitly, so a single script needs no ceremony); any other client is
refused with the holder's host, pid and age and told how to take over. Reads (state, status,
history, info) stay open to everybody.

When the holder's token goes — its process was killed (the socket closes: milliseconds), its host
went silent or the link was cut (Zenoh's link lease: about a second) — the lease is freed and
:attr:`on_lost` runs: the daemon ends the running skill and holds the arm. A holder whose token never
shows up within ``token_grace_s`` of its first command is treated the same (a client that commands
without a token would otherwise hold the lease forever).

Thread-safe: the token callbacks and the command handlers run on Zenoh's threads. The 1 kHz loop never
touches this object.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from vilc.protocol import keys as keys_mod
from vilc.protocol import lease_pb2
from vilc.server.errors import Refusal

log = logging.getLogger("vilc.server.lease")

#: tokens remembered at most (a stranger declaring many tokens cannot grow the server's memory)
MAX_TOKENS = 256


@dataclass(frozen=True)
class Holder:
    client_id: str
    host: str
    pid: int
    zid: str  # its Zenoh session's id
    since: float  # UNIX time [s]

    @classmethod
    def of(cls, client_id: str) -> "Holder":
        """The holder a client id names, holding from now."""
        host, pid, zid = keys_mod.parse_client_id(client_id)
        return cls(client_id, host, pid, zid, time.time())

    def describe(self) -> str:
        """``client <id> (host, pid, holding for N s)``: what a refusal names."""
        age = max(0.0, time.time() - self.since)
        return f"client {self.client_id} (host {self.host}, pid {self.pid}, holding for {age:.1f} s)"

    def to_proto(self) -> lease_pb2.LeaseHolder:
        """The LeaseHolder message."""
        return lease_pb2.LeaseHolder(client_id=self.client_id, host=self.host, pid=self.pid, since=self.since)


#: called with (event, previous holder, new holder) whenever the lease changes hands; a lost or taken-over
#: lease must end the running skill (the daemon's job)
# (event, holder before, holder after); the event is a lease_pb2.LeaseEvent value (an int at run time)
ChangeSink = Callable[["lease_pb2.LeaseEvent", "Holder | None", "Holder | None"], None]


class Lease:
    def __init__(self, robot: str, on_change: ChangeSink, token_grace_s: float = 1.0) -> None:
        self.robot = robot
        self.on_change = on_change
        self.token_grace_s = token_grace_s
        self._lock = threading.Lock()
        self._tokens: dict[str, float] = {}  # client id → monotonic time its token appeared
        self.holder: Holder | None = None
        self._confirmed = False  # the holder's token has been seen
        self._grace: threading.Timer | None = None
        self.refused = 0

    # ------------------------------------------------------------------ liveliness (Zenoh threads)
    def token(self, client_id: str, present: bool) -> None:
        """A lease token appeared (``present``) or went away."""
        lost = None
        with self._lock:
            if present:
                if client_id not in self._tokens and len(self._tokens) >= MAX_TOKENS:
                    self._tokens.pop(next(iter(self._tokens)))
                self._tokens[client_id] = time.monotonic()
                if self.holder is not None and self.holder.client_id == client_id:
                    self._confirmed = True
                return
            self._tokens.pop(client_id, None)
            if self.holder is not None and self.holder.client_id == client_id:
                lost = self._free()
        if lost is not None:
            log.warning("commander %s is gone (its liveliness token went away)", lost.describe())
            self.on_change(lease_pb2.LEASE_LOST, lost, None)

    def link_gone(self, zid: str) -> None:
        """The last network link to Zenoh session ``zid`` closed: its tokens are gone with it. (A router may
        keep a client's session open for a while after its link failed; the lease does not wait for that.)"""
        lost = None
        with self._lock:
            for cid in [c for c in self._tokens if c.rsplit(".", 1)[1] == zid]:
                del self._tokens[cid]
            if self.holder is not None and self.holder.zid == zid:
                lost = self._free()
        if lost is not None:
            log.warning("commander %s is gone (its last network link closed)", lost.describe())
            self.on_change(lease_pb2.LEASE_LOST, lost, None)

    # ------------------------------------------------------------------ commands (Zenoh threads)
    def check(self, client_id: str | None, what: str) -> None:
        """Raise Refusal unless ``client_id`` may command now; the first commander takes the lease."""
        if not client_id:
            self.refused += 1
            raise Refusal("lease", f"the {what} carries no client id; send it with vilc.client (Arm, Sim), which "
                                   "identifies itself and takes the commander lease")
        acquired = None
        with self._lock:
            holder = self.holder
            if holder is not None and holder.client_id == client_id:
                return
            if holder is not None:
                self.refused += 1
                raise Refusal("lease", f"robot '{self.robot}' is commanded by {holder.describe()}; wait until it "
                                       "closes its Arm or exits, or take over with arm.take_control(force=True)")
            acquired, grace = self._grant(client_id)
        if grace is not None:  # started outside the lock: the loop thread may be waiting for it (streams)
            grace.start()
        self.on_change(lease_pb2.LEASE_ACQUIRED, None, acquired)

    def take(self, client_id: str | None, force: bool) -> tuple[bool, str, Holder | None]:
        """An explicit take_control: (granted, reason when not, holder after)."""
        if not client_id:
            return False, "the request carries no client id", self.holder
        previous = None
        with self._lock:
            holder = self.holder
            if holder is not None and holder.client_id == client_id:
                return True, "", holder
            if holder is not None and not force:
                return (False, f"robot '{self.robot}' is commanded by {holder.describe()}; "
                               "take_control(force=True) takes over (its running skill ends, the arm holds)", holder)
            previous = holder
            if previous is not None:
                self._free()
            new, grace = self._grant(client_id)
        if grace is not None:
            grace.start()
        if previous is not None:
            log.warning("%s took the lease from %s", new.describe(), previous.describe())
            self.on_change(lease_pb2.LEASE_TAKEN_OVER, previous, new)
        else:
            self.on_change(lease_pb2.LEASE_ACQUIRED, None, new)
        return True, "", new

    def release(self, client_id: str | None) -> tuple[bool, str]:
        """Give the lease back: (True, ""), or (False, why) when ``client_id`` does not hold it."""
        with self._lock:
            holder = self.holder
            if holder is None or holder.client_id != client_id:
                return False, "this client does not hold the lease"
            self._free()
        self.on_change(lease_pb2.LEASE_RELEASED, holder, None)
        return True, ""

    # ------------------------------------------------------------------ internals (under the lock)
    def _grant(self, client_id: str) -> tuple[Holder, threading.Timer | None]:
        """The new holder, and the timer the caller starts once it released the lock (None: its token is
        here already). A timer cancelled before it starts does nothing."""
        holder = Holder.of(client_id)
        self.holder = holder
        self._confirmed = client_id in self._tokens
        self._grace = None
        if not self._confirmed:  # its token may still be on its way; if it never comes, the lease is lost
            self._grace = threading.Timer(self.token_grace_s, self._grace_over, (client_id,))
            self._grace.daemon = True
        return holder, self._grace

    def _free(self) -> Holder | None:
        holder, self.holder, self._confirmed = self.holder, None, False
        if self._grace is not None:
            self._grace.cancel()
            self._grace = None
        return holder

    def _grace_over(self, client_id: str) -> None:
        with self._lock:
            if self.holder is None or self.holder.client_id != client_id or self._confirmed:
                return
            lost = self._free()
        assert lost is not None  # the holder was checked under the lock
        log.warning("commander %s holds no liveliness token %.1f s after its first command", lost.describe(),
                    self.token_grace_s)
        self.on_change(lease_pb2.LEASE_LOST, lost, None)
