"""``vilc demo``: the first move. Starts a simulated Panda (its own ``vilc-server`` process), drives it
through the client like any script would, and leaves a picture and a plot of what happened."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from vilc.client import Arm, Refused, Sim
from vilc.protocol import geometry
from vilc.tools.embedded import EmbeddedServer

READY = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
ASIDE = [0.45, -0.45, 0.3, -2.1, 0.15, 1.7, 0.9]


def _say(msg: str) -> None:
    print(msg, flush=True)


def plot_run(cols: dict[str, np.ndarray], events: list[tuple[float, str]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = cols["time"] - cols["time"][0]
    T = geometry.from_column_major(cols["O_T_EE"])
    Td = geometry.from_column_major(cols["O_T_EE_d"])
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for i, name in enumerate("xyz"):
        axes[0].plot(t, T[:, i, 3], label=f"{name}")
        axes[0].plot(t, Td[:, i, 3], "--", color=f"C{i}", alpha=0.7, label=f"{name} desired")
    axes[0].set_ylabel("EE position [m]")
    axes[0].legend(ncol=6, fontsize=7, loc="upper right")
    axes[1].plot(t, cols["q"])
    axes[1].set_ylabel("joints [rad]")
    axes[2].plot(t, cols["O_F_ext_hat_K"][:, :3])
    axes[2].set_ylabel("estimated wrench [N]")
    axes[2].legend(["fx", "fy", "fz"], fontsize=7, loc="upper right")
    axes[2].set_xlabel("robot time [s]")
    for ax in axes:
        for te, _label in events:
            ax.axvline(te - cols["time"][0], color="0.6", lw=0.8)
        ax.grid(alpha=0.3)
    for te, label in events:
        axes[0].annotate(label, (te - cols["time"][0], axes[0].get_ylim()[1]), fontsize=7, rotation=90,
                         va="top", ha="right")
    fig.suptitle("vilc demo: simulated Panda driven through the client")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(out: str = "vilc-demo", realtime: bool = False, connect: str | None = None) -> int:
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    server = None
    if connect is None:
        _say(f"starting a simulated Panda ({'realtime' if realtime else 'lockstep'} clock) ...")
        server = EmbeddedServer(clock="realtime" if realtime else "lockstep", log_path=out_dir / "server.log")
        connect = server.endpoint
    try:
        with Arm("panda", connect=connect) as arm, Sim("panda", connect=connect) as sim:
            _say(f"connected to {connect}: backend {arm.info.backend}, clock {arm.info.clock}, vilc {arm.info.version}")
            s = arm.state
            _say(f"joints [rad]: {np.round(s.q, 3).tolist()}")
            _say(f"end effector at {np.round(s.position, 3).tolist()} m")
            seq0 = s.seq
            events = []
            t0 = time.monotonic()

            def step(label, fn):
                events.append((arm.state.time, label))
                r = fn()
                _say(f"  {label:<34s} {r.state:>5s} ({r.reason}) — {r.detail}")
                return r

            step("goto_joints aside (2 s)", lambda: arm.goto_joints(ASIDE, 2.0))
            step("goto_joints ready (2 s)", lambda: arm.goto_joints(READY, 2.0))
            step("goto_pose_delta -8 cm z (2 s)", lambda: arm.goto_pose_delta([0.0, 0.0, -0.08], duration=2.0))
            z_before = arm.state.position[2]
            events.append((arm.state.time, "push 10 N down, K = 500 N/m"))
            skill = arm.start_impedance_stream(stiffness=[500, 500, 500, 50, 50, 50], damping_ratio=1.0, timeout_s=5.0)
            target = arm.get_pose()
            skill.send(target)
            sim.apply_wrench([0, 0, -10.0, 0, 0, 0], "ee", duration=1.5)
            mid = arm.wait_for_state(arm.state.seq + 1400)
            deflection = z_before - mid.position[2]
            sim.clear_wrench()
            arm.wait_for_state(arm.state.seq + 800)
            skill.close()
            _say(f"  {'push 10 N down, K = 500 N/m':<34s} deflected {deflection * 100:.2f} cm (F/K = 2.00 cm)")
            step("goto_joints ready (2 s)", lambda: arm.goto_joints(READY, 2.0))
            wall = time.monotonic() - t0
            cols = arm.history(since_seq=seq0)
            _say(f"{cols['seq'].size} ticks recorded ({cols['time'][-1] - cols['time'][0]:.1f} s of robot time "
                 f"in {wall:.1f} s of wall time); tick compute p99 "
                 f"{np.percentile(cols['compute_ns'], 99) / 1e3:.0f} µs")
            plot = out_dir / "demo.png"
            plot_run(cols, events, plot)
            _say(f"plot:    {plot}")
            try:
                png = sim.render(960, 720, "front")
                (out_dir / "scene.png").write_bytes(png)
                _say(f"picture: {out_dir / 'scene.png'}")
            except Refused as exc:
                _say(f"(no picture: {exc.reason})")
            np.savez_compressed(out_dir / "telemetry.npz", **cols)
            _say(f"data:    {out_dir / 'telemetry.npz'} (numpy columns, one row per tick)")
    finally:
        if server is not None:
            server.stop()
    return 0
