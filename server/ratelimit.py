"""Admission control for the server's queryables: cheap checks before any decoding.

Every query on ``skill``, ``history``, ``info``, ``robot``, ``lease`` and ``sim/<op>`` passes :meth:`Admission.check`
first, on the thread that received it:

* its payload's size against the largest message that key takes (:data:`vilc.protocol.codec.MAX_SIZE`),
  read from Zenoh's buffer without copying it;
* a token bucket per key, and one per key and sender (the query's attachment — the vilc client attaches
  its Zenoh session id — or its source info; queries that name no sender share one), so that one
  flooding sender cannot take more than a share of a key's budget from the others.

A refused query is answered at once with an error reply carrying a ``Refusal`` ("rate limit 100/s on key
vilc/panda/info exceeded ...") — every query gets a reply, and refusing costs a few microseconds of the
GIL, not a decode. Buckets refill continuously; a burst of ``burst`` queries passes at once.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import zenoh

from vilc.protocol import codec, common_pb2, lease_pb2, robot_pb2, sim_pb2, skill_pb2, state_pb2

from vilc.server.bounded import LRU
from vilc.server.errors import Refusal


@dataclass(frozen=True)
class Limit:
    rate: float  # [queries/s]
    burst: float  # queries that may pass at once


#: per key name (``sim/<op>`` by op). Generous for what clients do (a lockstep client steps thousands of
#: times a second, a test submits a hundred skills at once), tight where a query is costly (render).
#: They bound floods; what keeps a flood's handling off the tick is that it runs between ticks.
DEFAULT_LIMITS: dict[str, Limit] = {
    "skill": Limit(2000.0, 1000.0),
    "history": Limit(200.0, 100.0),
    "info": Limit(400.0, 200.0),
    "robot": Limit(100.0, 50.0),
    "lease": Limit(100.0, 50.0),
    "sim/step": Limit(10_000.0, 2000.0),
    "sim/release": Limit(2000.0, 500.0),
    "sim/reset": Limit(1000.0, 200.0),
    "sim/render": Limit(20.0, 10.0),
    "sim/apply_wrench": Limit(2000.0, 500.0),
    "sim/clear_wrench": Limit(2000.0, 500.0),
    "sim/body_pose": Limit(2000.0, 500.0),
    "sim/set_body_pose": Limit(2000.0, 500.0),
}
#: what a query may cost beyond its count, per key (a sender gets PER_SENDER_FRACTION of it): history
#: in states sent. A whole 30 s ring is 30 000 states (52 MB, which one sender may fetch at once); a
#: client that fetches its recent ticks every few seconds uses about a thousand a second
DEFAULT_COSTS: dict[str, tuple[Limit, str]] = {"history": (Limit(12_000.0, 60_000.0), "states")}
#: a sender named by its query may use this fraction of a key's rate (and burst)
PER_SENDER_FRACTION = 0.5
#: senders remembered per key (least recently seen forgotten first): bounded memory under id rotation
MAX_SENDERS = 256
#: the request message of each key, whose size limit applies to its payload
REQUEST_TYPES = {"skill": skill_pb2.SkillCommand, "history": state_pb2.HistoryRequest, "info": common_pb2.Refusal,
                 "robot": robot_pb2.RobotRequest, "sim": sim_pb2.SimRequest, "lease": lease_pb2.LeaseRequest}
#: info takes no payload; anything larger than this is not a client's
INFO_MAX_BYTES = 1024


class TokenBucket:
    """``rate`` tokens a second up to ``burst``; :meth:`take` spends ``n`` if there are that many."""

    __slots__ = ("rate", "burst", "tokens", "stamp")

    def __init__(self, rate: float, burst: float) -> None:
        self.rate = rate
        self.burst = max(1.0, burst)
        self.tokens = self.burst
        self.stamp: float | None = None  # the time of the last refill; the first take starts the clock

    def take(self, now: float, n: float = 1.0) -> bool:
        if self.stamp is None:
            self.stamp = now
        elif now > self.stamp:  # (an earlier ``now`` from another thread is not a refill backwards)
            self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
            self.stamp = now
        if self.tokens >= n:
            self.tokens -= n
            return True
        return False


def max_payload(name: str) -> int:
    """The largest payload [bytes] the key ``name`` (``skill``, ``sim/reset``, ...) takes."""
    if name == "info":
        return INFO_MAX_BYTES
    cls = REQUEST_TYPES["sim" if name.startswith("sim/") else name]
    return codec.MAX_SIZE.get(cls, 1 << 20)


_refusal = codec.refusal_bytes


class Admission:
    """Decides, before decoding, whether a query is handled; counts what it refused."""

    def __init__(self, root: str, limits: dict[str, Limit] | None = None, clock=time.monotonic) -> None:
        """``clock``: seconds, monotonic (the buckets' time; a test may pass its own)."""
        self.root = root
        self._clock = clock
        self.limits = dict(DEFAULT_LIMITS if limits is None else limits)
        self._keys = {name: _KeyState(f"{root}/{name}", lim) for name, lim in self.limits.items()}
        self._costs = {name: _KeyState(f"{root}/{name}", lim, unit) for name, (lim, unit) in DEFAULT_COSTS.items()}
        self._lock = threading.Lock()
        self.refused_rate = 0
        self.refused_size = 0

    def check(self, name: str, payload_len: int, sender: bytes = b"") -> bytes | None:
        """None when a query on key ``name`` with a payload of ``payload_len`` bytes from ``sender`` (b"":
        unnamed) may be handled; else the encoded Refusal to answer it with."""
        limit = max_payload(name)
        if payload_len > limit:
            self.refused_size += 1
            return _refusal("payload", f"{payload_len} bytes is over the {limit}-byte limit of {self.root}/{name}")
        ks = self._keys.get(name)
        if ks is None:
            return None
        now = self._clock()
        with self._lock:
            refusal = ks.admit(now, sender)
        if refusal is not None:
            self.refused_rate += 1
        return refusal


    def charge(self, name: str, n: float, sender: bytes = b"") -> None:
        """Spend ``n`` units of key ``name``'s cost budget (history: states), the sender's share first;
        raise Refusal when there are not that many left. A query beyond what a sender may ever spend at
        once is refused with what to ask instead."""
        ks = self._costs.get(name)
        if ks is None:
            return
        most = ks.limit.burst * PER_SENDER_FRACTION
        if n > most:
            raise Refusal("range", f"{n:.0f} {ks.unit} is more than one query of {self.root}/{name} may ask for "
                                   f"({most:.0f}); ask in parts (since_seq, until_seq)")
        with self._lock:
            refusal = ks.admit(self._clock(), sender, n)
        if refusal is not None:
            self.refused_rate += 1
            raise Refusal("rate", f"{codec.decode(common_pb2.Refusal, refusal).reason} ({n:.0f} asked)")


class _KeyState:
    def __init__(self, key: str, limit: Limit, unit: str = "") -> None:
        self.limit = limit
        self.unit = unit
        per = f" {unit}/s" if unit else "/s"
        self.bucket = TokenBucket(limit.rate, limit.burst)
        self.senders: LRU[bytes, TokenBucket] = LRU(MAX_SENDERS)
        self._refuse_key = _refusal("rate", f"rate limit {limit.rate:g}{per} on key {key} exceeded; "
                                            f"retry later (burst {limit.burst:g})")
        self._refuse_sender = _refusal("rate", f"rate limit {limit.rate * PER_SENDER_FRACTION:g}{per} per sender on "
                                               f"key {key} exceeded; retry later (a query names its sender by its "
                                               "attachment)")

    def admit(self, now: float, sender: bytes, n: float = 1.0) -> bytes | None:
        """None if a token was taken, else the refusal (the sender's own budget first, then the key's).
        ``sender`` b"": the queries that name no sender, as one."""
        b = self.senders.get(sender, None)
        if b is None:  # a forgotten sender starts again with a full bucket
            b = TokenBucket(self.limit.rate * PER_SENDER_FRACTION, self.limit.burst * PER_SENDER_FRACTION)
            self.senders.set(sender, b)
        if not b.take(now, n):
            return self._refuse_sender
        return None if self.bucket.take(now, n) else self._refuse_key


#: realtime: queries wait in a Zenoh-side ring per key and one thread answers them after each tick, for
#: at most QUERY_BUDGET_S. A ring that overflows drops its oldest query, which Zenoh then closes
#: unanswered: the rate limits keep the rings far from full.
QUERY_RING = 256
QUERY_BUDGET_S = 3e-4
QUERY_IDLE_S = 0.002  # no tick for this long (start-up, a stalled robot): answer queries anyway


class QueryPump:
    """Answers queries between the loop's ticks: nothing runs Python when a query arrives (it waits in
    a Rust-side ring), and the one thread that answers wakes when a tick has ended
    (:attr:`tick_done`, set by the loop thread), so its GIL time falls in the loop's slack."""

    def __init__(self, prioritise: Callable[[], object] = lambda: None) -> None:
        self.prioritise = prioritise  # called first on the pump's thread
        self.rings: list[tuple[object, Callable[[zenoh.Query], None]]] = []
        self.jobs: list[Iterator[None]] = []  # replies in progress (history), one part per round
        self.tick_done = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vilc-queries", daemon=True)

    def add(self, session: zenoh.Session, key: str, fn: Callable[[zenoh.Query], None]):
        """Declare a queryable on ``key`` whose queries ``fn`` answers from this pump's thread."""
        q = session.declare_queryable(key, zenoh.handlers.RingChannel(QUERY_RING))
        self.rings.append((q.handler, fn))
        return q

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.tick_done.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        self.prioritise()
        while not self._stop.is_set():
            self.tick_done.wait(QUERY_IDLE_S)
            self.tick_done.clear()
            end = time.perf_counter() + QUERY_BUDGET_S
            busy = True
            while busy and time.perf_counter() < end:
                busy = False
                for ring, fn in self.rings:  # one query per key in turn
                    try:
                        query = ring.try_recv()
                    except zenoh.ZError:  # undeclared: shutting down
                        return
                    if query is not None:
                        busy = True
                        fn(query)
                for job in list(self.jobs):
                    busy = True
                    if next(job, StopIteration) is StopIteration:
                        self.jobs.remove(job)


def sender_of(query) -> bytes:
    """Who sent a Zenoh query, as far as it says: its attachment (a client id), else its source info's
    id; b"" for an unnamed query. Neither is authenticated: this is fairness among honest clients,
    and the per-key bucket bounds what all senders together cost."""
    att = query.attachment
    if att is not None:
        return att.to_bytes()[:112]
    info = query.source_info
    if info is not None and info.source_id is not None:
        return str(info.source_id).encode()[:64]
    return b""
