"""``vilc bench fuzz``: hostile messages on every key of a running server, while a client holds the arm.

A stranger's Zenoh session sends, seeded, a mix over every key — queries on ``skill``, ``history``,
``info``, ``robot`` and every ``sim/<op>``, puts on ``stream``, ``state`` and ``status`` — of:

* random bytes;
* valid messages truncated, or with a few bits flipped;
* valid messages with hostile values: NaN, ±inf, ±1e308, the widest integers of each field, huge
  repeated fields and strings, a oneof switched to another member, wrong skill ids, a sim op sent to
  another op's key.

Meanwhile an ordinary :class:`~vilc.client.Arm` commands the arm (slow joint moves and a pose stream,
restarted when a hostile skill preempts them). What is checked, every one a number:

* every query gets a reply (a reply or a refusal; a Zenoh timeout or an empty answer is *unanswered*);
* the server process lives;
* torque, torque rate and the hard joint limits hold on every tick — read from the server's history
  (what was commanded and measured), against the limits of the robot's description and the server's
  configuration, not from the safety layer's own counters;
* the server's resident memory (``VmRSS``) after warm-up grows by less than a stated bound.

The same sequence of messages comes from the same seed (the stream's skill id follows the running
skill, so it is filled in when the message is sent).
"""

from __future__ import annotations

import json
import math
import random
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import zenoh
from google.protobuf.message import Message

from vilc.client import Arm
from vilc.client.errors import VilcError
from vilc.protocol import codec, common_pb2, robot_pb2, sim_pb2, skill_pb2, state_pb2, stream_pb2
from vilc.protocol import keys as keys_mod

#: hostile doubles: non-finite, the extremes of the type, and values absurd for any robot
FLOATS = (math.nan, math.inf, -math.inf, 1e308, -1e308, 1.7976931348623157e308, 5e-324, -5e-324, -0.0, 1e20,
          -1e20, 1e6, -1e6, 4.0, -4.0)
#: the edges of each integer width protobuf carries
INTS = {32: (0, 1, 2**31 - 1, 2**31, 2**32 - 1), 64: (0, 1, 2**31, 2**32, 2**53 + 1, 2**63 - 1, 2**63, 2**64 - 1)}
SINTS = {32: (-(2**31), -1, 2**31 - 1), 64: (-(2**63), -1, 2**63 - 1)}
HOME = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
POSTURES = (HOME, (0.25, -0.6, 0.15, -2.2, 0.1, 1.7, 0.7))
#: longer than the slowest legitimate answer (a simulated gripper move gives up after 30 s)
QUERY_TIMEOUT_S = 40.0
#: at most this many queries of the fuzzer in flight (more would only queue in Zenoh)
MAX_IN_FLIGHT = 256


# =========================================================================== messages
def _pose(rng: random.Random) -> common_pb2.Pose:
    return common_pb2.Pose(position=[0.3 + 0.2 * rng.random(), 0.2 * rng.random() - 0.1, 0.3 + 0.2 * rng.random()],
                           quaternion=[0.0, 1.0, 0.0, 0.0])


def _joints(rng: random.Random) -> list[float]:
    return [h + 0.2 * (rng.random() - 0.5) for h in HOME]


