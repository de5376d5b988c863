"""The benchmark's targets table: each target is declared once (its bound gives both the text in the
table and the verdict), beside the figure it is about."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Target:
    """``value <= bound`` (or ``>=`` when ``at_least``), shown as ``"{label} ≤ {bound} {unit}"``."""

    bound: float
    unit: str = ""
    label: str = ""
    at_least: bool = False

    def __str__(self) -> str:
        unit = "" if not self.unit else (self.unit if self.unit in ("×", "%") else f" {self.unit}")
        return f"{self.label + ' ' if self.label else ''}{'≥' if self.at_least else '≤'} {self.bound:g}{unit}"

    def met(self, value: float) -> bool:
        return value >= self.bound if self.at_least else value <= self.bound


# the issues' targets, by what they bound
TICK_JOINT = Target(150, "µs", "p99")
PERIOD = Target(1050, "µs", "p99")
MISS_RATIO = Target(1.5, "×")
TICK_SKILL = Target(200, "µs", "p99")
STREAM_LATENCY = Target(1.5, "ms", "p99")
MODEL = {"32x16": Target(20, "µs", "p99"), "256x128x64": Target(40, "µs", "p99"),
         "32x16+rl": Target(40, "µs", "p99")}  # the RL model: no target of its own; the wide network's
RECORDER_COST = Target(10, "µs added")
ROUTER_RATIO = Target(1.1, "×")
SIM_RATE = {"table": Target(10, "× real time", at_least=True), "duplo": Target(5, "× real time", at_least=True)}
DUPLO_WALL = Target(300, "s")


def row_text(what: str, measured: str, target: str, met: bool | None) -> str:
    """A row whose target another module wrote as text beside its own verdict (fuzz, faults)."""
    verdict = "—" if met is None else ("met" if met else "**gap**")
    return f"| {what} | {measured} | {target} | {verdict} |"


def row(what: str, measured: str, target: Target | None = None, value: float | None = None) -> str:
    """A row; with a ``target``, its text and its verdict on ``value``."""
    if target is None:
        return row_text(what, measured, "", None)
    return row_text(what, measured, str(target), target.met(value))


def _loop_rows(r: dict) -> list[str]:
    lp, base = r["loop"], r["empty_loop"]
    c, p = lp["compute_us"], lp["period_us"]
    return [row("tick compute, joint impedance + model (p50 / p99)", f"{c['p50']:.0f} / {c['p99']:.0f} µs",
                TICK_JOINT, c["p99"]),
            row("tick period (p50 / p99)", f"{p['p50']:.0f} / {p['p99']:.0f} µs", PERIOD, p["p99"]),
            row("deadline misses, loop vs empty loop", f"{lp['deadline_misses']} vs {base['deadline_misses']} "
                f"({r['deadline_miss_ratio']:.2f}×) in {lp['seconds']:.0f} s each", MISS_RATIO, r["deadline_miss_ratio"])]


def _skills_rows(r: dict) -> list[str]:
    rows = []
    for name, label in (("cartesian_impedance", "Cartesian impedance"), ("variable_impedance", "variable impedance (streamed)")):
        c = r[name]["compute_us"]
        rows.append(row(f"tick compute, {label} (p50 / p99)", f"{c['p50']:.0f} / {c['p99']:.0f} µs", TICK_SKILL, c["p99"]))
    lat = r["stream"]["latency_us"]
    rows.append(row("stream latency, send → first tick that uses it (p50 / p99)",
                    f"{lat['p50'] / 1e3:.2f} / {lat['p99'] / 1e3:.2f} ms", STREAM_LATENCY, lat["p99"] / 1e3))
    rp = r["replacement"]
    rows.append(row_text("skill replacement", f"{rp['replacements']} switches, {rp['missing_ticks']} ticks missing, "
                         f"{rp['deadline_misses_at_switches']} deadline misses, switch tick "
                         f"{rp['switch_compute_us']['p50']:.0f} µs (p50)", "no missed tick", rp["missing_ticks"] == 0))
    return rows


def _model_rows(r: dict) -> list[str]:
    rows = []
    for name, target in MODEL.items():
        if name not in r:
            continue
        m = r[name]["model_us"]
        rows.append(row(f"model evaluation in the tick, {name} (p50 / p99)", f"{m['p50']:.1f} / {m['p99']:.1f} µs",
                        target, m["p99"]))
        ratio = r["deadline_miss_ratio"][name]
        rows.append(row(f"deadline misses with {name} vs empty loop",
                        f"{r[name]['deadline_misses']} vs {r['empty_loop']['deadline_misses']} ({ratio:.2f}×)",
                        MISS_RATIO, ratio))
    return rows


def _record_rows(r: dict) -> list[str]:
    t = r["tick_compute_us"]
    return [row_text("recording at 1 kHz", f"{r['recorded_ticks']} ticks in {r['recorded_seconds']:.0f} s, {r['lost']} lost, "
                     f"{r['live_gaps']} live gaps, {r['bytes_per_s'] / 1e3:.0f} kB/s", "0 lost in 60 s",
                     r["lost"] == 0 and r["recorded_seconds"] >= 59.5),
            row("recorder's cost on tick p99", f"{t['without_recorder']['p99']:.0f} → {t['with_recorder']['p99']:.0f} µs "
                f"({t['p99_added_us']:+.1f})", RECORDER_COST, t["p99_added_us"]),
            row("history fetch, 10 s (10 000 states)", f"{r['history_fetch_10s_s'] * 1e3:.0f} ms")]


def _router_rows(r: dict) -> list[str]:
    d, t = r["stream_direct"]["latency_us"], r["stream_router_tls"]["latency_us"]
    b, v = r["ticks_no_viewers"], r["ticks_with_viewers"]
    a = r.get("ticks_no_viewers_after", b)
    n = r["viewers"]
    rows = [row("stream latency through the router over TLS vs direct loopback (p50 / p99)",
                f"{t['p50'] / 1e3:.2f} / {t['p99'] / 1e3:.2f} ms vs {d['p50'] / 1e3:.2f} / {d['p99'] / 1e3:.2f} ms"),
            row(f"tick compute p99 with {n} viewers over the router vs none (before / after)",
                f"{v['compute_us']['p99']:.0f} vs {b['compute_us']['p99']:.0f} / {a['compute_us']['p99']:.0f} µs "
                f"({r['compute_p99_ratio']:.2f}×)", ROUTER_RATIO, r["compute_p99_ratio"]),
            row(f"deadline misses with {n} viewers over the router vs none (before / after)",
                f"{v['deadline_misses']} vs {b['deadline_misses']} / {a['deadline_misses']} ({r['deadline_miss_ratio']:.2f}×) "
                f"in {v['seconds']:.0f} s each; each viewer got {min(r['viewer_states_per_s']):.0f}–"
                f"{max(r['viewer_states_per_s']):.0f} states/s", ROUTER_RATIO, r["deadline_miss_ratio"])]
    pc = r.get("put_cost_us")
    if pc is not None:
        rows.append(row(f"one state put on the publishing thread (min / p50): router session with no viewer / "
                        f"with {n} TLS viewers / peer behind vilc router with {n}",
                        " / ".join(f"{pc[k]['min']:.1f}, {pc[k]['p50']:.0f}" for k in
                                   ("router_no_viewers", "router_viewers", "beside_router_viewers")) + " µs"))
    st = r.get("ticks_with_viewers_standalone_router")
    if st is not None:
        rows.append(row(f"publish cost on the loop thread (p50 / p99): none / {n} viewers via the server's "
                        "router / via vilc router beside it",
                        f"{b['publish_us']['p50']:.0f} / {b['publish_us']['p99']:.0f}, {v['publish_us']['p50']:.0f} / "
                        f"{v['publish_us']['p99']:.0f}, {st['publish_us']['p50']:.0f} / {st['publish_us']['p99']:.0f} µs"))
        rows.append(row(f"tick compute p99 / deadline misses with {n} viewers via vilc router beside the server",
                        f"{st['compute_us']['p99']:.0f} µs / {st['deadline_misses']}"))
    if "server_cpu" in v:
        rows.append(row(f"server process CPU with {n} viewers over the router vs none (before / after)",
                        f"{v['server_cpu']:.2f} vs {b['server_cpu']:.2f} / {a['server_cpu']:.2f} cores"))
    return rows


def _libfranka_rows(r: dict) -> list[str]:
    if "skipped" in r:
        return [row("libfranka backend against franky-sim", "skipped: " + r["skipped"])]
    lp, base = r["loop"], r["baseline_raw_pylibfranka"]
    return [row("libfranka backend against franky-sim: missed robot cycles",
                f"{lp['robot']['missed_cycles']} in {lp['robot']['robot_cycles']} "
                f"({lp['robot']['missed_fraction'] * 100:.2f} %) vs raw pylibfranka "
                f"{base['robot']['missed_cycles']} in {base['robot']['robot_cycles']} "
                f"({base['robot']['missed_fraction'] * 100:.2f} %); compute p50 / p99 "
                f"{lp['compute_us']['p50']:.0f} / {lp['compute_us']['p99']:.0f} µs")]


def _sim_rows(r: dict) -> list[str]:
    rows = []
    for case in r.get("cases", []):
        rows.append(row(f"lockstep, {case['scene']} scene, {case['controller']} impedance (sim-s per wall-s; per CPU-s "
                        "of server + client)", f"{case['rate']:.2f}× ({case['rate_cpu']:.2f}×); load {case['load']}",
                        SIM_RATE[case["scene"]], case["rate"]))
    d = r.get("duplo")
    if d is not None:
        t = d["timings"]
        phases = ", ".join(f"{k[:-2].replace('_', ' + ')} {v:.0f} s" for k, v in t.items()
                           if k.endswith("_s") and k != "total_s")
        rows.append(row(f"vilc duplo, {d['config']} ({t['workers']} worker{'s' if t['workers'] > 1 else ''})",
                        f"{t['total_s']:.0f} s: {phases}; load {d['load']}"))
    return rows


SECTIONS = (("loop", _loop_rows), ("skills", _skills_rows), ("model", _model_rows), ("record", _record_rows),
            ("router", _router_rows), ("sim", _sim_rows))


def markdown(results: dict) -> str:
    """The issues' targets beside what ``results`` (``vilc bench --json``) measured, as a Markdown table."""
    rows = ["| what | measured | target | |", "|---|---|---|---|"]
    if "calibration" in results:
        c = results["calibration"]
        stolen = f"; CPU steal {c['cpu_steal'] * 100:.1f} % over the run" if c.get("cpu_steal") is not None else ""
        rows.append(row("machine calibration (fixed pure-Python / numpy workload, min of runs)",
                        f"{c['python_us']:.0f} / {c['numpy_us']:.0f} µs; load {c['load']}{stolen}"))
    if results.get("server_settings"):
        rows.append(row("server settings (vilc bench --set)", ", ".join(f"`{kv}`" for kv in results["server_settings"])))
    for key, section in SECTIONS[:5]:
        if key in results:
            rows += section(results[key])
    if "fuzz" in results:
        from vilc.tools import fuzz

        rows += fuzz.markdown_rows(results["fuzz"], row_text)
    if "libfranka" in results:
        rows += _libfranka_rows(results["libfranka"])
    if "faults" in results:
        from vilc.tools import faults

        rows += faults.markdown_rows(results["faults"], row_text)
    if "sim" in results:
        rows += _sim_rows(results["sim"])
    return "\n".join(rows)
