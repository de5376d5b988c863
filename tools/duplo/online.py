"""Closing the loop (VILC): the learned impedance running the insertion, in the server's 1 kHz loop
and — the thesis's way — in the client, streamed; beside the constant 800 N/m of the thesis.

From ``online_runs`` seeded random start poses a planned path (start → above the seat → down onto the
studs) is executed three times: (a) constant stiffness, (b) the exported model evaluated by the
server every tick, (c) the PyTorch model evaluated here and its stiffness streamed at 200 Hz.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from tqdm import tqdm

from vilc.client.arm import THESIS_STIFFNESS
from vilc.protocol import geometry
from vilc.tools.duplo import pipeline as P

MODES = ("constant", "server", "client")
PATH_S = 8.0
RATE_HZ = 100.0
CLIENT_RATE_HZ = 200.0


def planned_path(start: np.ndarray, goal: np.ndarray, seconds: float = PATH_S, rate_hz: float = RATE_HZ) -> np.ndarray:
    """(N, 4, 4): min-jerk to 3.5 cm above the seat, a pause, min-jerk down onto it, then hold."""
    n = int(round(seconds * rate_hz))
    t = np.arange(n) / rate_hz
    above = goal.copy()
    above[2, 3] += 0.035
    omega = pin.log3(start[:3, :3].T @ goal[:3, :3])
    out = np.repeat(goal[None], n, axis=0)

    def mj(s):
        s = np.clip(s, 0, 1)
        return s**3 * (10 - 15 * s + 6 * s * s)

    s1 = mj(t / (0.5 * seconds))
    s2 = mj((t - 0.6 * seconds) / (0.2 * seconds))
    for i in range(n):
        if t[i] < 0.6 * seconds:
            out[i, :3, 3] = start[:3, 3] + s1[i] * (above[:3, 3] - start[:3, 3])
            out[i, :3, :3] = start[:3, :3] @ pin.exp3(omega * s1[i])
        else:
            out[i, :3, 3] = above[:3, 3] + s2[i] * (goal[:3, 3] - above[:3, 3])
    return out


def _metrics(cols: dict, goal: np.ndarray, clips0: int, model_ns: bool) -> dict:
    # time since the start on the tick grid (a difference of absolute times varies in its last bits)
    # (the tick itself rounded to 1 ns: the median of differences varies in its last bits too)
    dt = round(float(np.median(np.diff(cols["time"]))), 9) if cols["time"].size > 1 else 0.001
    t = np.round((cols["time"] - cols["time"][0]) / dt) * dt
    p = cols["O_T_EE"][:, 12:15]
    pd = cols["O_T_EE_d"][:, 12:15]
    force = np.linalg.norm(cols["O_F_ext_hat_K"][:, :3], axis=1)
    contact = force > 2.0
    at_goal = (np.abs(p[:, 2] - goal[2, 3]) <= P.SEATED_DEPTH_M) & \
              (np.linalg.norm(p[:, :2] - goal[:2, 3], axis=1) < P.LATERAL_M)
    first = int(np.argmax(at_goal)) if at_goal.any() else None
    out = {
        "peak_force_n": float(force.max()),
        "mean_force_n": float(force[contact].mean()) if contact.any() else 0.0,
        "insertion_time_s": float(t[first]) if first is not None else float("nan"),
        "tracking_rmse_m": float(np.sqrt(np.mean(np.sum((p - pd) ** 2, axis=1)))),
        "guard_clips": int(cols["safety.stiffness_rate"][-1] - clips0),
        "tick_p99_us": float(np.percentile(cols["compute_ns"], 99) / 1e3),
        "k_mean": cols["K"][:, [0, 7, 14]].mean(axis=0).tolist(),
    }
    if model_ns:
        out["model_p99_us"] = float(np.percentile(cols["model_ns"], 99) / 1e3)
    return out


def _trace(cols: dict, goal: np.ndarray, every: int = 10) -> dict:
    """A 100 Hz excerpt of one run for the plot: time, contact force, stiffness, depth to the goal."""
    return {"t": cols["time"][::every] - cols["time"][0],
            "force": np.linalg.norm(cols["O_F_ext_hat_K"][::every, :3], axis=1),
            "K": cols["K"][::every][:, [0, 7, 14]],
            "depth": cols["O_T_EE"][::every, 14] - goal[2, 3]}


def chosen_model(cfg, models) -> tuple | None:
    """The (demos, model, variant) run in the loop: the largest subset's, improved first, 32x16 first."""
    n = max(cfg.subsets)
    return next(((n, m, v) for v in ("improved", "faithful") for m in ("32x16", "256x128x64") if (n, m, v) in models),
                None)


def start_seeds(cfg) -> list[int]:
    """One seed per start pose, drawn in order (so a start's pose does not depend on who runs it)."""
    rng = np.random.default_rng(cfg.seed + 7919)
    return [int(rng.integers(1 << 31)) for _ in range(cfg.online_runs)]


