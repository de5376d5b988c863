"""Recordings (MCAP files of :mod:`vilc.client.recorder`) back to numpy.

>>> from vilc.client.recording import load
>>> rec = load("run.mcap")
>>> rec.state["time"], rec.state["O_F_ext_hat_K"]    # one row per tick, sorted by seq; times in [s]
>>> rec.stream["stiffness"], rec.skills[3].name       # what was streamed; what was asked

``load`` reads a whole file; :func:`iter_state` yields the state in batches for files larger than
memory. A corrupt or truncated file raises :class:`RecordingError` naming the file and the byte
where it broke — or, with ``recover=True``, returns everything before that point (a recorder
killed mid-run leaves its completed chunks readable).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, cast

import numpy as np
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from vilc.protocol import codec, common_pb2, skill_pb2, state_pb2, stream_pb2


class RecordingError(Exception):
    """A recording that cannot be read; says which file, where it broke and what was read before."""


@dataclass
class Recording:
    path: Path
    state: dict[str, np.ndarray]  # columns (codec.STATE_ARRAYS names + scalars), one row per tick
    statuses: list[skill_pb2.SkillStatus]
    skills: dict[int, skill_pb2.SkillRequest]  # accepted requests by skill id
    stream: dict[str, np.ndarray]  # columns of the stream messages, in arrival order
    notices: list[skill_pb2.StreamNotice]
    metadata: dict[str, dict[str, str]]
    summary: dict | None  # the recorder's own summary (None: it did not finish, e.g. killed)
    truncated: str = ""  # with recover=True: where the file broke ("" when it is whole)
    topics: dict[str, int] = field(default_factory=dict)  # messages per channel topic

    @property
    def ticks(self) -> int:
        """How many states the recording holds."""
        return int(self.state["seq"].size)

    def skill_rows(self, skill_id: int) -> np.ndarray:
        """Boolean mask of the ticks a skill computed."""
        return self.state["skill_id"] == skill_id

    def gaps(self) -> list[tuple[int, int]]:
        """Missing [first, last] seqs in the recorded state (after backfilling)."""
        seq = self.state["seq"].astype(np.int64)
        jumps = np.flatnonzero(np.diff(seq) > 1)
        return [(int(seq[i] + 1), int(seq[i + 1] - 1)) for i in jumps]


class _CountingFile:
    """A read-only file that knows how far it was read (for error messages)."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "rb")
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        self.pos += len(data)
        return data

    def close(self) -> None:
        self._f.close()


def _records(path: Path, recover: bool, problems: list[str]) -> Iterator[object]:
    """Every record of the file (chunks opened), stopping with a RecordingError — or, with
    ``recover``, quietly — at the first thing that cannot be read."""
    try:
        f = _CountingFile(path)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open it ({exc.strerror})") from None
    last_good = 0
    chunks = 0
    try:
        # the reader only calls read(): a duck-typed file that counts what was read
        reader = StreamReader(cast(IO[bytes], f), emit_chunks=True, validate_crcs=True, record_size_limit=1 << 30)
        for record in reader.records:
            if isinstance(record, Chunk):
                for inner in breakup_chunk(record, validate_crc=True):
                    yield inner
                chunks += 1
            else:
                yield record
            last_good = f.pos
            if isinstance(record, (DataEnd, Footer)):
                continue
    except Exception as exc:  # mcap, struct, zstd/lz4 and protobuf all raise their own kinds
        if isinstance(exc, (KeyboardInterrupt, MemoryError)):
            raise
        where = f"{path}: broken at byte {last_good} of {os.path.getsize(path)} after {chunks} complete chunks " \
                f"({type(exc).__name__}: {exc})"
        if not recover:
            raise RecordingError(where + "; load(path, recover=True) reads what comes before it") from None
        problems.append(where)
    finally:
        f.close()


_STREAM_ARRAYS = {"twist": 6, "q": 7, "dq": 7, "stiffness": 36, "damping": 36, "tau": 7}


def _stream_columns(msgs: list[tuple[int, stream_pb2.StreamTarget]]) -> dict[str, np.ndarray]:
    n = len(msgs)
    out: dict[str, np.ndarray] = {
        "log_time": np.array([t for t, _ in msgs], dtype=float) * 1e-9,
        "skill_id": np.array([m.skill_id for _, m in msgs], dtype=np.int64),
        "sender": np.array([m.sender for _, m in msgs], dtype=np.uint64),
        "seq": np.array([m.seq for _, m in msgs], dtype=np.int64),
        "sent_time": np.array([m.sent_time for _, m in msgs], dtype=float),
        "position": np.full((n, 3), np.nan),
        "quaternion": np.full((n, 4), np.nan),
    }
    for name, size in _STREAM_ARRAYS.items():
        out[name] = np.full((n, size), np.nan)
    for i, (_, m) in enumerate(msgs):
        if m.HasField("pose"):
            out["position"][i] = m.pose.position
            out["quaternion"][i] = m.pose.quaternion
        for name, size in _STREAM_ARRAYS.items():
            values = getattr(m, name)
            if len(values) == size:
                out[name][i] = values
            elif name in ("stiffness", "damping") and len(values) == 6:
                out[name][i] = np.diag(values).ravel()
    return out


