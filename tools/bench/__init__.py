"""``vilc bench``: timings of the running system, each beside a baseline measured in the same run, and
a calibration figure of the machine (:mod:`.calibrate`) so that runs on different machines compare.

Machines are shared and noisy; the figures are for the README's benchmark section, not for tests.
One module per benchmark; :mod:`.report` declares the targets and writes the table.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from vilc.tools.bench.calibrate import calibrate, cpu_times, steal
from vilc.tools.bench.libfranka import bench_libfranka, robot_cycle_gaps
from vilc.tools.bench.loop import bench_loop, bench_model, bench_record, bench_skills
from vilc.tools.bench.report import Target, markdown
from vilc.tools.bench.router import _viewers_main, bench_router

__all__ = ["Target", "bench_libfranka", "bench_loop", "bench_model", "bench_record", "bench_router", "bench_skills",
           "calibrate", "main", "markdown", "robot_cycle_gaps", "run"]

WHAT = ("loop", "skills", "record", "model", "router", "libfranka", "inertia", "faults", "fuzz", "sim", "all")


def run(what: str, seconds: float, json_path: str | None, markdown_from: str | None = None,
        fuzz_messages: int = 100_000, seed: int = 0, fuzz_rate: float = 1000.0, workers: int = 0,
        server_settings: list[str] | None = None) -> int:
    if markdown_from:  # no measuring: the table of an earlier run's JSON
        results = json.loads(Path(markdown_from).read_text())
        print(markdown(results))
        if "inertia" in results:
            from vilc.tools import inertia_study

            print("\n" + inertia_study.markdown(results["inertia"]))
        return 0
    from vilc.tools.bench import common

    common.SERVER_SETTINGS[:] = server_settings or []
    cpu0 = cpu_times()
    results: dict = {"calibration": calibrate()}
    if common.SERVER_SETTINGS:
        results["server_settings"] = list(common.SERVER_SETTINGS)
    if what in ("loop", "all"):
        results["loop"] = bench_loop(seconds)
    if what in ("skills", "all"):
        results["skills"] = bench_skills(min(seconds, 20.0))
    if what in ("model", "all"):
        results["model"] = bench_model(min(seconds, 20.0))
    if what in ("record", "all"):
        results["record"] = bench_record(max(seconds, 60.0) if what == "all" else seconds)
    if what in ("router", "all"):
        results["router"] = bench_router(min(seconds, 10.0) if what == "all" else seconds)
    if what in ("fuzz", "all"):  # hostile messages on every key while a client holds the arm
        from vilc.tools import fuzz

        results["fuzz"] = fuzz.run(fuzz_messages, seed=seed, rate_hz=fuzz_rate, hostile_window_s=min(seconds, 10.0),
                                   log=lambda m: print(m, file=sys.stderr))
    if what in ("libfranka", "all"):  # skipped, with the reason, without pylibfranka and franky-sim
        results["libfranka"] = bench_libfranka(min(seconds, 20.0) if what == "all" else seconds)
    if what in ("faults", "all"):
        from vilc.tools import faults

        results["faults"] = faults.bench_faults()
    if what in ("sim", "all"):  # lockstep: simulated seconds per wall second, and vilc duplo's phases
        from vilc.tools.bench.sim import bench_sim

        results["sim"] = bench_sim(min(seconds, 10.0), workers=workers)
    if what in ("inertia", "all"):  # lockstep, so not timed: a stability study of inertia shaping
        from vilc.tools import inertia_study

        results["inertia"] = inertia_study.run()
        print(inertia_study.markdown(results["inertia"]), file=sys.stderr)
    # the host's share of the CPUs over the whole run, beside the calibration: a noisy neighbour slows
    # the figures after the calibration as much as the calibration itself
    results["calibration"]["cpu_steal"] = steal(cpu0, cpu_times())
    text = json.dumps(results, indent=2)
    print(text)
    print(markdown(results), file=sys.stderr)
    if json_path:
        Path(json_path).write_text(text)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m vilc.tools.bench libfranka SECONDS``: one benchmark's JSON on one line (the libfranka
    benchmark runs so inside its network namespace); ``vilc bench`` is the command for people."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) == 4 and args[0] == "viewers":  # bench_router's viewer sessions: ENDPOINT TLS_DIR N
        return _viewers_main(args[1], args[2], int(args[3]))
    if len(args) != 2 or args[0] != "libfranka":
        print("usage: python -m vilc.tools.bench libfranka SECONDS   (or: vilc bench --help)", file=sys.stderr)
        return 2
    print(json.dumps(bench_libfranka(float(args[1]))))
    return 0

