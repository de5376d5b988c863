"""``vilc bench view``: what a ``vilc view`` page costs the 1 kHz tick, and how late it draws.

A realtime server (Duplo scene) runs joint moves throughout; the tick's compute time is read from the
server's history in windows of the same run, alternating: no viewer, a viewer (``vilc view`` at 30 Hz,
its page shown elsewhere), three times each — the figures are the medians of the windows' p99 — then
the viewer with a headless Chromium drawing its page on this machine. In the page's window it measures its end-to-end delay: the state's UNIX time to the browser's next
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
    if x.size == 0:  # no frame reached the page in the window (a starved software renderer)
        return {"p50": float("nan"), "p95": float("nan"), "p99": float("nan"), "max": float("nan")}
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


def bench_view(seconds: float = 10.0, rounds: int = 3, page: bool = True) -> dict:
    """Alternating windows of ``seconds`` without and with a viewer (``rounds`` of each, the viewer process
    started afresh each time), then one with the viewer and a local Chromium page; the tick's compute p99
    of each, the medians' ratio, and the page's delay."""
    seconds = min(seconds, 25.0)  # a window must fit in the server's 30 s history ring
    out: dict = {"seconds": seconds, "load_before": os.getloadavg()[0], "none": [], "viewer": [], "viewer_cores": []}
    log = Path(tempfile.mkstemp(prefix="vilc-view-bench-", suffix=".log")[1])
    with EmbeddedServer(clock="realtime", scene="duplo") as server, Arm(connect=server.endpoint) as arm:
        stop = threading.Event()
        mover = threading.Thread(target=_moves, args=(arm, stop), daemon=True)
        mover.start()
        time.sleep(2.0)
        for _ in range(rounds):
            out["none"].append(_window(arm, seconds))
            proc, url = browser.start_view(["--connect", server.endpoint, "--port", "0"], log)
            try:
                time.sleep(2.0)  # connected and drawing
                cpu0 = _cpu_s(proc.pid)
                out["viewer"].append(_window(arm, seconds))  # the viewer process alone (its page elsewhere)
                out["viewer_cores"].append((_cpu_s(proc.pid) - cpu0) / seconds)
            finally:
                browser.stop_view(proc)
            time.sleep(1.0)
        if page:
            proc, url = browser.start_view(["--connect", server.endpoint, "--port", "0"], log)
            d = browser.driver(1280, 800)
            try:
                browser.open_page(d, url)
                browser.dismiss_notifications(d)
                time.sleep(3.0)  # the meshes load
                d.execute_script(browser.DELAY_PROBE)
                out["viewer_and_page"] = _window(arm, 2 * seconds)  # and Chromium drawing the page on this machine
                probe = d.execute_script("return window.__vilc")
                delays, dom = np.asarray(probe["delays"]) * 1e3, np.asarray(probe["dom"]) * 1e3
                drawn = np.asarray(probe["drawn"])
                out["page"] = {"frames": int(delays.size), "delay_ms": _percentiles(delays),
                               "to_dom_ms": _percentiles(dom), "fps": float((drawn.size - 1) / (drawn[-1] - drawn[0]))
                               if drawn.size > 1 else 0.0, "chromium": browser.chromium_version()}
            finally:
                d.quit()
                browser.stop_view(proc)
        stop.set()
        mover.join(10.0)
    p99 = lambda ws: float(np.median([w["compute_us"]["p99"] for w in ws]))  # noqa: E731
    out["none_p99_us"], out["viewer_p99_us"] = p99(out["none"]), p99(out["viewer"])
    out["tick_p99_ratio"] = out["viewer_p99_us"] / out["none_p99_us"]
    if "viewer_and_page" in out:
        out["tick_p99_ratio_with_page"] = out["viewer_and_page"]["compute_us"]["p99"] / out["none_p99_us"]
    out["load_after"] = os.getloadavg()[0]
    return out


def markdown(r: dict) -> str:
    each = lambda k: ", ".join(f"{w['compute_us']['p99']:.0f}" for w in r[k])  # noqa: E731
    ratio = r["tick_p99_ratio"]
    rows = ["| what | measured | target | |", "|---|---|---|---|",
            f"| tick compute p99 with a 30 Hz viewer vs none (median of {len(r['none'])} alternating windows of "
            f"{r['seconds']:g} s; each: {each('viewer')} vs {each('none')} µs) | {r['viewer_p99_us']:.0f} vs "
            f"{r['none_p99_us']:.0f} µs ({(ratio - 1) * 100:+.1f} %) | ≤ +5 % | {'met' if ratio <= 1.05 else '**gap**'} |"]
    if "viewer_and_page" in r:
        rows.append(f"| the same with Chromium drawing the page on the server's machine (software WebGL) | "
                    f"{r['viewer_and_page']['compute_us']['p99']:.0f} vs {r['none_p99_us']:.0f} µs "
                    f"({(r['tick_p99_ratio_with_page'] - 1) * 100:+.1f} %) | | — |")
    page = r.get("page")
    if page:
        p95 = page["delay_ms"]["p95"]
        rows.append(f"| page end-to-end delay, state → drawn (p50 / p95), {page['frames']} frames at {page['fps']:.1f} "
                    f"fps | {page['delay_ms']['p50']:.0f} / {p95:.0f} ms (to the page's DOM: "
                    f"{page['to_dom_ms']['p50']:.0f} / {page['to_dom_ms']['p95']:.0f} ms) | p95 ≤ 100 ms | "
                    f"{'met' if p95 <= 100 else '**gap**'} |")
    rows.append(f"| viewer process CPU at 30 Hz | {np.median(r['viewer_cores']):.2f} cores | | — |")
    return "\n".join(rows)


def run(seconds: float, json_path: str | None) -> int:
    r = bench_view(seconds)
    text = json.dumps(r, indent=2)
    print(text)
    print(markdown(r))
    if json_path:
        Path(json_path).write_text(text)
    return 0
