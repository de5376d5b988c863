"""Plots like the thesis's Figures 5.3–5.13, and the report: Tables 5.3–5.5 beside the thesis's numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vilc.protocol import geometry

# the thesis's results (SPEC §4): {(demos, model): (train, val)}
THESIS_FORCE_MSE = {(1, "32x16"): (0.57, 0.62), (1, "256x128x64"): (0.34, 0.47), (3, "32x16"): (0.57, 0.36),
                    (3, "256x128x64"): (0.44, 0.39), (9, "32x16"): (0.57, 0.31), (9, "256x128x64"): (0.52, 0.43)}
THESIS_STIFFNESS_MSE = {(1, "32x16"): (8.4e4, 6.6e4), (1, "256x128x64"): (1.1e5, 8.5e4),
                        (3, "32x16"): (4.0e3, 3.5e3), (3, "256x128x64"): (4.8e3, 5.0e3),
                        (9, "32x16"): (3.4e3, 3.4e3), (9, "256x128x64"): (3.5e3, 4.0e3)}
THESIS_TRAIN_TIME_CPU = {(1, "32x16"): 1.8, (1, "256x128x64"): 2.8, (3, "32x16"): 5.2, (3, "256x128x64"): 7.7,
                         (9, "32x16"): 14.3, (9, "256x128x64"): 22.3}  # i7-7820HK; GPU was slower (Table 5.5)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, title: str | None, path: Path) -> Path:
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_pose(recordings: list, title: str, path: Path) -> Path:
    """Desired and actual end-effector position over time (Figures 5.3–5.5), executions stacked."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    offset = 0.0
    for rec in recordings:
        st = rec.state
        rows = np.flatnonzero(np.isin(st["skill_id"], [i for i, r in rec.skills.items()
                                                        if r.WhichOneof("trajectory") == "pose_playback"]))
        t = st["time"][rows] - st["time"][rows[0]] + offset
        T = geometry.from_column_major(st["O_T_EE"][rows])
        Td = geometry.from_column_major(st["O_T_EE_d"][rows])
        for i, ax in enumerate(axes):
            ax.plot(t, Td[:, i, 3], color="C1", lw=1.0, label="desired" if offset == 0 else None)
            ax.plot(t, T[:, i, 3], color="C0", lw=1.2, label="actual" if offset == 0 else None)
        offset = t[-1]
    for i, ax in enumerate(axes):
        ax.set_ylabel(f"{'xyz'[i]} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s] (executions stacked)")
    return _save(fig, title, path)


def plot_impedance(ds, k_hat: dict[str, np.ndarray], title: str, path: Path) -> Path:
    """Estimated against true translational stiffness over time (Figures 5.6–5.9)."""
    plt = _plt()
    t = np.arange(len(ds)) / ds.rate_hz
    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    ident = ds.identifiable()
    for i, ax in enumerate(axes):
        ax.plot(t, ds.k_true[:, i], color="k", lw=1.5, label="true")
        for j, (name, k) in enumerate(k_hat.items()):
            ax.plot(t, k[:, i], color=f"C{j}", lw=1.0, label=name)
        shade = np.where(ident[:, i], 0, 1)
        ax.fill_between(t, 0, 1, where=shade > 0, transform=ax.get_xaxis_transform(), color="0.85", alpha=0.6,
                        label="|dp| < 1 mm (unobservable)" if i == 0 else None)
        ax.set_ylabel(f"k_{'xyz'[i]} [N/m]")
        ax.set_ylim(0, 1550)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7, ncol=4)
    axes[-1].set_xlabel("time [s] (samples at 100 Hz, demonstrations stacked)")
    return _save(fig, title, path)


