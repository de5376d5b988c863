"""The figures and the markdown of ``vilc rl``."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def plot_sweep(sweep: list[dict], corridor_m: float, path: Path) -> None:
    ks = [r["k"] for r in sweep]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    ax[0].plot(ks, [r["success_rate"] * 100 for r in sweep], "o-", label="success")
    ax[0].plot(ks, [r["seated_rate"] * 100 for r in sweep], "s--", label="seated")
    ax[0].plot(ks, [r["in_corridor_rate"] * 100 for r in sweep], "^--", label="inside the corridor")
    ax[0].set_ylabel("[%]")
    ax[0].set_ylim(-5, 105)
    ax[0].legend(fontsize=8)
    ax[1].plot(ks, [r["peak_force_n"] for r in sweep], "o-", label="peak (mean over runs)")
    ax[1].plot(ks, [r["mean_force_n"] for r in sweep], "s--", label="mean in contact")
    ax[1].set_ylabel("contact force [N]")
    ax[1].legend(fontsize=8)
    ax[2].plot(ks, [r["deviation_m"] * 1e3 for r in sweep], "o-")
    ax[2].axhline(corridor_m * 1e3, color="r", ls=":", label="corridor half-width")
    ax[2].set_ylabel("deviation under the push [mm]")
    ax[2].legend(fontsize=8)
    for a in ax:
        a.set_xlabel("constant stiffness [N/m]")
        a.grid(alpha=0.3)
    fig.suptitle("constant stiffness sweep: the same seeded episodes for every value")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_pareto(sweep: list[dict], points: list[dict], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6.5, 5))
    ax.plot([r["deviation_m"] * 1e3 for r in sweep], [r["peak_force_n"] for r in sweep], "o-", color="grey",
            label="constant stiffness")
    for r in sweep:
        ax.annotate(f"{r['k']:.0f}", (r["deviation_m"] * 1e3, r["peak_force_n"]), textcoords="offset points",
                    xytext=(4, 4), fontsize=8)
    for p, marker in zip(points, ("s", "*", "P", "D", "^", "v")):
        rl = p["controller"] == "rl"  # on top, outlined: the hand schedules often land beside it
        ax.plot(p["deviation_m"] * 1e3, p["peak_force_n"], marker, ms=16 if rl else 12, zorder=4 if rl else 3,
                mec="black" if rl else None, label=f"{p['controller']} ({p['success_rate'] * 100:.0f} % success)")
    ax.set_xlabel("free-space deviation under the push [mm] (mean of the runs' peaks)")
    ax.set_ylabel("peak contact force [N] (mean over runs)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("peak force against deviation")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_profile(traces: dict[str, dict], transport_s: float, path: Path) -> None:
    """One episode of each controller: a colour per controller, a line style per stiffness axis."""
    fig, ax = plt.subplots(4, 1, figsize=(8.5, 10), sharex=True)
    axis_style = {"x": "-", "y": "--", "z": ":"}
    for c, (name, tr) in enumerate(traces.items()):
        color = f"C{c}"
        for i, axis in enumerate("xyz"):
            ax[0].plot(tr["t"], tr["K"][:, i], axis_style[axis], color=color, lw=1.4,
                       label=f"{name} K_{axis}")
        ax[1].plot(tr["t"], tr["force"], color=color, lw=1.2, label=name)
        ax[2].plot(tr["t"], tr["depth"] * 1e3, color=color, lw=1.4, label=f"{name}: TCP")
        if "target_depth" in tr:
            ax[2].plot(tr["t"], np.asarray(tr["target_depth"]) * 1e3, ":", color=color, lw=1.0, label=f"{name}: target")
        ax[3].plot(tr["t"], tr["deviation"] * 1e3, color=color, lw=1.2, label=name)
    ax[0].set_ylabel("stiffness [N/m]\n(x solid, y dashed, z dotted)")
    ax[1].set_ylabel("contact force [N]")
    ax[2].set_ylabel("height above seated [mm]")
    ax[2].set_ylim(-60, 45)
    ax[3].set_ylabel("deviation across [mm]")
    ax[3].set_xlabel("time in the skill [s]")
    for a in ax:
        a.axvline(transport_s, color="k", lw=0.8, ls=":")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=6.5, ncol=len(traces), loc="upper right")
    ax[1].legend(fontsize=7, ncol=2)
    ax[2].legend(fontsize=6.5, ncol=2, loc="lower left")
    ax[3].legend(fontsize=7, ncol=2)
    ax[0].set_title("one episode: stiffness, force, depth and deviation (dotted: end of the transport)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_training(curve: list[tuple[int, float]], baseline: float, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 3.8))
    if curve:
        x, y = np.array(curve).T
        ax.plot(x, y, ".", alpha=0.4, label="episode return (training, stochastic)")
        if len(y) >= 5:
            w = max(5, len(y) // 20)
            ax.plot(x[w - 1:], np.convolve(y, np.ones(w) / w, "valid"), "-", label=f"running mean of {w}")
        # the axis spans the bulk of the returns: a handful of thrown-brick episodes (-400 .. -2700) would
        # squash the rest into a line; those below are drawn on the lower edge and counted
        lo, hi = np.percentile(y, 1), max(float(y.max()), baseline)
        lo = min(lo, baseline)
        pad = 0.08 * (hi - lo or 1.0)
        below = y < lo - pad
        if below.any():
            ax.set_ylim(lo - pad, hi + pad)
            ax.plot(x[below], np.full(below.sum(), lo - 0.6 * pad), "v", color="C3", ms=5,
                    label=f"{below.sum()} below the axis (lowest {y.min():.0f})")
    ax.axhline(baseline, color="k", ls=":", label="mean of the first 5 training episodes")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _row(r: dict) -> str:
    t = "—" if np.isnan(r["insertion_time_s"]) else f"{r['insertion_time_s']:.2f}"
    return (f"| {r['controller']} | {r.get('k_label', '')} | {r['runs']} | {r['success_rate'] * 100:.0f} % | "
            f"{r['peak_force_n']:.1f} / {r['peak_force_max_n']:.1f} | {r['mean_force_n']:.1f} | "
            f"{r['deviation_m'] * 1e3:.1f} / {r['deviation_max_m'] * 1e3:.1f} | {t} | {r['guard_clips']} | "
            f"{r['wall_rate'] * 100:.0f} % |")


def markdown(results: dict) -> str:
    cfg = results["task"]
    tr = results["training"]
    lines = ["# vilc rl: learning the impedance by RL, starting from imitation", "",
             f"Task (seeded): the Duplo insertion with the planner's goal off by up to ±{cfg['goal_error_m'] * 1e3:.1f} mm "
             f"in x and y and ±{np.rad2deg(cfg['yaw_error_rad']):.1f}° in yaw, a {cfg['push_n'][0]:.0f}–{cfg['push_n'][1]:.0f} N "
             f"push across the corridor for {cfg['push_s']} s during the transport, a corridor of "
             f"±{cfg['corridor_m'] * 1e3:.0f} mm (virtual walls at ±{cfg['walls_m'] * 1e3:.0f} mm). Success: seated "
             "within 1 mm, inside the corridor, not stopped by the walls.", "",
             "## The constant-stiffness sweep", "",
             "| k [N/m] | runs | success | seated | inside the corridor | peak force [N] | mean contact force [N] | deviation [mm] |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results["sweep"]:
        lines.append(f"| {r['k']:.0f} | {r['runs']} | {r['success_rate'] * 100:.0f} % | {r['seated_rate'] * 100:.0f} % | "
                     f"{r['in_corridor_rate'] * 100:.0f} % | {r['peak_force_n']:.1f} | {r['mean_force_n']:.1f} | "
                     f"{r['deviation_m'] * 1e3:.1f} |")
    lines += ["", "![sweep](plots/sweep.png)", "",
              "## Evaluation (the same seeded episodes for every controller; the RL policy in the server's loop)", "",
              "| controller | k | runs | success | peak force [N] (mean / max) | mean contact force [N] | "
              "deviation [mm] (mean / max) | insertion time [s] | guard clips | walls |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    lines += [_row(r) for r in results["evaluation"]]
    lines += ["", "![pareto](plots/pareto.png)", "", "![profile](plots/profile.png)", "",
              "## Training", "",
              f"PPO (stable-baselines3), a residual on the imitation model: {tr['steps']} environment steps in "
              f"{tr['wall_s']:.0f} s wall ({tr['envs']} environment(s), each its own simulator server), "
              f"policy at {tr['rate_hz']:.0f} Hz. Machine load (uptime) at the end: {tr.get('load', '?')}.", "",
              "![training](plots/training.png)", "", "## Targets", "",
              "| target | measured | |", "|---|---|---|"]
    for t in results["targets"]:
        lines.append(f"| {t['target']} | {t['measured']} | {'met' if t['met'] else '**missed**'} |")
    return "\n".join(lines) + "\n"
