"""Telemetry: recordings that any MCAP reader opens, nothing lost, history queries, the loader, faults."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory

from vilc.client import Arm, Sim
from vilc.client import recorder as recorder_mod
from vilc.client.recorder import RecorderError
from vilc.client.recording import RecordingError, iter_state, load
from vilc.protocol import codec
from vilc.tools.embedded import EmbeddedServer

POSTURES = ([0.3, -0.5, 0.2, -2.2, 0.1, 1.8, 0.6], [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


@pytest.fixture(scope="module")
def server():
    with EmbeddedServer(clock="lockstep") as s:
        yield s


@pytest.fixture(scope="module")
def recorded(server, tmp_path_factory):
    """10 s of robot time in lockstep: moves, a stream, a stop."""
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    with Arm(connect=server.endpoint) as arm, Sim(connect=server.endpoint) as sim:
        sim.reset()
        with arm.record(path) as rec:
            t0 = arm.state.time
            i = 0
            while arm.state.time - t0 < 8.0:
                arm.goto_joints(POSTURES[i % 2], 1.5)
                i += 1
            with sim.lockstep(arm) as clock:
                stream = arm.start_impedance_stream(stiffness=[600] * 3 + [40] * 3, timeout_s=1.0)
                clock.follow(stream)
                T = arm.get_pose().copy()
                for k in range(200):
                    T[1, 3] += 1e-4
                    stream.send(T, stiffness=[600 + k] * 3 + [40] * 3)
                    clock.step(10)
                stream.close()
                clock.step(10)
            arm.wait_for_state(arm.state.seq + 10)
        history = arm.history_records(since_seq=rec.summary.first_seq, until_seq=rec.summary.last_seq)
    return path, rec.summary, history


@pytest.mark.timeout(300)
def test_any_mcap_reader_opens_it_with_the_protobuf_schemas(recorded):
    path, summary, _ = recorded
    assert summary.lost == 0 and summary.error == ""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summ = reader.get_summary()
        assert summ is not None and summ.statistics.chunk_count > 1  # chunked and indexed
        schemas = {s.name for s in summ.schemas.values()}
        assert schemas == {"vilc.State", "vilc.StatusUpdate", "vilc.StreamTarget"}
        seqs, times = [], []
        for schema, _channel, _message, proto in reader.iter_decoded_messages(topics=["/vilc/panda/state"]):
            assert schema.name == "vilc.State" and schema.encoding == "protobuf"
            seqs.append(proto.seq)
            times.append(proto.time)
    seqs = np.array(seqs)
    assert seqs.size == summary.ticks == summary.last_seq - summary.first_seq + 1
    assert np.array_equal(np.sort(seqs), np.arange(summary.first_seq, summary.last_seq + 1))
    assert max(times) - min(times) >= 10.0


@pytest.mark.timeout(300)
def test_loader_columns_equal_what_was_published(recorded):
    path, summary, history = recorded
    rec = load(path)
    assert rec.ticks == summary.ticks and rec.gaps() == []
    published = codec.state_columns(history)
    for name in ("seq", "time", "q", "dq", "tau_J", "O_T_EE", "O_F_ext_hat_K", "tau_c", "K", "stream_seq"):
        assert np.array_equal(rec.state[name], published[name]), name
    # commands and stream: every accepted request is there, and the streamed stiffness in order
    names = {r.name for r in rec.skills.values()}
    assert {"goto_joints", "impedance_stream"} <= names
    assert rec.stream["seq"].size == 200
    assert np.array_equal(rec.stream["stiffness"][:, 0], 600.0 + np.arange(200))
    assert rec.metadata["vilc.server"]["backend"] == "mujoco" and rec.metadata["vilc.server"]["clock"] == "lockstep"
    assert rec.summary["ticks"] == summary.ticks
    states = [s.state for s in rec.statuses]
    assert states.count(3) >= 5  # SKILL_DONE of the moves


@pytest.mark.timeout(300)
def test_iter_state_batches_match_load(recorded):
    path, summary, _ = recorded
    batches = list(iter_state(path, batch=1000))
    assert all(b["seq"].size <= 1000 for b in batches)
    seq = np.concatenate([b["seq"] for b in batches])
    assert np.array_equal(np.sort(seq), load(path).state["seq"])


@pytest.mark.timeout(120)
def test_history_returns_the_last_seconds(server):
    with Arm(connect=server.endpoint) as arm:
        arm.goto_joints(POSTURES[0], 6.0)
        arm.goto_joints(POSTURES[1], 6.0)  # >= 12 s of robot time kept
        t0 = time.perf_counter()
        cols = arm.history(seconds=10.0)
        elapsed = time.perf_counter() - t0
        assert cols["seq"].size == 10000
        assert np.all(np.diff(cols["seq"].astype(np.int64)) == 1)
        assert cols["time"][-1] - cols["time"][0] == pytest.approx(9.999, abs=1e-6)
        assert elapsed < 10.0  # sanity only; vilc bench record measures it


@pytest.mark.timeout(120)
def test_a_killed_recorder_leaves_completed_chunks_readable(tmp_path):
    path = tmp_path / "killed.mcap"
    with EmbeddedServer(clock="realtime") as server:
        proc = subprocess.Popen([sys.executable, "-m", "vilc.tools.cli", "record", "--out", str(path), "--connect",
                                 server.endpoint], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            assert "recording" in proc.stdout.readline()
            time.sleep(4.0)
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
    with pytest.raises(RecordingError, match=r"killed.mcap: broken at byte \d+ of \d+ after \d+ complete chunks"):
        load(path)
    rec = load(path, recover=True)
    assert rec.truncated and rec.summary is None
    assert rec.ticks > 2000  # about 4 s at 1 kHz, minus the chunk that was being written
    assert np.all(np.diff(rec.state["seq"].astype(np.int64)) > 0)
    # (a live gap is backfilled a second later; a killed recorder keeps whatever it had)
    # the mcap library's own streaming reader reads the same completed chunks
    with open(path, "rb") as f:
        n = 0
        try:
            for _ in NonSeekingReader(f).iter_messages(topics=["/vilc/panda/state"], log_time_order=False):
                n += 1
        except Exception:
            pass
    assert n >= rec.ticks


@pytest.mark.timeout(120)
def test_unusable_destinations_fail_at_start(server, tmp_path, monkeypatch):
    with Arm(connect=server.endpoint) as arm:
        with pytest.raises(RecorderError, match="does not exist; create it first"):
            arm.record(tmp_path / "no" / "such" / "dir" / "x.mcap")
        with pytest.raises(RecorderError, match="is a folder"):
            arm.record(tmp_path)
        if os.path.exists("/dev/full"):
            with pytest.raises(RecorderError, match="disk of /dev/full is full"):
                arm.record("/dev/full")
        monkeypatch.setattr(recorder_mod.shutil, "disk_usage", lambda p: type("U", (), {"free": 10 << 20})())
        with pytest.raises(RecorderError, match=r"only 10.5 MB free on its disk"):
            arm.record(tmp_path / "small.mcap")


@pytest.mark.timeout(120)
def test_truncated_or_corrupt_files_name_where_they_broke(recorded, tmp_path):
    path, _, _ = recorded
    data = Path(path).read_bytes()
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match=r"truncated.mcap: broken at byte \d+"):
        load(truncated)
    # damage the compressed data of the second chunk (found with mcap's own reader)
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as f:
        chunk = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)][1]
    at = data.index(chunk.data) + len(chunk.data) // 2
    damaged = bytearray(data)
    damaged[at : at + 64] = bytes(b ^ 0xFF for b in damaged[at : at + 64])
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(bytes(damaged))
    with pytest.raises(RecordingError, match=r"corrupt.mcap: broken at byte \d+"):
        load(corrupt)
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("hello")
    with pytest.raises(RecordingError, match="notes.mcap"):
        load(not_mcap)
    with pytest.raises(RecordingError, match="cannot open it"):
        load(tmp_path / "missing.mcap")
