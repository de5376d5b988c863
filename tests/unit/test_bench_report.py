"""The benchmark's targets table: each verdict follows the figure it is about."""

from vilc.tools import bench


def _pct(p50, p99):
    return {"p50": p50, "p99": p99, "max": p99 * 2}


def _results(loop_p99: float, model_p99: float, lost: int) -> dict:
    return {
        "loop": {"loop": {"compute_us": _pct(40, loop_p99), "period_us": _pct(1000, 1010), "deadline_misses": 3,
                          "seconds": 20.0},
                 "empty_loop": {"deadline_misses": 4}, "deadline_miss_ratio": 0.75},
        "model": {"32x16": {"model_us": _pct(10, model_p99), "deadline_misses": 1},
                  "256x128x64": {"model_us": _pct(30, 59.0), "deadline_misses": 9},
                  "empty_loop": {"deadline_misses": 4},
                  "deadline_miss_ratio": {"32x16": 0.25, "256x128x64": 2.25}},
        "record": {"recorded_ticks": 60000, "recorded_seconds": 60.0, "lost": lost, "live_gaps": 0,
                   "bytes_per_s": 3e5, "history_fetch_10s_s": 0.1,
                   "tick_compute_us": {"without_recorder": _pct(40, 130), "with_recorder": _pct(40, 135),
                                       "p99_added_us": 5.0}},
        "libfranka": {"skipped": "no franky-sim here"},
    }


def _verdict(table: str, what: str) -> str:
    row = next(line for line in table.splitlines() if line.startswith(f"| {what}"))
    return row.rstrip(" |").rsplit("|", 1)[-1].strip()


def test_verdicts_follow_the_figures():
    good = bench.markdown(_results(loop_p99=120.0, model_p99=19.0, lost=0))
    assert _verdict(good, "tick compute, joint impedance") == "met"
    assert _verdict(good, "model evaluation in the tick, 32x16") == "met"
    assert _verdict(good, "deadline misses with 256x128x64") == "**gap**"  # 2.25x the empty loop's
    assert _verdict(good, "recording at 1 kHz") == "met"
    assert "120 µs" in good and "skipped: no franky-sim here" in good
    bad = bench.markdown(_results(loop_p99=151.0, model_p99=21.0, lost=1))
    assert _verdict(bad, "tick compute, joint impedance") == "**gap**"
    assert _verdict(bad, "model evaluation in the tick, 32x16") == "**gap**"
    assert _verdict(bad, "recording at 1 kHz") == "**gap**"


def test_router_rows_follow_the_figures():
    def ticks(p99: float, misses: int) -> dict:
        return {"compute_us": _pct(60, p99), "deadline_misses": misses, "seconds": 10.0}

    r = {"viewers": 8, "stream_direct": {"latency_us": _pct(500, 1200)}, "stream_router_tls": {"latency_us": _pct(600, 1400)},
         "ticks_no_viewers": ticks(130, 20), "ticks_with_viewers": ticks(140, 21), "compute_p99_ratio": 140 / 130,
         "deadline_miss_ratio": 21 / 20, "viewer_states_per_s": [990.0, 1000.0]}
    table = bench.markdown({"router": r})
    assert "0.60 / 1.40 ms vs 0.50 / 1.20 ms" in table
    assert _verdict(table, "tick compute p99 with 8 viewers") == "met"  # 1.08x
    assert _verdict(table, "deadline misses with 8 viewers") == "met" and "990–1000 states/s" in table
    r["ticks_with_viewers"], r["compute_p99_ratio"] = ticks(150, 21), 150 / 130
    assert _verdict(bench.markdown({"router": r}), "tick compute p99 with 8 viewers") == "**gap**"  # 1.15x


def _window(rate, misses, seconds=10.0):
    return {"seconds": seconds, "ticks": int(rate * seconds), "rate_hz": rate, "deadline_misses": misses,
            "misses_per_s": misses / seconds, "messages_per_s": 1000.0, "load_average": 2.0}