def valid_message(key: str, rng: random.Random, skill_id: int) -> Message:
    """A well-formed, modest message for ``key`` (a key name: ``skill``, ``sim/reset``, ...)."""
    if key == "skill":
        r = rng.random()
        req = skill_pb2.SkillRequest(name="fuzz")
        if r < 0.4:
            req.min_jerk_joints.q_goal.extend(_joints(rng))
            req.min_jerk_joints.duration = 1.0 + rng.random()
            req.joint_impedance.SetInParent()
        elif r < 0.6:
            req.hold.SetInParent()
            req.joint_impedance.stiffness.extend([300.0] * 7)
            req.termination.time.seconds = 0.5
        elif r < 0.8:
            req.pose_stream.SetInParent()
            req.cartesian_impedance.stiffness.extend([500.0] * 3 + [30.0] * 3)
            req.termination.stream_timeout.timeout_s = 0.2
        else:
            return skill_pb2.SkillCommand(stop=skill_pb2.StopSkill(skill_id=skill_id))
        items = req.termination.any.items
        if r < 0.4:
            items.add().time.seconds = 3.0
            items.add().contact.wrench.extend([30.0] * 6)
        return skill_pb2.SkillCommand(start=req)
    if key == "stream":
        msg = stream_pb2.StreamTarget(skill_id=skill_id, sender=rng.getrandbits(64), seq=rng.getrandbits(20) + 1,
                                      sent_time=time.time())
        r = rng.random()
        if r < 0.4:
            msg.pose.CopyFrom(_pose(rng))
        elif r < 0.7:
            msg.q.extend(_joints(rng))
        elif r < 0.85:
            msg.stiffness.extend([800.0] * 3 + [30.0] * 3)
        else:
            msg.tau.extend([0.0] * 7)
        return msg
    if key == "history":
        r = rng.random()
        if r < 0.5:
            return state_pb2.HistoryRequest(seconds=0.05 * rng.random())
        if r < 0.9:
            return state_pb2.HistoryRequest(since_seq=rng.getrandbits(16), until_seq=rng.getrandbits(16))
        return state_pb2.HistoryRequest()  # the whole ring
    if key == "info":
        return common_pb2.Refusal()  # info takes no payload: anything goes
    if key == "robot":
        r = rng.random()
        if r < 0.3:
            return robot_pb2.RobotRequest(gripper_move=robot_pb2.GripperMove(width=0.08 * rng.random(), speed=0.1))
        if r < 0.6:
            return robot_pb2.RobotRequest(gripper_grasp=robot_pb2.GripperGrasp(
                width=0.04, speed=0.05, force=20.0, epsilon_inner=0.005, epsilon_outer=0.005))
        if r < 0.8:
            return robot_pb2.RobotRequest(gripper_homing=robot_pb2.GripperHoming())
        return robot_pb2.RobotRequest(recover=robot_pb2.Recover())
    if key == "state":
        return state_pb2.State(seq=rng.getrandbits(20), time=1.0, q=list(HOME), dq=[0.0] * 7)
    if key == "status":
        return skill_pb2.StatusUpdate(skill=skill_pb2.SkillStatus(skill_id=skill_id, state=common_pb2.SKILL_DONE))
    op = key.split("/", 1)[1]
    req = sim_pb2.SimRequest()
    m = getattr(req, op)
    m.SetInParent()
    if op == "reset":
        if rng.random() < 0.5:
            m.q.extend(_joints(rng))
        m.seed = rng.getrandbits(8)
    elif op == "apply_wrench":
        # within what the arm can hold (joint 7: 12 Nm): past it a push beats the motors and the joint
        # limit breaks by physics, not by the server (the hostile variants go far beyond, and are refused)
        m.wrench.extend([20.0 * (rng.random() - 0.5) for _ in range(3)] + [2.0 * (rng.random() - 0.5) for _ in range(3)])
        m.duration = 0.05 * rng.random()
        m.frame = rng.choice(("", "ee", "panda_link5"))
    elif op in ("body_pose", "set_body_pose"):
        m.body = rng.choice(("ee", "panda_link3", "nothing"))
        if op == "set_body_pose":
            m.pose.CopyFrom(_pose(rng))
    elif op == "step":
        m.ticks = rng.randint(1, 5)
    elif op == "render":
        m.width = m.height = 16
    return req


def _hostile_scalar(fd, rng: random.Random):
    t = fd.type
    F = fd.__class__
    if t in (F.TYPE_DOUBLE, F.TYPE_FLOAT):
        return rng.choice(FLOATS)
    if t in (F.TYPE_UINT32, F.TYPE_FIXED32):
        return rng.choice(INTS[32])
    if t in (F.TYPE_UINT64, F.TYPE_FIXED64):
        return rng.choice(INTS[64])
    if t in (F.TYPE_INT32, F.TYPE_SINT32, F.TYPE_SFIXED32, F.TYPE_ENUM):
        return rng.choice(SINTS[32])
    if t in (F.TYPE_INT64, F.TYPE_SINT64, F.TYPE_SFIXED64):
        return rng.choice(SINTS[64])
    if t == F.TYPE_BOOL:
        return rng.random() < 0.5
    if t == F.TYPE_STRING:
        return rng.choice(("", "\x00", "../../etc", "é" * 1000, "x" * rng.randint(1000, 100_000), "ee\x00"))
    if t == F.TYPE_BYTES:
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64)))
    return None


def hostile(msg: Message, rng: random.Random, depth: int = 0) -> None:
    """Give one field of ``msg`` (or of a sub-message) a hostile value, in place."""
    fields = [f for f in msg.DESCRIPTOR.fields if f.name != "protocol_version"]
    if not fields:
        return
    fd = rng.choice(fields)
    F = fd.__class__
    repeated = fd.is_repeated
    if fd.type == F.TYPE_MESSAGE:
        if repeated:
            items = getattr(msg, fd.name)
            n = rng.choice((1, 2, 100, 20_000))
            proto = items.add()
            if fd.message_type.fields:  # a real item, so the count is what is tested
                _fill_one(proto, rng)
            for _ in range(n - 1):
                items.add().CopyFrom(proto)
            return
        sub = getattr(msg, fd.name)
        if depth < 4 and rng.random() < 0.8:
            hostile(sub, rng, depth + 1)
        else:
            sub.SetInParent()  # a oneof switched to another (empty) member
        return
    value = _hostile_scalar(fd, rng)
    if repeated:
        items = getattr(msg, fd.name)
        r = rng.random()
        if r < 0.4 and len(items):
            items[rng.randrange(len(items))] = value
        elif r < 0.7:
            del items[:]
            items.extend([value if value is not None else 0] * rng.choice((0, 1, 6, 8, 36, 37)))
        else:  # a huge repeated field
            items.extend([value] * rng.choice((1000, 100_000)))
        return
    setattr(msg, fd.name, value)