def run_start(arm, sim, task, seed: int, run: int, start_seed: int, net, proto) -> tuple[dict[str, dict], dict]:
    """The three modes from one seeded start pose: each mode's metrics, and (run 0) the traces to plot."""
    from vilc.client.learning import train

    r_ref = np.diag([1.0, -1.0, -1.0])

    def client_profile(t, state):
        f = geometry.impedance_features(state.O_T_EE, state.O_dP_EE, state.O_F_ext_hat_K, r_ref)
        return train.predict(net, f[None])[0]

    start = P.random_start(np.random.default_rng(start_seed), task)
    q_start = P.move_to_start(arm, sim, start, P.episode_seed("online_start", seed * 1000 + run))
    path = planned_path(arm.get_pose(), task.goal)
    metrics, traces = {}, {}
    for mode in MODES:
        sim.reset(q_start, seed=P.episode_seed("online", seed * 1000 + run))  # the same noise in every mode
        clips0 = arm.state.safety["stiffness_rate"]
        kw = dict(goal_offset=P.GOAL_OFFSET, extend_s=P.EXTEND_S, name=f"online_{mode}_{run}")
        if mode == "constant":
            r = arm.execute_pose_trajectory(path, RATE_HZ, stiffness=THESIS_STIFFNESS, **kw)
        elif mode == "server":
            r = arm.execute_pose_trajectory(path, RATE_HZ, stiffness=THESIS_STIFFNESS, learned_model=proto, **kw)
        else:
            r = arm.execute_pose_trajectory(path, RATE_HZ, stiffness=client_profile, profile_rate_hz=CLIENT_RATE_HZ,
                                            **kw)
        arm.wait_for_state(r.end_seq + 5)
        depth, lateral = P.insertion(sim)
        cols = arm.history(since_seq=r.start_seq, until_seq=r.end_seq - 1)  # end_seq: the hold took over
        m = _metrics(cols, task.goal, clips0, mode == "server")
        if run == 0:
            traces[mode] = _trace(cols, task.goal)
        m.update(run=run, success=P.seated(depth, lateral), depth_mm=depth * 1e3, lateral_mm=lateral * 1e3)
        metrics[mode] = m
    return metrics, traces


def evaluate(cfg, arm, sim, clock, task, demos, models, plot_path=None) -> list[dict]:
    """The three modes from ``cfg.online_runs`` start poses, here, one after the other; a figure of the
    first at ``plot_path``."""
    from vilc.client.learning import export

    key = chosen_model(cfg, models)
    if key is None:
        return []
    net = models[key].net
    proto = export.to_proto(net, name=f"{key[1]}/{key[2]}/{key[0]}demos")
    runs = [run_start(arm, sim, task, cfg.seed, run, s, net, proto)
            for run, s in enumerate(tqdm(start_seeds(cfg), desc="online ", disable=cfg.quiet, unit="start"))]
    return summarize(runs, proto.name, plot_path)


def summarize(starts: list[tuple[dict[str, dict], dict]], model_name: str, plot_path=None) -> list[dict]:
    """Each mode's row over the starts (``run_start``'s results, in run order)."""
    per_mode: dict[str, list[dict]] = {m: [r[0][m] for r in starts] for m in MODES}
    traces = starts[0][1] if starts else {}
    summary = []
    for mode, runs in per_mode.items():
        row = {"mode": mode, "runs": len(runs), "success_rate": float(np.mean([r["success"] for r in runs])),
               "peak_force_n": float(np.mean([r["peak_force_n"] for r in runs])),
               "peak_force_max_n": float(np.max([r["peak_force_n"] for r in runs])),
               "mean_force_n": float(np.mean([r["mean_force_n"] for r in runs])),
               "insertion_time_s": float(np.nanmean([r["insertion_time_s"] for r in runs])),
               "tracking_rmse_m": float(np.mean([r["tracking_rmse_m"] for r in runs])),
               "guard_clips": int(np.sum([r["guard_clips"] for r in runs])),
               "tick_p99_us": float(np.percentile([r["tick_p99_us"] for r in runs], 50)),
               "model": model_name if mode != "constant" else "",
               "detail": runs}
        if mode == "server":
            p99s = [r["model_p99_us"] for r in runs]
            row["model_p99_us"] = float(np.median(p99s))
            row["model_p99_max_us"] = float(np.max(p99s))
        summary.append(row)
    if plot_path is not None and traces:
        from vilc.tools.duplo import report

        report.plot_online(traces, {m: [r["peak_force_n"] for r in runs] for m, runs in per_mode.items()}, plot_path)
        for row in summary:
            row["plot"] = plot_path.name
    return summary


def markdown(online: list[dict]) -> str:
    if not online:
        return "## Online (VILC)\n\nNo model to run."
    lines = ["## Online: the learned impedance in the loop (VILC)", "",
             f"Model: {online[1]['model']}; {online[0]['runs']} seeded random start poses, a planned path onto the "
             "studs, the goal 3 cm below the seat.", "",
             "| mode | success | peak force [N] (mean / max) | mean contact force [N] | insertion time [s] | "
             "tracking RMSE [mm] | guard clips | tick p99 [µs] |", "|---|---|---|---|---|---|---|---|"]
    for r in online:
        lines.append(f"| {r['mode']} | {r['success_rate'] * 100:.0f} % | {r['peak_force_n']:.1f} / {r['peak_force_max_n']:.1f} | "
                     f"{r['mean_force_n']:.1f} | {r['insertion_time_s']:.2f} | {r['tracking_rmse_m'] * 1e3:.1f} | "
                     f"{r['guard_clips']} | {r['tick_p99_us']:.0f} |")
    srv = next((r for r in online if r["mode"] == "server"), None)
    if srv is not None:
        lines += ["", f"Model evaluation in the server's tick (lockstep, the machine busy with the experiment): p99 "
                      f"{srv['model_p99_us']:.1f} µs (median over the runs), at most {srv['model_p99_max_us']:.1f} µs "
                      "(the thesis: over 100 ms per inference). `vilc bench model` measures it on the realtime clock."]
    if "plot" in online[0]:
        lines += ["", f"![online](plots/{online[0]['plot']})"]
    return "\n".join(lines)
