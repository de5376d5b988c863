"""Telemetry to MCAP, with the protobuf schemas inside, so any MCAP reader (Foxglove, the ``mcap``
CLI, ``mcap-protobuf-support``) opens it.

>>> with arm.record("run.mcap") as rec:
...     arm.goto_joints(q, 3.0)
>>> rec.summary   # ticks, gaps found, backfilled from the server's history, lost

Every tick's State is written as received — the bytes the server sent, not re-encoded — on
``/vilc/<robot>/state``; status updates (including every accepted skill request) and every stream
message any client sent go on their own channels. Nothing is lost silently: a gap in the state
sequence numbers is fetched again from the server's history (its ring buffer keeps the last 30 s);
what cannot be fetched is counted, written into the file's ``vilc.recording`` metadata and printed.

Zenoh delivers messages on its own thread; they are queued and written by one writer thread, which
flushes each completed chunk to the OS, so a recorder killed mid-run leaves a file whose completed
chunks still read (``vilc.client.recording.load(path, recover=True)``).
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import IO, cast

from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from vilc.protocol import codec, skill_pb2, state_pb2, stream_pb2

#: free space a recording needs at start [bytes] (60 s at 1 kHz is ~25 MB compressed)
MIN_FREE_BYTES = 64 << 20
#: gaps younger than this are left for the live stream to fill (out-of-order delivery) [s]
BACKFILL_AFTER_S = 0.2
PROFILE = "vilc"


class RecorderError(Exception):
    """The recording could not be started or was cut short; the message says why and what to do."""


@dataclass
class RecordingSummary:
    path: str
    ticks: int = 0
    first_seq: int = -1
    last_seq: int = -1
    gaps: list[tuple[int, int]] = field(default_factory=list)  # missing [first, last] seen live
    backfilled: int = 0  # states fetched again from the server's history
    lost: int = 0  # states neither received nor recovered
    statuses: int = 0
    stream_messages: int = 0
    bytes: int = 0
    seconds: float = 0.0
    error: str = ""

    def __str__(self) -> str:
        state = f"{self.ticks} states (seq {self.first_seq}..{self.last_seq})"
        gaps = f"{len(self.gaps)} gaps, {self.backfilled} states backfilled from history, {self.lost} lost"
        return (f"{self.path}: {state}, {self.statuses} status updates, {self.stream_messages} stream messages; "
                f"{gaps}; {self.bytes / 1e6:.1f} MB in {self.seconds:.1f} s" + (f"; ERROR: {self.error}" if self.error else ""))


class _ChunkFlushingFile:
    """A file the MCAP writer writes to directly: every write reaches the OS at once (no Python
    buffer), so the completed chunks are on disk whenever the process dies."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        os.close(self._fd)


def _check_destination(path: Path) -> None:
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.exists():
        raise RecorderError(f"cannot record to {path}: the folder {parent} does not exist; create it first")
    if not os.access(parent, os.W_OK):
        raise RecorderError(f"cannot record to {path}: the folder {parent} is not writable")
    if path.exists() and path.is_dir():
        raise RecorderError(f"cannot record to {path}: it is a folder; give a file name such as run.mcap")
    free = shutil.disk_usage(parent).free
    if free < MIN_FREE_BYTES:
        raise RecorderError(f"cannot record to {path}: only {free / 1e6:.1f} MB free on its disk "
                            f"(at least {MIN_FREE_BYTES / 1e6:.0f} MB needed); free some space or record elsewhere")


def _client_version() -> str:
    try:
        return importlib_metadata.version("vilc")
    except importlib_metadata.PackageNotFoundError:
        return "0+unknown"


