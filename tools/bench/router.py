"""``vilc bench router``: the stream and the tick through the Control PC's router over TLS, with viewers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from vilc.client import Arm
from vilc.tools.bench.common import _cpu_seconds, _pct, collect, tick_stats
from vilc.tools.bench.loop import _moves, _variable_stream, stream_latencies
from vilc.tools.embedded import EmbeddedServer


def _stream_latency_rounds(arms: dict[str, Arm], seconds: float, rounds: int = 3) -> dict[str, dict]:
    """A variable-impedance stream from each of ``arms`` in turn, ``rounds`` times, ``seconds`` in all per arm
    (alternating, so that the machine's drifting load falls on each alike): each one's send → first-use latency."""
    lat: dict[str, list] = {name: [] for name in arms}
    sent_n = dict.fromkeys(arms, 0)
    for _ in range(rounds):
        for name, arm in arms.items():
            sent: list = []
            arm.take_control(force=True)  # each arm is a client of its own (its own session): one commands at a time
            cols = collect(arm, seconds / rounds, lambda a, stop: _variable_stream(a, stop, sent))
            lat[name].append(stream_latencies(cols, sent))
            sent_n[name] += len(sent)
    out = {}
    for name, parts in lat.items():
        x = np.concatenate(parts)
        out[name] = {"messages": sent_n[name], "used": int(x.size), "latency_us": _pct(x)}
    return out


def bench_router(seconds: float = 10.0, viewers: int = 8) -> dict:
    """The server as the Control PC's router (``--router --tls-dir``), on loopback addresses: stream latency
    from a commander through the router over mutual TLS against the direct loopback link to the same
    server, and tick compute / deadline misses during joint moves with ``viewers`` viewer sessions
    subscribed to the state over TLS against none (the mean of a run before and one after) — all in the
    same run.

    The viewers are Zenoh client sessions in one separate process at the lowest priority (nice 19: they
    stand in for other machines), each counting its states in a trivial callback, so that what is
    measured is the router's fan-out and encryption, not the viewers' decoding. ``publish_us`` is the
    loop thread's own cost of publishing a state (in the slack after the tick, not in its compute). The
    same viewers are measured once more through ``vilc router`` beside the server (the alternative
    layout), where the server publishes to one face whatever the number of viewers."""
    from vilc.tools import certs

    out: dict = {"viewers": viewers}
    with tempfile.TemporaryDirectory(prefix="vilc-bench-router-") as d:
        lab = Path(d)
        certs.make_server(lab, ["127.0.0.1"])
        certs.make_client(lab, "commander", "bench")
        certs.make_client(lab, "viewer", "bench")
        from vilc.tools.embedded import free_port

        out["put_cost_us"] = router_put_cost(lab, viewers)
        tls_ep = f"tls/127.0.0.1:{free_port()}"
        with EmbeddedServer(clock="realtime", extra=["--router", "--tls-dir", str(lab / "server"), "--listen", tls_ep]) as server:
            direct = Arm(connect=server.endpoint)
            routed = Arm(connect=tls_ep, tls=lab / "commander-bench")
            time.sleep(0.5)
            lat = _stream_latency_rounds({"stream_direct": direct, "stream_router_tls": routed}, seconds)
            out.update(lat)
            routed.close()
            pid = server.proc.pid
            out["ticks_no_viewers"] = _ticks_and_publish(direct, seconds, pid)
            out["ticks_with_viewers"], out["viewer_states_per_s"] = _with_viewers(
                direct, seconds, pid, tls_ep, lab / "viewer-bench", viewers)
            # the same viewers through a router of its own beside the server (vilc router)
            side_ep = f"tls/127.0.0.1:{free_port()}"
            router = subprocess.Popen([sys.executable, "-m", "vilc.tools.cli", "router", "--tls-dir", str(lab / "server"),
                                       "--listen", side_ep, "--connect", server.endpoint], stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True)
            try:
                if not router.stdout.readline().startswith("vilc router ready"):
                    raise RuntimeError("vilc router did not start")
                out["ticks_with_viewers_standalone_router"], out["viewer_states_per_s_standalone_router"] = (
                    _with_viewers(direct, seconds, pid, side_ep, lab / "viewer-bench", viewers))
            finally:
                router.terminate()
                router.wait(10)
            out["ticks_no_viewers_after"] = _ticks_and_publish(direct, seconds, pid)
            direct.close()
    # the baseline is the mean of the runs before and after the viewers: the machine's load drifts
    before, busy, after = out["ticks_no_viewers"], out["ticks_with_viewers"], out["ticks_no_viewers_after"]
    base_p99 = (before["compute_us"]["p99"] + after["compute_us"]["p99"]) / 2
    base_misses = (before["deadline_misses"] + after["deadline_misses"]) / 2
    out["compute_p99_ratio"] = busy["compute_us"]["p99"] / max(base_p99, 1e-9)
    out["deadline_miss_ratio"] = (busy["deadline_misses"] / base_misses) if base_misses else (
        0.0 if busy["deadline_misses"] == 0 else float("inf"))
    return out


def router_put_cost(lab: Path, viewers: int = 8, n: int = 3000) -> dict:
    """What one state put costs the publishing thread [us] (min / p50 / p90 of ``n`` puts of 600 bytes, one
    every 0.5 ms — a min-of-N figure the machine's load hardly moves): on a router session with no
    subscriber and with ``viewers`` TLS viewers, and on a peer session behind ``vilc router`` with the same
    viewers. ``lab``: a ``vilc certs`` folder whose server certificate names 127.0.0.1."""
    import zenoh

    from vilc.protocol import session
    from vilc.protocol.keys import Keys
    from vilc.tools.embedded import free_port

    key = Keys("panda").state
    payload = bytes(600)  # about one state record

    def cost(pub) -> dict:
        ts = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            pub.put(payload)
            ts.append(time.perf_counter_ns() - t0)
            time.sleep(0.0005)
        x = np.sort(np.array(ts, dtype=float)) / 1e3
        return {"min": float(x[0]), "p50": float(np.percentile(x, 50)), "p90": float(np.percentile(x, 90))}

    def publisher(conf: dict):
        s = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        return s, s.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP,
                                      priority=zenoh.Priority.REAL_TIME, express=True)

    def viewers_on(endpoint: str) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-m", "vilc.tools.bench", "viewers", endpoint, str(lab / "viewer-bench"),
                                 str(viewers)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        if not proc.stdout.readline().startswith("ready"):
            raise RuntimeError("the viewer sessions did not open")
        time.sleep(1.0)  # their subscriptions reach the publisher
        return proc

    out: dict = {}
    tls_ep = f"tls/127.0.0.1:{free_port()}"
    s, pub = publisher(session.session_config(listen=[f"tcp/127.0.0.1:{free_port()}", tls_ep], mode="router",
                                              tls=session.TlsFiles.from_dir(lab / "server"), robot="panda"))
    out["router_no_viewers"] = cost(pub)
    proc = viewers_on(tls_ep)
    out["router_viewers"] = cost(pub)
    proc.communicate("\n", timeout=30)
    s.close()
    local, tls_ep = f"tcp/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    s, pub = publisher(session.session_config(listen=[local]))
    router = subprocess.Popen([sys.executable, "-m", "vilc.tools.cli", "router", "--tls-dir", str(lab / "server"),
                               "--listen", tls_ep, "--connect", local], stdout=subprocess.PIPE, text=True)
    try:
        if not router.stdout.readline().startswith("vilc router ready"):
            raise RuntimeError("vilc router did not start")
        proc = viewers_on(tls_ep)
        out["beside_router_viewers"] = cost(pub)
        proc.communicate("\n", timeout=30)
    finally:
        router.terminate()
        router.wait(10)
        s.close()
    return out


def _with_viewers(arm: Arm, seconds: float, pid: int, endpoint: str, tls_dir: Path, n: int) -> tuple[dict, list]:
    """:func:`_ticks_and_publish` while ``n`` viewer sessions (another process) subscribe through ``endpoint``;
    also returns the states per second each viewer got."""
    proc = subprocess.Popen([sys.executable, "-m", "vilc.tools.bench", "viewers", endpoint, str(tls_dir), str(n)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        ready = proc.stdout.readline()
        if not ready.startswith("ready"):
            raise RuntimeError(f"the viewer sessions did not open: {ready!r}")
        time.sleep(0.5)
        ticks = _ticks_and_publish(arm, seconds, pid)
    finally:
        counts, _ = proc.communicate("\n", timeout=30)  # stdin closed: the viewers print their counts
    return ticks, json.loads(counts.strip().splitlines()[-1])["states_per_s"]


def _ticks_and_publish(arm: Arm, seconds: float, pid: int) -> dict:
    """Joint moves for ``seconds``: the tick statistics, the loop thread's cost of publishing each state, and
    the server process's CPU time per second of wall time (all its threads: the loop, Zenoh's routing and
    encryption) — a figure the machine's other load hardly changes."""
    cpu0, t0 = _cpu_seconds(pid), time.monotonic()
    cols = collect(arm, seconds, _moves)
    cpu = (_cpu_seconds(pid) - cpu0) / (time.monotonic() - t0)
    return {**tick_stats(cols), "publish_us": _pct(cols["publish_ns"].astype(float) / 1e3), "server_cpu": cpu}


def _viewers_main(endpoint: str, tls_dir: str, n: int) -> int:
    """``n`` viewer sessions on ``endpoint`` counting state samples until stdin closes; prints their rates."""
    import zenoh

    from vilc.protocol import session
    from vilc.protocol.keys import Keys

    # the viewers stand in for other machines: on this one they take only the CPU the server leaves
    os.nice(19)
    conf = json.dumps(session.session_config(connect=[endpoint], tls=session.TlsFiles.from_dir(tls_dir), mode="client"))
    counts = [0] * n
    sessions = []
    for i in range(n):
        s = zenoh.open(zenoh.Config.from_json5(conf))

        def count(_sample, i=i) -> None:
            counts[i] += 1

        s.declare_subscriber(Keys("panda").state, zenoh.handlers.Callback(count, indirect=False))
        sessions.append(s)
    t0 = time.monotonic()
    print("ready", flush=True)
    sys.stdin.readline()
    elapsed = time.monotonic() - t0
    print(json.dumps({"states_per_s": [c / elapsed for c in counts]}), flush=True)
    for s in sessions:
        s.close()
    return 0