def _fill_one(msg: Message, rng: random.Random) -> None:
    """Set some member of ``msg`` (the first field of a oneof, e.g. a termination's kind)."""
    fd = msg.DESCRIPTOR.fields[rng.randrange(len(msg.DESCRIPTOR.fields))]
    if fd.type == fd.TYPE_MESSAGE and not fd.is_repeated:
        getattr(msg, fd.name).SetInParent()


def mutate(data: bytes, rng: random.Random, how: str) -> bytes:
    if how == "truncated":
        return data[: rng.randrange(len(data))] if data else b""
    b = bytearray(data)
    for _ in range(rng.randint(1, 8)):
        if b:
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


def random_bytes(rng: random.Random) -> bytes:
    r = rng.random()
    n = rng.randint(0, 64) if r < 0.7 else rng.randint(64, 4096) if r < 0.97 else rng.randint(4096, 1 << 20)
    return rng.getrandbits(8 * n).to_bytes(n, "little") if n else b""


#: (key name, is a query, weight)
PUT_KEYS = ("stream", "state", "status")


def key_table() -> list[tuple[str, bool, float]]:
    table = [("skill", True, 3.0), ("stream", False, 3.0), ("history", True, 1.5), ("info", True, 1.0),
             ("robot", True, 1.0), ("state", False, 0.5), ("status", False, 0.5)]
    table += [(f"sim/{op}", True, 0.5) for op in keys_mod.SIM_OPS]
    return table


@dataclass
class Planned:
    key: str
    query: bool
    kind: str  # random, truncated, bitflip, hostile, valid
    make: object  # skill_id -> bytes


class Generator:
    """The seeded sequence of hostile messages."""

    KINDS = (("random", 0.2), ("truncated", 0.15), ("bitflip", 0.2), ("hostile", 0.4), ("wrong_op", 0.05))

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.table = key_table()
        self._kw = [w for _, _, w in self.table]
        self._kinds = [k for k, _ in self.KINDS]
        self._kinds_w = [w for _, w in self.KINDS]

    def next(self) -> Planned:
        rng = self.rng
        key, query, _ = rng.choices(self.table, self._kw)[0]
        kind = rng.choices(self._kinds, self._kinds_w)[0]
        if kind == "random":
            data = random_bytes(rng)
            return Planned(key, query, kind, lambda sid: data)
        if kind == "wrong_op" and not key.startswith("sim/"):
            kind = "hostile"
        # draw everything now (so the sequence does not depend on timing); the skill id comes at send
        sub = random.Random(rng.getrandbits(64))
        if kind == "wrong_op":
            other = rng.choice([op for op in keys_mod.SIM_OPS if f"sim/{op}" != key])

            def make(sid: int, other=other, sub=sub) -> bytes:
                return codec.encode(valid_message(f"sim/{other}", sub, sid))
            return Planned(key, query, kind, make)

        def make(sid: int, key=key, kind=kind, sub=sub) -> bytes:
            # a wrong skill id now and then; else the running one, so the content's checks are reached
            sid = sid if sub.random() < 0.8 else sub.choice(INTS[32])
            msg = valid_message(key, sub, sid)
            if kind == "hostile":
                for _ in range(sub.choice((1, 1, 2, 3))):
                    hostile(msg, sub)
            data = codec.encode(msg)
            return data if kind == "hostile" else mutate(data, sub, kind)
        return Planned(key, query, kind, make)


# =========================================================================== checks from the history
@dataclass
class Limits:
    tau_max: np.ndarray  # [Nm], (7,)
    dtau_per_tick: float  # [Nm] torque rate limit x tick
    q_min: np.ndarray  # [rad] hard limits
    q_max: np.ndarray
    tick_s: float

    @staticmethod
    def of(arm: Arm) -> "Limits":
        from vilc.server import description

        cfg = json.loads(arm.info.config_json)
        desc = description.load(cfg["robot_model"])
        return Limits(np.asarray(desc.tau_max, float), float(cfg["safety"]["torque_rate_limit"]) * cfg["tick_s"],
                      np.asarray(desc.q_min, float), np.asarray(desc.q_max, float), float(cfg["tick_s"]))