def plot_force(ds, f_hat: dict[str, np.ndarray], target: np.ndarray, title: str, path: Path) -> Path:
    """Recorded against estimated control force (Figures 5.10, 5.11)."""
    plt = _plt()
    t = np.arange(len(ds)) / ds.rate_hz
    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(t, target[:, i], color="k", lw=1.5, label="recorded")
        for j, (name, f) in enumerate(f_hat.items()):
            ax.plot(t, f[:, i], color=f"C{j}", lw=1.0, label=name)
        ax.set_ylabel(f"f_{'xyz'[i]} [N]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, title, path)


def plot_training(histories: dict[str, list[dict]], title: str, path: Path) -> Path:
    """Loss per epoch, training and validation (Figures 5.12, 5.13)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for j, (name, hist) in enumerate(histories.items()):
        ep = [h["epoch"] for h in hist]
        ax.semilogy(ep, [h["train_loss"] for h in hist], color=f"C{j}", label=f"{name} train")
        if "val_force_mse" in hist[0]:
            ax.semilogy(ep, [h["val_force_mse"] for h in hist], "--", color=f"C{j}", label=f"{name} validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("force MSE [N²]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, None, path)


def plot_demonstrations(demos: list, goal: np.ndarray, path: Path) -> Path:
    """The taught paths: top view and height over time."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    for d in demos:
        p = d.poses[:, :3, 3]
        t = np.arange(len(p)) / d.rate_hz
        a.plot(p[:, 0], p[:, 1], lw=1.0, label=f"demo {d.index}")
        a.plot(p[0, 0], p[0, 1], "o", ms=3, color=a.lines[-1].get_color())
        b.plot(t, p[:, 2], lw=1.0)
    a.plot(goal[0, 3], goal[1, 3], "k*", ms=12, label="seat")
    a.set_xlabel("x [m]")
    a.set_ylabel("y [m]")
    a.set_aspect("equal")
    a.grid(alpha=0.3)
    a.legend(fontsize=6, ncol=2)
    b.axhline(goal[2, 3], color="k", lw=0.8, ls=":")
    b.set_xlabel("time [s]")
    b.set_ylabel("z [m]")
    b.grid(alpha=0.3)
    return _save(fig, "kinaesthetic teaching by the virtual operator (guide mode)", path)


def plot_online(traces: dict[str, dict], peaks: dict[str, list[float]], path: Path) -> Path:
    """The first online start in the three modes (contact force, stiffness, depth), and every run's peak force."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    (fa, ka), (da, pa) = axes
    styles = {"constant": dict(color="k", ls="-"), "server": dict(color="C0", ls="--"), "client": dict(color="C1", ls=":")}
    for mode, tr in traces.items():
        st = styles.get(mode, {})
        fa.plot(tr["t"], tr["force"], lw=1.2, label=mode, **st)
        ka.plot(tr["t"], tr["K"][:, 2], lw=1.2, label=f"{mode} k_z", **st)
        da.plot(tr["t"], tr["depth"] * 1e3, lw=1.2, label=mode, **st)
    fa.set_ylabel("|f_ext| [N]")
    ka.set_ylabel("k_z [N/m]")
    da.set_ylabel("z - z_seat [mm]")
    da.axhline(0.0, color="0.5", lw=0.8)
    for ax in (fa, ka, da):
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for i, (mode, p) in enumerate(peaks.items()):
        pa.plot(np.arange(len(p)) + (i - 1) * 0.2, p, "o", ms=4, label=mode, color=styles.get(mode, {}).get("color"))
    pa.xaxis.get_major_locator().set_params(integer=True)
    pa.set_xlabel("start pose")
    pa.set_ylabel("peak contact force [N]")
    pa.grid(alpha=0.3)
    pa.legend(fontsize=8)
    return _save(fig, "online: constant stiffness, the learned model in the server loop, and streamed from the client", path)


def _fmt(x: float) -> str:
    if x is None or not np.isfinite(x):
        return "—"
    if abs(x) >= 1e3:
        return f"{x:.2g}" if abs(x) < 1e4 else f"{x:.1e}"
    return f"{x:.3g}"


def markdown_tables(offline: list[dict]) -> str:
    """Tables 5.3, 5.4, 5.5 beside the thesis's values."""
    variants = sorted({r["variant"] for r in offline}, key=lambda v: (v != "faithful", v))

    def table(title: str, thesis_head: str, thesis, cell, extra_head: str = "", extra=None) -> list[str]:
        """One row per (demos, model): the thesis's value, one cell per variant, an optional last column."""
        head = f"| demos | model | {thesis_head} | " + " | ".join(variants) + " |" + (f" {extra_head} |" if extra else "")
        lines = ["", title, "", head, "|---|---|---|" + "---|" * (len(variants) + bool(extra))]
        for demos in sorted({r["demos"] for r in offline}):
            for m in ("32x16", "256x128x64"):
                rows = {r["variant"]: r for r in offline if r["demos"] == demos and r["model"] == m}
                if not rows:
                    continue
                cells = [cell(rows[v]) if v in rows else "—" for v in variants]
                tail = f" {extra(rows)} |" if extra else ""
                lines.append(f"| {demos} | {m} | {thesis(demos, m)} | " + " | ".join(cells) + " |" + tail)
        return lines

    def pair(d: dict) -> str:
        return f"{_fmt(d['train'])} / {_fmt(d['val'])}"

    def thesis_pair(values: dict):
        return lambda demos, m: (lambda th: f"{_fmt(th[0])} / {_fmt(th[1])}" if th else "—")(values.get((demos, m)))

    def speed_up(rows: dict) -> str:
        if "faithful" in rows and "improved" in rows:
            return f"{rows['faithful']['train_time_s'] / rows['improved']['train_time_s']:.1f}x"
        return ""

    lines = table("### Table 5.3 — force MSE [N²], train / validation", "thesis", thesis_pair(THESIS_FORCE_MSE),
                  lambda r: pair(r["force_mse"]))
    lines += table("### Table 5.4 — stiffness MSE [(N/m)²] against the true stiffness, train / validation "
                   "(identifiable samples, |dp| > 1 mm, in brackets)", "thesis", thesis_pair(THESIS_STIFFNESS_MSE),
                   lambda r: f"{pair(r['stiffness_mse'])} ({pair(r['stiffness_mse_identifiable'])})")
    lines += table("### Relative stiffness RMSE on identifiable samples, train / validation (target ≤ 2 %)", "thesis",
                   lambda demos, m: "—", lambda r: " / ".join(f"{100 * r['relative_rmse_identifiable'][k]:.1f} %"
                                                              for k in ("train", "val")))
    lines += table("### Table 5.5 — training time for 100 epochs [s] (thesis: CPU, i7-7820HK)", "thesis CPU",
                   lambda demos, m: THESIS_TRAIN_TIME_CPU.get((demos, m), "—"), lambda r: _fmt(r["train_time_s"]),
                   "speed-up", speed_up)
    return "\n".join(lines[1:])
