"""``vilc bench view``: what a ``vilc view`` page costs the 1 kHz tick, and how late it draws.

A realtime server (Duplo scene) runs joint moves throughout; the tick's compute time is read from the
server's history in windows of the same run: no viewer; a viewer (``vilc view`` at 30 Hz, its page
shown elsewhere); the same viewer with a headless Chromium drawing its page on this machine; no viewer
again — the baseline is the mean of the first and last. In the page's window it measures its end-to-end delay: the state's UNIX time to the browser's next
painted frame after it showed that state (``browser.DELAY_PROBE``).
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from vilc.client import Arm
from vilc.tools.embedded import EmbeddedServer
from vilc.tools.view import browser

POSTURES = ((0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785), (0.4, -0.5, 0.3, -2.1, 0.1, 1.8, 0.5))


def _percentiles(x: np.ndarray) -> dict:
    return {"p50": float(np.percentile(x, 50)), "p95": float(np.percentile(x, 95)), "p99": float(np.percentile(x, 99)),
            "max": float(x.max())}


def _window(arm: Arm, seconds: float) -> dict:
    """The ticks of the next ``seconds``: compute [µs] percentiles and deadline misses."""
    first = arm.state.seq + 1
    time.sleep(seconds)
    last = arm.state.seq
    cols = arm.history(since_seq=first, until_seq=last)
    compute = cols["compute_ns"].astype(float) / 1e3
    return {"ticks": int(compute.size), "compute_us": _percentiles(compute),
            "deadline_misses": int(cols["deadline_misses"][-1] - cols["deadline_misses"][0])}


def _moves(arm: Arm, stop: threading.Event) -> None:
    i = 0
    while not stop.is_set():
        arm.goto_joints(POSTURES[i % 2], duration=1.5)
        i += 1


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_view(seconds: float = 15.0, page: bool = True) -> dict:
    """The three windows' figures, the tick p99's ratio viewer / baseline, and the page's delay."""
    seconds = min(seconds, 25.0)  # a window must fit in the server's 30 s history ring
    out: dict = {"seconds": seconds, "load_before": os.getloadavg()[0]}
    with EmbeddedServer(clock="realtime", scene="duplo") as server, Arm(connect=server.endpoint) as arm:
        stop = threading.Event()
        mover = threading.Thread(target=_moves, args=(arm, stop), daemon=True)
        mover.start()
        time.sleep(2.0)
        out["none_before"] = _window(arm, seconds)
        log = Path(tempfile.mkstemp(prefix="vilc-view-bench-", suffix=".log")[1])
        proc, url = browser.start_view(["--connect", server.endpoint, "--port", "0"], log)
        d = None
        try:
            time.sleep(2.0)
            cpu0 = _cpu_s(proc.pid)
            out["viewer"] = _window(arm, seconds)  # the viewer process alone (its page on another machine)
            out["viewer_process_cores"] = (_cpu_s(proc.pid) - cpu0) / seconds
            if page:
                d = browser.driver(1280, 800)
                browser.open_page(d, url)
                browser.dismiss_notifications(d)
                time.sleep(3.0)  # the meshes load
                d.execute_script(browser.DELAY_PROBE)
            if d is not None:
                cpu0 = _cpu_s(proc.pid)
                out["viewer_and_page"] = _window(arm, seconds)  # and Chromium drawing the page on this machine
                out["viewer_process_cores_with_page"] = (_cpu_s(proc.pid) - cpu0) / seconds
                probe = d.execute_script("return window.__vilc")
                delays, dom = np.asarray(probe["delays"]) * 1e3, np.asarray(probe["dom"]) * 1e3
                drawn = np.asarray(probe["drawn"])
                out["page"] = {"frames": int(delays.size), "delay_ms": _percentiles(delays),
                               "to_dom_ms": _percentiles(dom), "fps": float((drawn.size - 1) / (drawn[-1] - drawn[0]))
                               if drawn.size > 1 else 0.0, "chromium": browser.chromium_version()}
        finally:
            if d is not None:
                d.quit()
            browser.stop_view(proc)
        time.sleep(2.0)
        out["none_after"] = _window(arm, seconds)
        stop.set()
        mover.join(10.0)
    base = (out["none_before"]["compute_us"]["p99"] + out["none_after"]["compute_us"]["p99"]) / 2
    out["tick_p99_ratio"] = out["viewer"]["compute_us"]["p99"] / base
    if "viewer_and_page" in out:
        out["tick_p99_ratio_with_page"] = out["viewer_and_page"]["compute_us"]["p99"] / base
    out["load_after"] = os.getloadavg()[0]
    return out


def markdown(r: dict) -> str:
    b, v, a = (r[k]["compute_us"]["p99"] for k in ("none_before", "viewer", "none_after"))
    ratio = r["tick_p99_ratio"]
    rows = ["| what | measured | target | |", "|---|---|---|---|",
            f"| tick compute p99 with a 30 Hz viewer vs none (before / after) | {v:.0f} vs {b:.0f} / "
            f"{a:.0f} µs ({(ratio - 1) * 100:+.1f} %) | ≤ +5 % | {'met' if ratio <= 1.05 else '**gap**'} |"]
    if "viewer_and_page" in r:
        vp, rp = r["viewer_and_page"]["compute_us"]["p99"], r["tick_p99_ratio_with_page"]
        rows.append(f"| the same with Chromium drawing the page on the server's machine (software WebGL) | {vp:.0f} vs "
                    f"{b:.0f} / {a:.0f} µs ({(rp - 1) * 100:+.1f} %) | | — |")
    page = r.get("page")
    if page:
        p95 = page["delay_ms"]["p95"]
        rows.append(f"| page end-to-end delay, state → drawn (p50 / p95), {page['frames']} frames at {page['fps']:.1f} "
                    f"fps | {page['delay_ms']['p50']:.0f} / {p95:.0f} ms (to the page's DOM: "
                    f"{page['to_dom_ms']['p50']:.0f} / {page['to_dom_ms']['p95']:.0f} ms) | p95 ≤ 100 ms | "
                    f"{'met' if p95 <= 100 else '**gap**'} |")
    rows.append(f"| viewer process CPU | {r['viewer_process_cores']:.2f} cores | | — |")
    return "\n".join(rows)


def run(seconds: float, json_path: str | None) -> int:
    r = bench_view(seconds)
    text = json.dumps(r, indent=2)
    print(text)
    print(markdown(r))
    if json_path:
        Path(json_path).write_text(text)
    return 0