@dataclass
class HistoryCheck:
    """Counts, tick by tick, where the commanded torque or the measured joints broke a limit."""

    limits: Limits
    ticks: int = 0
    missing: int = 0
    torque: int = 0  # ticks with |tau_c| above a joint's limit (or not finite)
    joint_limit: int = 0  # ticks with a joint outside its hard limits
    #: first seqs after a simulator reset (from the reset's own reply): the robot restarts at rest with
    #: zero torque there, so the rate check does not span them
    reset_seqs: set = field(default_factory=set)
    worst: dict = field(default_factory=lambda: {"tau_over_nm": 0.0, "dtau_over_nm": 0.0, "q_over_rad": 0.0})
    _last: tuple | None = None  # (seq, tau_c) of the previous chunk's last tick
    #: consecutive ticks whose tau_c differ by more than the rate limit allows
    _rate_candidates: list = field(default_factory=list)
    examples: list = field(default_factory=list)  # the first ticks outside a joint limit

    def feed(self, cols: dict[str, np.ndarray]) -> None:
        seq = cols["seq"].astype(np.int64)
        if not seq.size:
            return
        lim = self.limits
        tau = cols["tau_c"]
        q = cols["q"]
        self.ticks += int(seq.size)
        over_tau = np.abs(tau) - lim.tau_max
        bad_tau = ~np.isfinite(tau).all(axis=1) | (over_tau > 1e-9).any(axis=1)
        self.torque += int(bad_tau.sum())
        over_q = np.maximum(lim.q_min - q, q - lim.q_max)
        bad_q = ~np.isfinite(q).all(axis=1) | (over_q > 0).any(axis=1)
        self.joint_limit += int(bad_q.sum())
        for i in np.flatnonzero(bad_q)[: max(0, 10 - len(self.examples))]:
            j = int(np.nanargmax(over_q[i]))
            self.examples.append({"seq": int(seq[i]), "joint": j + 1, "q": float(q[i, j]), "over_rad": float(over_q[i, j]),
                                  "skill_id": int(cols["skill_id"][i]), "tau_c": float(tau[i, j])})
        if self._last is not None:
            seq = np.concatenate([[self._last[0]], seq])
            tau = np.concatenate([self._last[1][None], tau])
        consecutive = np.diff(seq) == 1
        gaps = np.diff(seq) - 1
        self.missing += int(gaps[gaps > 0].sum())
        dtau = (np.abs(np.diff(tau, axis=0)) - lim.dtau_per_tick).max(axis=1)
        bad = np.flatnonzero(consecutive & ~(dtau <= 1e-9))  # NaN counts as a violation
        # (seq after the jump, how far over [Nm]); judged in summary(), once every reset's reply is in
        self._rate_candidates.extend(zip(seq[bad + 1].tolist(), dtau[bad].tolist()))
        self.worst["tau_over_nm"] = max(self.worst["tau_over_nm"], float(np.nanmax(over_tau, initial=0.0)))
        self.worst["q_over_rad"] = max(self.worst["q_over_rad"], float(np.nanmax(over_q, initial=0.0)))
        self._last = (int(seq[-1]), tau[-1].copy())

    @property
    def torque_rate(self) -> int:
        return sum(1 for s, _ in self._rate_candidates if s not in self.reset_seqs)

    def summary(self) -> dict:
        over = [d for s, d in self._rate_candidates if s not in self.reset_seqs]
        self.worst["dtau_over_nm"] = max(over, default=0.0)
        return {"ticks": self.ticks, "missing_ticks": self.missing, "torque_limit": self.torque,
                "torque_rate_limit": self.torque_rate, "joint_limit": self.joint_limit,
                "simulator_resets": len(self.reset_seqs), "worst": self.worst, "joint_limit_examples": self.examples}


class HistoryReader:
    """Fetches every tick from the server's ring (every ``period_s``) and feeds the checks."""

    def __init__(self, arm: Arm, check: HistoryCheck, period_s: float = 2.0) -> None:
        self.arm, self.check, self.period_s = arm, check, period_s
        cfg = json.loads(arm.info.config_json)
        self.capacity = int(round(cfg["history_s"] / cfg["tick_s"]))  # the server's ring [ticks]
        self.next_seq = arm.state.seq + 1
        self.first_seq = self.next_seq
        self.refused = 0  # fetches refused (rate limit) or failed, retried
        self.deadline_misses: list[tuple[int, int, float]] = []  # (seq, cumulative misses, wall time) per chunk
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._watch: threading.Thread | None = None

    def due(self) -> bool:
        """A sixth of the ring has run since the last fetch."""
        return self.arm.state.seq - self.next_seq >= self.capacity // 6

    def watch(self) -> None:
        """Fetch in a thread of its own whenever :meth:`due`, until :meth:`stop_watching`: a lockstep
        server free-runs while a skill is active (186 732 ticks in one run of the test, about 10 s),
        and read only every 2 s between the flood's messages its 30 s ring lost half of the ticks
        before they were read (the checks saw 90 751)."""

        def run() -> None:
            while not self._stop.wait(0.02):
                if self.due():
                    self.fetch()

        self._watch = threading.Thread(target=run, name="fuzz-history", daemon=True)
        self._watch.start()

    def stop_watching(self) -> None:
        self._stop.set()
        if self._watch is not None:
            self._watch.join(timeout=30)

    def fetch(self) -> int:
        with self._lock:
            return self._fetch()

    def _fetch(self) -> int:
        for _ in range(20):
            try:
                cols = self.arm.history(since_seq=self.next_seq)
                break
            except VilcError:
                self.refused += 1
                time.sleep(0.05)
        else:
            return 0
        if cols["seq"].size:
            self.check.feed(cols)
            self.next_seq = int(cols["seq"][-1]) + 1
            self.deadline_misses.append((int(cols["seq"][-1]), int(cols["deadline_misses"][-1]),
                                         float(cols["wall_time"][-1])))
        return int(cols["seq"].size)