class Recorder:
    """Records one robot's telemetry to an MCAP file until :meth:`stop` (or the ``with`` block ends)."""

    def __init__(self, arm, path: str | os.PathLike, *, compression: str = "zstd", chunk_size: int = 1 << 20,
                 backfill: bool = True) -> None:
        self.arm = arm
        self.path = Path(path)
        _check_destination(self.path)
        try:
            self._file = _ChunkFlushingFile(self.path)
        except OSError as exc:
            raise RecorderError(f"cannot record to {self.path}: {exc.strerror}") from None
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}.get(compression)
        if comp is None:
            raise RecorderError(f"compression {compression!r}: use zstd, lz4 or none")
        self.backfill = backfill
        self.summary = RecordingSummary(str(self.path))
        self._queue: deque[tuple[int, bytes, int]] = deque()  # (channel, payload, receive time ns)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._missing: dict[int, float] = {}  # seq → when it was found missing (monotonic s)
        self._next_seq = -1
        self._t0 = time.monotonic()
        self._stopped = False
        try:  # the writer needs only write, tell, flush and close of its file: a duck-typed one
            self._writer = Writer(cast(IO[bytes], self._file), chunk_size=chunk_size, compression=comp)
            self._writer.start(profile=PROFILE, library=f"vilc {_client_version()}")
            self._channels = self._register()
            info = arm.info
            self._writer.add_metadata("vilc.server", {
                "robot": info.robot, "backend": info.backend, "clock": info.clock, "server_version": info.version,
                "git_revision": info.git_revision, "config": info.config_json, "tick_s": repr(info.tick_s)})
            self._writer.add_metadata("vilc.recorder", {
                "client_version": _client_version(), "host": socket.gethostname(), "python": sys.version.split()[0],
                "started_unix": repr(time.time()), "state_layout_bytes": str(codec.LAYOUT.size)})
        except OSError as exc:
            self._file.close()
            raise RecorderError(self._os_reason(exc)) from None
        keys = arm.keys
        t = arm.transport
        self._subs = [
            t.subscribe(keys.state, lambda p: self._enqueue(self._channels["state"], p)),
            t.subscribe(keys.status, lambda p: self._enqueue(self._channels["status"], p)),
            t.subscribe(keys.stream, lambda p: self._enqueue(self._channels["stream"], p)),
        ]
        self._thread = threading.Thread(target=self._run, name="vilc-recorder", daemon=True)
        self._thread.start()

    def _os_reason(self, exc: OSError) -> str:
        if exc.errno == errno.ENOSPC:
            return f"the disk of {self.path} is full; free some space or record elsewhere"
        return f"writing {self.path} failed: {exc.strerror or exc}"

    def _register(self) -> dict[str, int]:
        robot = self.arm.robot
        out = {}
        for name, cls in (("state", state_pb2.State), ("status", skill_pb2.StatusUpdate),
                          ("stream", stream_pb2.StreamTarget)):
            schema = self._writer.register_schema(name=cls.DESCRIPTOR.full_name, encoding="protobuf",
                                                  data=build_file_descriptor_set(cls).SerializeToString())
            out[name] = self._writer.register_channel(topic=f"/vilc/{robot}/{name}", message_encoding="protobuf",
                                                      schema_id=schema, metadata={"robot": robot})
        return out

    # ------------------------------------------------------------------ network thread: cheap
    def _enqueue(self, channel: int, payload: bytes) -> None:
        if not self._stop.is_set():
            self._queue.append((channel, payload, time.time_ns()))
            self._wake.set()

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        state_ch = self._channels["state"]
        last_backfill = time.monotonic()
        try:
            while True:
                self._wake.wait(0.1)
                self._wake.clear()
                self._drain(state_ch)
                now = time.monotonic()
                if self.backfill and now - last_backfill > 1.0:
                    self._backfill(older_than=BACKFILL_AFTER_S)
                    last_backfill = now
                if self._stop.is_set():
                    self._drain(state_ch)
                    return
        except OSError as exc:
            self.summary.error = self._os_reason(exc)
            self._stop.set()
        except Exception as exc:  # never die silently: the summary says what happened
            self.summary.error = f"{type(exc).__name__}: {exc}"
            self._stop.set()

    def _drain(self, state_ch: int) -> None:
        w = self._writer
        while self._queue:
            channel, payload, recv_ns = self._queue.popleft()
            if channel == state_ch:
                self._write_state(payload, recv_ns)
            else:
                w.add_message(channel_id=channel, log_time=recv_ns, publish_time=recv_ns, data=payload)
                if channel == self._channels["status"]:
                    self.summary.statuses += 1
                else:
                    self.summary.stream_messages += 1

    def _write_state(self, payload: bytes, recv_ns: int) -> None:
        seq, wall_time = codec.state_seq_and_wall_time(payload)
        wall_ns = int(wall_time * 1e9)
        if seq < self._next_seq and seq not in self._missing:
            return  # a duplicate (backfilled and then delivered late, or the reverse)
        s = self.summary
        if self._next_seq >= 0 and seq > self._next_seq:
            s.gaps.append((self._next_seq, seq - 1))
            now = time.monotonic()
            for missing in range(self._next_seq, seq):
                self._missing[missing] = now
        self._missing.pop(seq, None)
        if seq >= self._next_seq:
            self._next_seq = seq + 1
        if s.first_seq < 0 or seq < s.first_seq:
            s.first_seq = seq
        s.last_seq = max(s.last_seq, seq)
        s.ticks += 1
        self._writer.add_message(channel_id=self._channels["state"], log_time=wall_ns or recv_ns, publish_time=wall_ns,
                                 data=payload, sequence=seq & 0xFFFFFFFF)

    def _backfill(self, older_than: float) -> None:
        """Fetch missing states again from the server's history."""
        now = time.monotonic()
        due = sorted(s for s, t in self._missing.items() if now - t >= older_than)
        if not due:
            return
        try:
            records = self.arm.history_records(since_seq=due[0], until_seq=due[-1])
        except Exception:  # the server may be gone; what is missing stays counted
            return
        wanted = set(due)
        for rec, seq in zip(records, codec.record_seqs(records)):
            if int(seq) in wanted:
                self._write_state(rec.tobytes(), time.time_ns())
                self.summary.backfilled += 1

    # ------------------------------------------------------------------ end
    def stop(self) -> RecordingSummary:
        """Stop recording, fetch what is still missing, write the summary; returns it (also printed if lossy)."""
        if self._stopped:
            return self.summary
        for sub in self._subs:  # nothing new arrives while we finish
            self.arm.transport.unsubscribe(sub)
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=30)
        s = self.summary
        try:
            if self.backfill and not s.error:
                self._backfill(older_than=0.0)
            s.lost = len(self._missing)
            s.seconds = time.monotonic() - self._t0
            self._writer.add_metadata("vilc.recording", {k: json.dumps(v) for k, v in asdict(s).items()})
            self._writer.finish()
        except OSError as exc:
            s.error = s.error or self._os_reason(exc)
        finally:
            self._file.close()
            self._stopped = True
        try:
            s.bytes = self.path.stat().st_size
        except OSError:
            pass
        if s.lost or s.error:
            print(f"vilc recorder: {s}", file=sys.stderr)
        return s

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        s = self.stop()
        if s.error and exc[0] is None:
            raise RecorderError(f"the recording {self.path} was cut short: {s.error}")