def _fuzz(unanswered=0, crashes=0, joint=0, growth=5.0, hostile_rate=995.0, hostile_misses=12):
    return {"fuzz": {
        "loop_quiet": _window(999.0, 10), "loop_hostile": _window(hostile_rate, hostile_misses),
        "loop_info": _window(998.0, 30),
        "messages": 120000, "queries": 90000, "answered": 90000 - unanswered, "refused": 20000,
        "unanswered": unanswered, "crashes": crashes,
        "limits": {"torque_limit": 0, "torque_rate_limit": 0, "joint_limit": joint, "ticks": 150000, "missing_ticks": 0},
        "limit_violations": joint,
        "rss": {"after_warmup_kib": 280 * 1024, "end_kib": int((280 + growth) * 1024), "growth_mib": growth,
                "bound_mib": 64.0}}}


def test_the_fuzz_rows_follow_the_figures():
    good = bench.markdown(_fuzz())
    assert _verdict(good, "loop under 1000 hostile messages/s") == "met"  # 995 Hz, 1.2x per second
    assert _verdict(good, "loop under 1000 info queries/s") == "**gap**"  # 3x the misses of none
    assert _verdict(good, "fuzz: messages sent") == "met"
    assert _verdict(good, "fuzz: limit violations") == "met"
    assert _verdict(good, "fuzz: server RSS growth") == "met"
    bad = bench.markdown(_fuzz(unanswered=1, joint=3, growth=65.0, hostile_rate=989.0))
    assert _verdict(bad, "loop under 1000 hostile messages/s") == "**gap**"
    assert _verdict(bad, "fuzz: messages sent") == "**gap**"
    assert _verdict(bad, "fuzz: limit violations") == "**gap**"
    assert _verdict(bad, "fuzz: server RSS growth") == "**gap**"
    assert "0, 0, 3 in 150000 ticks" in bad


def _case(scene: str, controller: str, rate: float) -> dict:
    return {"scene": scene, "controller": controller, "sim_s": 10.0, "wall_s": 10.0 / rate, "cpu_s": 5.0, "rate": rate,
            "rate_cpu": 2.0, "load": "1.00, 1.00, 1.00"}


def test_the_sim_rows_and_the_calibration_follow_the_figures():
    r = {"calibration": {"python_us": 700.0, "numpy_us": 2100.0, "load": "0.50, 0.40, 0.30"},
         "sim": {"cases": [_case("table", "joint", 10.5), _case("table", "cartesian", 9.0),
                           _case("duplo", "cartesian", 5.2)],
                 "duplo": {"config": "--demos 1 --online-runs 2", "load": "2.00, 2.00, 2.00",
                           "timings": {"start_s": 8.0, "teach_execute_s": 25.0, "train_s": 13.0, "online_s": 51.0,
                                       "workers": 2, "total_s": 107.0}}}}
    table = bench.markdown(r)
    assert "700 / 2100 µs; load 0.50, 0.40, 0.30 |" in table
    r["calibration"]["cpu_steal"] = 0.063
    assert "700 / 2100 µs; load 0.50, 0.40, 0.30; CPU steal 6.3 % over the run |" in bench.markdown(r)
    assert _verdict(table, "lockstep, table scene, joint") == "met"  # 10.5x against >= 10x
    assert _verdict(table, "lockstep, table scene, cartesian") == "**gap**"
    assert _verdict(table, "lockstep, duplo scene, cartesian") == "met"  # 5.2x against >= 5x
    assert "≥ 5 × real time" in table
    assert "107 s: start 8 s, teach + execute 25 s, train 13 s, online 51 s" in table


def test_the_server_settings_of_an_a_b_run_are_in_its_table():
    results = _results(loop_p99=120.0, model_p99=19.0, lost=0)
    assert "server settings" not in bench.markdown(results)
    results["server_settings"] = ["spin_us=900", "min_sleep_us=0"]
    table = bench.markdown(results)
    assert "| server settings (vilc bench --set) | `spin_us=900`, `min_sleep_us=0` |" in table