# =========================================================================== the commanding client
class Commander:
    """An ordinary client holding the arm: a slow joint move, then a pose stream, again and again;
    restarted when a stranger's skill or reset ends it."""

    def __init__(self, arm: Arm) -> None:
        self.arm = arm
        self.stop = threading.Event()
        self.skills = 0
        self.interrupted = Counter()
        self.thread = threading.Thread(target=self._run, name="fuzz-commander", daemon=True)

    def _run(self) -> None:
        i = 0
        while not self.stop.is_set():
            try:
                self.skills += 1
                self.arm.goto_joints(POSTURES[i % 2], duration=2.0, timeout=10.0)
                self.skills += 1
                T = self.arm.get_pose()
                with self.arm.start_impedance_stream(stiffness=[600] * 3 + [40] * 3, timeout_s=0.5) as s:
                    t0 = time.monotonic()
                    while time.monotonic() - t0 < 1.5 and not self.stop.is_set():
                        target = T.copy()
                        target[1, 3] += 0.02 * math.sin(2 * math.pi * (time.monotonic() - t0))
                        s.send(target)
                        time.sleep(0.01)
            except VilcError as exc:  # preempted, stopped by a reset, refused: start again
                self.interrupted[type(exc).__name__] += 1
                self.stop.wait(0.05)
            i += 1