def load(path: str | os.PathLike, *, recover: bool = False) -> Recording:
    """Read a whole recording. See the module docstring."""
    path = Path(path)
    problems: list[str] = []
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}  # id → (topic, schema name)
    states: list[bytes] = []
    others: list[tuple[int, bytes]] = []
    statuses_raw: list[tuple[int, bytes]] = []
    stream_raw: list[tuple[int, bytes]] = []
    metadata: dict[str, dict[str, str]] = {}
    topics: dict[str, int] = {}
    for record in _records(path, recover, problems):
        if isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel):
            channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Message):
            topic, schema = channels.get(record.channel_id, ("?", ""))
            topics[topic] = topics.get(topic, 0) + 1
            if schema == "vilc.State":
                states.append(record.data)
            elif schema == "vilc.StatusUpdate":
                statuses_raw.append((record.log_time, record.data))
            elif schema == "vilc.StreamTarget":
                stream_raw.append((record.log_time, record.data))
            else:
                others.append((record.channel_id, record.data))
    if "vilc.server" not in metadata and not problems:
        raise RecordingError(f"{path}: not a vilc recording (no vilc.server metadata); was it written by vilc's recorder?")
    # State: the fixed layout decodes all at once; other encodings go through protobuf
    size = codec.LAYOUT.size
    fixed = [s for s in states if len(s) == size]
    if fixed:
        records = np.frombuffer(b"".join(fixed), dtype=np.uint8).reshape(-1, size)
        bad = np.flatnonzero(~codec.LAYOUT.matches(records, codec.STORED_VERSIONS["vilc.State"]))
        if bad.size:
            raise RecordingError(f"{path}: state message {int(bad[0])} is damaged (its field layout is not vilc.State's)")
    else:
        records = np.zeros((0, size), dtype=np.uint8)
    foreign = [s for s in states if len(s) != size]
    if foreign:
        msgs = []
        for i, s in enumerate(foreign):
            try:
                msgs.append(codec.decode(state_pb2.State, s, what=f"{path} state", stored=True))
            except codec.CodecError as exc:
                raise RecordingError(f"{path}: state message {i} cannot be decoded: {exc}") from None
        records = np.concatenate([records, codec.states_to_records(msgs)])
    if records.shape[0]:
        seqs = codec.record_seqs(records)
        order = np.argsort(seqs, kind="stable")
        keep = np.concatenate([[True], np.diff(seqs[order]) != 0])  # drop duplicates
        records = records[order][keep]
    state = codec.state_columns(records)
    statuses, skills, notices = [], {}, []
    for i, (_, data) in enumerate(statuses_raw):
        try:
            upd = codec.decode(skill_pb2.StatusUpdate, data, what=f"{path} status {i}", stored=True)
        except codec.CodecError as exc:
            raise RecordingError(f"{path}: status message {i} cannot be decoded: {exc}") from None
        which = upd.WhichOneof("update")
        if which == "skill":
            statuses.append(upd.skill)
        elif which == "accepted":
            skills[upd.accepted.skill_id] = upd.accepted.request
        elif which == "stream":
            notices.append(upd.stream)
    stream_msgs = []
    for i, (t, data) in enumerate(stream_raw):
        try:
            stream_msgs.append((t, codec.decode(stream_pb2.StreamTarget, data, what=f"{path} stream {i}", stored=True)))
        except codec.CodecError:
            continue  # a client published garbage on the stream key; the server refused it too
    summary = None
    if "vilc.recording" in metadata:
        summary = {k: json.loads(v) for k, v in metadata["vilc.recording"].items()}
    return Recording(path, state, statuses, skills, _stream_columns(stream_msgs), notices, metadata, summary,
                     "; ".join(problems), topics)


def iter_state(path: str | os.PathLike, batch: int = 10_000, *, recover: bool = False) -> Iterator[dict[str, np.ndarray]]:
    """The state columns in batches of at most ``batch`` ticks, in file order, without holding the
    whole file in memory (files from the recorder are written in seq order, backfills excepted)."""
    path = Path(path)
    problems: list[str] = []
    schemas: dict[int, str] = {}
    state_channels: set[int] = set()
    pending: list[bytes] = []
    size = codec.LAYOUT.size
    for record in _records(path, recover, problems):
        if isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel) and schemas.get(record.schema_id) == "vilc.State":
            state_channels.add(record.id)
        elif isinstance(record, Message) and record.channel_id in state_channels:
            data = record.data if len(record.data) == size else codec.states_to_records(
                [codec.decode(state_pb2.State, record.data, what=str(path), stored=True)])[0].tobytes()
            pending.append(data)
            if len(pending) >= batch:
                yield codec.state_columns(np.frombuffer(b"".join(pending), dtype=np.uint8).reshape(-1, size))
                pending = []
    if pending:
        yield codec.state_columns(np.frombuffer(b"".join(pending), dtype=np.uint8).reshape(-1, size))


def server_info(rec: Recording) -> common_pb2.ServerInfo:
    """The server's description stored in the recording."""
    m = rec.metadata.get("vilc.server", {})
    return common_pb2.ServerInfo(robot=m.get("robot", ""), backend=m.get("backend", ""), clock=m.get("clock", ""),
                                 version=m.get("server_version", ""), git_revision=m.get("git_revision", ""),
                                 config_json=m.get("config", ""), tick_s=float(m.get("tick_s", "0") or 0))