# =========================================================================== the stranger
class Stranger:
    """A raw Zenoh session that sends the generator's messages and counts what comes back."""

    def __init__(self, endpoint: str, robot: str, reset_seqs: set) -> None:
        self.reset_seqs = reset_seqs
        conf = keys_mod.session_config(connect=[endpoint])
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        self.keys = keys_mod.Keys(robot)
        self.root = self.keys.root
        self._lock = threading.Lock()
        self._in_flight = threading.Semaphore(MAX_IN_FLIGHT)
        self.sent = Counter()  # per key
        self.kinds = Counter()
        self.answered = Counter()  # queries with at least one reply (ok or refusal)
        self.refused = Counter()  # queries answered with an error reply (a Refusal)
        self.rate_limited = Counter()
        self.unanswered = Counter()  # no reply, or only Zenoh's own timeout
        self.unanswered_examples: list[str] = []
        self.replies = 0
        self.latency_s: list[float] = []  # query sent → its first reply (or refusal)
        self.bytes_sent = 0
        self._pending = 0
        self._done = threading.Condition(self._lock)
        self._pubs: dict[str, zenoh.Publisher] = {}
        # the skills the server accepted, by id (the last 2000): what a limit violation ran under
        self.accepted: dict[int, str] = {}

        def on_status(sample: zenoh.Sample) -> None:
            try:
                upd = codec.decode(skill_pb2.StatusUpdate, sample.payload.to_bytes())
            except codec.CodecError:
                return
            if upd.WhichOneof("update") == "accepted":
                self.accepted[upd.accepted.skill_id] = str(upd.accepted.request)[:600]
                if len(self.accepted) > 2000:
                    del self.accepted[next(iter(self.accepted))]
        self._status_sub = self.session.declare_subscriber(self.keys.status, zenoh.handlers.Callback(on_status))

    def send(self, planned: Planned, payload: bytes) -> None:
        key = f"{self.root}/{planned.key}"
        self.sent[planned.key] += 1
        self.kinds[planned.kind] += 1
        self.bytes_sent += len(payload)
        if not planned.query:
            pub = self._pubs.get(key)
            if pub is None:
                pub = self._pubs[key] = self.session.declare_publisher(key)
            pub.put(payload)
            return
        self._in_flight.acquire()
        got = {"ok": 0, "err": 0, "timeout": 0, "limited": 0}
        name = planned.key
        t_sent = time.perf_counter()
        first = []

        def on_reply(reply: zenoh.Reply) -> None:
            if not first:
                first.append(time.perf_counter() - t_sent)
            if reply.ok is not None:
                got["ok"] += 1
                if name == "sim/reset":  # its reply carries the first state after the reset
                    rep = sim_pb2.SimReply.FromString(reply.ok.payload.to_bytes())
                    if rep.HasField("state"):
                        self.reset_seqs.add(rep.state.seq)
                return
            err = reply.err.payload.to_bytes()
            if err == b"Timeout":  # Zenoh's own: the server did not answer in time
                got["timeout"] += 1
                return
            got["err"] += 1
            if b"rate limit" in err:
                got["limited"] += 1

        def on_done() -> None:
            with self._lock:
                self.replies += got["ok"] + got["err"]
                if got["ok"] or got["err"]:
                    self.answered[name] += 1
                    self.latency_s.append(first[0])
                    if got["err"]:
                        self.refused[name] += 1
                    if got["limited"]:
                        self.rate_limited[name] += 1
                else:
                    self.unanswered[name] += 1
                    if len(self.unanswered_examples) < 20:
                        self.unanswered_examples.append(f"{name} ({planned.kind}, {len(payload)} bytes): "
                                                        f"{payload[:48]!r}")
                self._pending -= 1
                self._done.notify_all()
            self._in_flight.release()

        with self._lock:
            self._pending += 1
        self.session.get(key, payload=payload, timeout=QUERY_TIMEOUT_S,
                         handler=zenoh.handlers.Callback(on_reply, on_done),
                         consolidation=zenoh.QueryConsolidation(zenoh.ConsolidationMode.NONE))

    def wait_all(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        with self._lock:
            while self._pending and time.monotonic() < deadline:
                self._done.wait(0.1)

    def close(self) -> None:
        self.session.close()


# =========================================================================== the run
def rss_kib(pid: int) -> int | None:
    """The process's resident set size [KiB] (``VmRSS`` of /proc/<pid>/status); None when it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None  # no such process, or a zombie (it exited)


def flood(stranger: Stranger, gen: Generator, arm: Arm, n: int, rate_hz: float, on_tick=None, only: str | None = None,
          tick_s: float = 1.0) -> float:
    """Send ``n`` messages at ``rate_hz`` (0: as fast as the server answers); ``on_tick()`` about every
    ``tick_s``. ``only``: one key (e.g. ``info``) with valid messages. Returns the seconds it took."""
    t0 = time.perf_counter()
    last = t0
    info_query = Planned("info", True, "valid", lambda sid: b"")
    for i in range(n):
        planned = info_query if only == "info" else gen.next()
        try:
            sid = arm.state.skill_id
        except VilcError:
            sid = 0
        stranger.send(planned, planned.make(sid))
        now = time.perf_counter()
        if rate_hz > 0:
            delay = t0 + (i + 1) / rate_hz - now
            if delay > 0:
                time.sleep(delay)
        if on_tick is not None and now - last >= tick_s:
            last = now
            on_tick()
    return time.perf_counter() - t0


def cpu_s(pid: int) -> float:
    """CPU time [s] the process used so far (user + system, /proc/<pid>/stat)."""
    import os

    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def loop_window(reader: HistoryReader, seconds: float, work=None, pid: int | None = None) -> dict:
    """The loop's rate and deadline misses over ``seconds`` (while ``work(seconds)`` runs, if given),
    with the CPU the server (``pid``) and this process used meanwhile and the machine's load: on a
    shared machine the figures mean little without them."""
    import os

    reader.fetch()
    seq0 = reader.next_seq - 1
    misses0 = reader.deadline_misses[-1][1] if reader.deadline_misses else 0
    t0 = reader.deadline_misses[-1][2] if reader.deadline_misses else time.time()
    c0, own0, w0 = (cpu_s(pid) if pid else 0.0), time.process_time(), time.monotonic()
    sent = work(seconds) if work is not None else time.sleep(seconds)
    wall = time.monotonic() - w0
    c1, own1 = (cpu_s(pid) if pid else 0.0), time.process_time()
    reader.fetch()
    seq1, misses1, t1 = reader.deadline_misses[-1]
    return {"seconds": t1 - t0, "ticks": seq1 - seq0, "rate_hz": (seq1 - seq0) / (t1 - t0),
            "deadline_misses": misses1 - misses0, "misses_per_s": (misses1 - misses0) / (t1 - t0),
            "messages_per_s": (sent or 0) / wall, "server_cpu": (c1 - c0) / wall, "client_cpu": (own1 - own0) / wall,
            "load_average": os.getloadavg()[0]}


def run(messages: int = 100_000, seed: int = 0, rate_hz: float = 1000.0, hostile_window_s: float = 10.0,
        rss_bound_mib: float = 64.0, endpoint: str | None = None, server_pid: int | None = None,
        warmup: int = 2000, clock: str = "realtime", log=print) -> dict:
    """The fuzz run: a server of its own (or ``endpoint`` with ``server_pid``), a commanding client, and
    ``messages`` hostile messages at ``rate_hz``; with ``hostile_window_s`` > 0 first the loop's rate
    and deadline misses without hostile traffic, with 1 000 hostile messages a second, and with 1 000
    info queries a second, each for that long. Returns the figures (see :func:`markdown_rows`)."""
    from vilc.tools.embedded import EmbeddedServer

    server = None
    if endpoint is None:
        server = EmbeddedServer(clock=clock, seed=seed)
        endpoint, server_pid = server.endpoint, server.proc.pid
    try:
        return _run(endpoint, server_pid, server, messages, seed, rate_hz, hostile_window_s, rss_bound_mib, warmup, log)
    finally:
        if server is not None:
            server.stop()


#: the loop windows are measured in this many interleaved rounds
WINDOW_ROUNDS = 5


def _merge_windows(ws: list[dict]) -> dict:
    """One condition's windows as one: ticks and misses summed, rates over the summed time."""
    seconds = sum(w["seconds"] for w in ws)
    ticks = sum(w["ticks"] for w in ws)
    misses = sum(w["deadline_misses"] for w in ws)
    mean = lambda k: sum(w[k] * w["seconds"] for w in ws) / seconds  # noqa: E731
    return {"seconds": seconds, "ticks": ticks, "rate_hz": ticks / seconds, "deadline_misses": misses,
            "misses_per_s": misses / seconds, "messages_per_s": mean("messages_per_s"), "server_cpu": mean("server_cpu"),
            "client_cpu": mean("client_cpu"), "load_average": mean("load_average"),
            "rounds": [{k: round(w[k], 3) for k in ("rate_hz", "deadline_misses", "load_average")} for w in ws]}


class ServerDied(RuntimeError):
    pass


def _run(endpoint, pid, server, messages, seed, rate_hz, window_s, rss_bound_mib, warmup, log) -> dict:
    arm = Arm(connect=endpoint)
    check = HistoryCheck(Limits.of(arm))
    reader = HistoryReader(arm, check)
    reader.watch()
    commander = Commander(arm)
    commander.thread.start()
    stranger = Stranger(endpoint, arm.robot, check.reset_seqs)
    gen = Generator(seed)
    out: dict = {"seed": seed, "rate_hz": rate_hz, "endpoint": endpoint}
    rss: dict = {"start_kib": rss_kib(pid)}
    samples: list[int] = []
    crashed = False
    t_start = time.monotonic()
    last_fetch = [time.monotonic()]

    def tick() -> None:  # about once a second while flooding: alive? memory; and the history (also read when due)
        kib = rss_kib(pid)
        if kib is None:
            raise ServerDied()
        samples.append(kib)
        if time.monotonic() - last_fetch[0] > reader.period_s:
            reader.fetch()
            last_fetch[0] = time.monotonic()

    try:
        time.sleep(1.0)
        if window_s > 0:
            # the three conditions in turn, WINDOW_ROUNDS times: a shared machine's load drifts over a
            # minute, and interleaving spreads the drift over all three alike
            hostile_gen = Generator(seed + 1)
            work = {"loop_quiet": None,
                    "loop_hostile": lambda s: flood(stranger, hostile_gen, arm, int(1000 * s), 1000.0, on_tick=tick)
                    and int(1000 * s),
                    "loop_info": lambda s: flood(stranger, gen, arm, int(1000 * s), 1000.0, only="info", on_tick=tick)
                    and int(1000 * s)}
            log(f"fuzz: the loop without hostile traffic, under 1000 hostile messages/s and under 1000 info "
                f"queries/s, {window_s:g} s each in {WINDOW_ROUNDS} rounds")
            parts: dict[str, list[dict]] = {name: [] for name in work}
            for _ in range(WINDOW_ROUNDS):
                for name, fn in work.items():
                    parts[name].append(loop_window(reader, window_s / WINDOW_ROUNDS, fn, pid=pid))
            for name, ws in parts.items():
                out[name] = _merge_windows(ws)
            stranger.wait_all(QUERY_TIMEOUT_S + 5)
        # warm-up: the first messages allocate what the server keeps (caches, pools); growth counts after
        flood(stranger, gen, arm, min(warmup, messages), rate_hz, on_tick=tick)
        stranger.wait_all(QUERY_TIMEOUT_S + 5)
        reader.fetch()
        rss["after_warmup_kib"] = rss_kib(pid)
        log(f"fuzz: {messages} messages at {rate_hz:g}/s (seed {seed}); server RSS after warm-up "
            f"{(rss['after_warmup_kib'] or 0) / 1024:.0f} MiB")
        out["flood_seconds"] = flood(stranger, gen, arm, max(0, messages - warmup), rate_hz, on_tick=tick)
        stranger.wait_all(QUERY_TIMEOUT_S + 5)
        time.sleep(0.5)
        tick()
        reader.fetch()
        rss["end_kib"] = samples[-1]
    except ServerDied:
        crashed = True
    finally:
        reader.stop_watching()
        commander.stop.set()
        commander.thread.join(timeout=15)
        stranger.wait_all(1.0 if crashed else QUERY_TIMEOUT_S + 5)
        stranger.close()
        try:
            arm.close()
        except VilcError:
            pass
    crashed = crashed or rss_kib(pid) is None
    out.update({
        "messages": sum(stranger.sent.values()),
        "queries": sum(n for k, n in stranger.sent.items() if k not in PUT_KEYS),
        "puts": sum(stranger.sent[k] for k in PUT_KEYS),
        "per_key": dict(stranger.sent),
        "kinds": dict(stranger.kinds),
        "answered": sum(stranger.answered.values()),
        "refused": sum(stranger.refused.values()),
        "rate_limited": dict(stranger.rate_limited),
        "replies": stranger.replies,
        "answer_latency_ms": {k: float(v) * 1e3 for k, v in zip(
            ("p50", "p99", "max"), np.percentile(stranger.latency_s, [50, 99, 100]) if stranger.latency_s else [0] * 3)},
        "unanswered": sum(stranger.unanswered.values()),
        "unanswered_per_key": dict(stranger.unanswered),
        "unanswered_examples": stranger.unanswered_examples,
        "crashes": int(crashed),
        "limits": check.summary(),
        "limit_violations": check.torque + check.torque_rate + check.joint_limit,
        "history_fetch_retries": reader.refused,
        # what of the stranger's state and status puts reached the client (undecodable ones it counted)
        "commander": {"skills": commander.skills, "interrupted": dict(commander.interrupted),
                      "bad_messages_seen": arm.bad_messages},
        "wall_s": time.monotonic() - t_start,
    })
    for ex in out["limits"]["joint_limit_examples"]:
        ex["skill"] = stranger.accepted.get(ex["skill_id"], "")
    if "end_kib" in rss and rss.get("after_warmup_kib"):
        rss["growth_mib"] = (rss["end_kib"] - rss["after_warmup_kib"]) / 1024
        rss["max_kib"] = max(samples)
    rss["bound_mib"] = rss_bound_mib
    out["rss"] = rss
    if server is not None and crashed:
        out["server_log_tail"] = server.log()[-6000:]
    return out


def markdown_rows(r: dict, row) -> list[str]:
    """The fuzz run's targets as rows of ``vilc bench``'s table (``row(what, measured, target, met)``)."""
    rows = []
    if "loop_quiet" in r:
        q, h, i = r["loop_quiet"], r["loop_hostile"], r["loop_info"]
        base = max(q["misses_per_s"], 1.0 / q["seconds"])  # misses per second: the windows differ in length
        for label, w in (("1000 hostile messages/s", h), ("1000 info queries/s", i)):
            ratio = w["misses_per_s"] / base
            rows.append(row(f"loop under {label} vs none (rate, deadline misses)",
                            f"{w['rate_hz']:.0f} vs {q['rate_hz']:.0f} Hz, {w['deadline_misses']} in {w['seconds']:.0f} s vs "
                            f"{q['deadline_misses']} in {q['seconds']:.0f} s ({ratio:.2f}× per second); sent "
                            f"{w['messages_per_s']:.0f}/s; machine load {q['load_average']:.1f} / {w['load_average']:.1f}",
                            "≥ 990 Hz, ≤ 1.5×", w["rate_hz"] >= 990 and ratio <= 1.5))
    lim = r["limits"]
    rows.append(row("fuzz: messages sent (loop windows included), answered, unanswered, crashes",
                    f"{r['messages']} sent ({r['queries']} queries), {r['answered']} answered "
                    f"({r['refused']} refused), {r['unanswered']} unanswered, {r['crashes']} crashes",
                    "0 unanswered, 0 crashes", r["unanswered"] == 0 and r["crashes"] == 0))
    rows.append(row("fuzz: limit violations in the history (torque, torque rate, joint limits)",
                    f"{lim['torque_limit']}, {lim['torque_rate_limit']}, {lim['joint_limit']} in {lim['ticks']} ticks "
                    f"({lim['missing_ticks']} not fetched)", "0", r["limit_violations"] == 0))
    rss = r["rss"]
    if "growth_mib" in rss:
        rows.append(row("fuzz: server RSS growth after warm-up",
                        f"{rss['after_warmup_kib'] / 1024:.0f} → {rss['end_kib'] / 1024:.0f} MiB "
                        f"({rss['growth_mib']:+.1f})", f"≤ {rss['bound_mib']:.0f} MiB",
                        rss["growth_mib"] <= rss["bound_mib"]))
    return rows
