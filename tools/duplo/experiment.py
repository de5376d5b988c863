"""``vilc duplo``: teach → execute → train → evaluate, with a report.

    vilc duplo [--demos 9] [--seed 0] [--out DIR] [--workers N] [--realtime] [--connect EP]

Starts its own simulated Pandas (``vilc-server --scene duplo``, one per worker: ``--workers``, default
the number of cores) unless ``--connect`` names one, and runs under the lockstep clock by default —
every tick stepped from here, so the same seed gives the same numbers, whatever the number of
workers; ``--realtime`` drives a wall-clock server instead (slower, not repeatable).
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vilc.client import Arm, Sim
from vilc.client.recording import load
from vilc.tools.duplo import pipeline as P
from vilc.tools.duplo import report as R
from vilc.tools.duplo import workers as W
from vilc.tools.embedded import EmbeddedServer

THESIS_SUBSETS = (1, 3, 9)


@dataclass
class ExperimentConfig:
    demos: int = 9  # training demonstrations (one more is taught for validation)
    seed: int = 0
    out: Path = Path("vilc-duplo")
    epochs: int = 100
    models: tuple[str, ...] = ("32x16", "256x128x64")
    variants: tuple[str, ...] = ("faithful", "improved")
    realtime: bool = False
    connect: str | None = None
    online: bool = True
    online_runs: int = 20
    quiet: bool = False
    subsets: tuple[int, ...] = field(default=())
    workers: int = 0  # simulators (and processes driving them) at once; 0: the number of cores

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        if self.workers < 0:
            raise ValueError(f"workers: {self.workers}; use 1 or more (0: the number of cores)")
        if not self.subsets:
            self.subsets = tuple(n for n in THESIS_SUBSETS if n <= self.demos) or (self.demos,)


class RealtimeClock:
    """The teaching loop's clock against a wall-clock server: sleeps instead of stepping."""

    def __init__(self, arm: Arm, sim: Sim) -> None:
        self.arm, self.sim = arm, sim
        self.chunk = 10
        self._next = time.monotonic()

    def step(self, ticks: int = 1, *, wrench=None, frame: str = "ee"):
        if wrench is not None:
            self.sim.apply_wrench(wrench, frame)
        self._next += ticks * self.arm.info.tick_s
        time.sleep(max(0.0, self._next - time.monotonic()))
        return self.arm.state

    def follow(self, stream) -> None:
        pass


def _log(cfg: ExperimentConfig, msg: str) -> None:
    if not cfg.quiet:
        tqdm.write(msg)


def run(cfg: ExperimentConfig) -> dict:
    cfg.out.mkdir(parents=True, exist_ok=True)
    (cfg.out / "recordings").mkdir(exist_ok=True)
    (cfg.out / "plots").mkdir(exist_ok=True)
    t_start = time.monotonic()
    if cfg.connect is None and not cfg.realtime:
        n = cfg.workers or W.default_workers()
        _log(cfg, f"starting {n} simulated Panda{'s' if n > 1 else ''} with the Duplo scene (lockstep)")
        episodes = W.Pool(n, cfg.seed, cfg.out)
        try:
            results = _run(cfg, episodes, t_start)
        finally:
            episodes.close()
    else:
        results = _run_here(cfg, t_start)
    results["wall_time_s"] = time.monotonic() - t_start
    results["timings"]["total_s"] = results["wall_time_s"]
    P.write_json(cfg.out / "results.json", results)
    (cfg.out / "report.md").write_text(render_report(cfg, results))
    _log(cfg, f"done in {results['wall_time_s']:.0f} s: {cfg.out / 'report.md'}, {cfg.out / 'results.json'}")
    return results


def _run_here(cfg: ExperimentConfig, t_start: float) -> dict:
    """The episodes in this process, on the server at ``--connect`` or on a realtime one started here."""
    server = None
    endpoint = cfg.connect
    if endpoint is None:
        _log(cfg, "starting a simulated Panda with the Duplo scene (realtime)")
        server = EmbeddedServer(clock="realtime", scene="duplo", seed=cfg.seed, log_path=cfg.out / "server.log")
        endpoint = server.endpoint
    try:
        with Arm("panda", connect=endpoint) as arm, Sim("panda", connect=endpoint) as sim:
            if arm.info.backend != "mujoco":
                raise SystemExit(f"vilc duplo needs a simulated arm with the duplo scene; {arm.info.robot} runs "
                                 f"the {arm.info.backend} backend")
            if not cfg.realtime and arm.info.clock == "lockstep":
                with sim.lockstep(arm, chunk=W.CHUNK) as clock:  # held from here on
                    return _run(cfg, W.Here(arm, sim, clock, cfg.seed), t_start)
            return _run(cfg, W.Here(arm, sim, RealtimeClock(arm, sim), cfg.seed), t_start)
    finally:
        if server is not None:
            server.stop()


def _bar(cfg: ExperimentConfig, total: int, desc: str, unit: str):
    return tqdm(total=total, desc=desc, disable=cfg.quiet, unit=unit)


def _run(cfg: ExperimentConfig, episodes, t_start: float) -> dict:
    timings = {"start_s": time.monotonic() - t_start}
    t = time.monotonic()
    task = episodes.task
    results: dict = {"config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()
                                if k != "workers"},
                     "server": episodes.server}
    results["pictures"] = episodes.pictures(cfg.out / "plots", cfg.seed)
    n_total = cfg.demos + 1
    with _bar(cfg, n_total, "teach + execute", "demo") as bar:
        pairs = episodes.demos([(i, cfg.seed * 1000 + i) for i in range(n_total)], cfg.out / "recordings", bar.update)
    demos = [d for d, _ in pairs]
    executions = [e for _, e in pairs]
    timings["teach_execute_s"] = time.monotonic() - t
    results["demonstrations"] = [{"index": d.index, "success": d.success, "depth_mm": d.depth * 1e3,
                                  "lateral_mm": d.lateral * 1e3} for d in demos]
    results["execution"] = {"runs": len(executions),
                            "success_rate": float(np.mean([e.success for e in executions])),
                            "runs_detail": [asdict(e) for e in executions]}
    _log(cfg, f"teaching: {sum(d.success for d in demos)}/{len(demos)} inserted; execution: "
              f"{sum(e.success for e in executions)}/{len(executions)} seated")
    # training runs while the clocks stay held: the simulators wait for the next step, idle
    t = time.monotonic()
    learn = _learn(cfg, [e.recording for e in executions], task)
    timings["train_s"] = time.monotonic() - t
    results.update(learn["results"])
    if cfg.online:
        from vilc.client.learning import export
        from vilc.tools.duplo import online

        t = time.monotonic()
        key = online.chosen_model(cfg, learn["models"])
        results["online"] = []
        if key is not None:
            net = learn["models"][key].net
            proto = export.to_proto(net, name=f"{key[1]}/{key[2]}/{key[0]}demos")
            with _bar(cfg, cfg.online_runs, "online ", "start") as bar:
                starts = episodes.online(cfg.seed, online.start_seeds(cfg), net, proto, bar.update)
            results["online"] = online.summarize(starts, proto.name, plot_path=cfg.out / "plots" / "online.png")
        timings["online_s"] = time.monotonic() - t
    R.plot_demonstrations(demos, task.goal, cfg.out / "plots" / "demonstrations.png")
    timings["workers"] = episodes.workers
    results["timings"] = timings
    return results


def _learn(cfg: ExperimentConfig, recordings: list[str], task) -> dict:
    """Datasets from the execution recordings; every subset × model × variant trained and evaluated."""
    from vilc.client.learning import dataset as D
    from vilc.client.learning import models as M
    from vilc.client.learning import train as T

    recs = [load(p) for p in recordings]
    ds = D.from_recordings(recs)
    val = ds.subset([cfg.demos])
    offline, models, plots = [], {}, []
    jobs = [(n, m, v) for n in cfg.subsets for m in cfg.models for v in cfg.variants]
    bar = tqdm(jobs, desc="train  ", disable=cfg.quiet, unit="model")
    for n, model, vname in bar:
        bar.set_postfix_str(f"{n} demos, {model}, {vname}")
        train_ds = ds.subset(range(n))
        v = M.variant(vname)
        # one thread: these networks' ops are microseconds, and torch's second thread waits for a core
        # whenever anything else runs (measured on 2 cores at load 6: 3.6 s with one, 30 s with two)
        res = T.train(train_ds, val, model, v, epochs=cfg.epochs, seed=cfg.seed, threads=1)
        row = {
            "model": model, "variant": vname, "demos": n,
            "force_mse": {"train": res.history[-1]["train_force_mse"], "val": res.history[-1]["val_force_mse"]},
            "stiffness_mse": {"train": T.stiffness_mse(res.net, train_ds), "val": T.stiffness_mse(res.net, val)},
            "stiffness_mse_identifiable": {"train": T.stiffness_mse(res.net, train_ds, True),
                                           "val": T.stiffness_mse(res.net, val, True)},
            "train_time_s": res.train_time_s, "samples": len(train_ds), "epochs": cfg.epochs,
        }
        k_mean = float(train_ds.k_true[train_ds.identifiable()].mean()) if train_ds.identifiable().any() else 1.0
        row["relative_rmse_identifiable"] = {"train": float(np.sqrt(row["stiffness_mse_identifiable"]["train"]) / k_mean),
                                             "val": float(np.sqrt(row["stiffness_mse_identifiable"]["val"]) / k_mean)}
        row["history"] = res.history
        offline.append(row)
        models[(n, model, vname)] = res
    out = cfg.out / "plots"
    plots.append(R.plot_pose([recs[cfg.demos]], "pose, validation (Fig. 5.3)", out / "pose_validation.png").name)
    plots.append(R.plot_pose(recs[:1], "pose, 1 demonstration (Fig. 5.4)", out / "pose_1_demo.png").name)
    plots.append(R.plot_pose(recs[: max(cfg.subsets)], f"pose, {max(cfg.subsets)} demonstrations (Fig. 5.5)",
                             out / f"pose_{max(cfg.subsets)}_demos.png").name)
    for n in sorted({1, max(cfg.subsets)}):
        for model in cfg.models[:1] if n != 1 else cfg.models[:1]:
            sub = ds.subset(range(n))
            for name, part in (("train", sub), ("val", val)):
                k_hat = {v: T.predict(models[(n, model, v)].net, part.features) for v in cfg.variants if (n, model, v) in models}
                plots.append(R.plot_impedance(part, k_hat, f"impedance, {n} demo(s), ({model}), {name}",
                                              out / f"impedance_{n}_demo_{model}_{name}.png").name)
                if n == 1:
                    f_hat = {v: part.dp * k + 2 * np.sqrt(k) * part.dv for v, k in k_hat.items()}
                    plots.append(R.plot_force(part, f_hat, part.f_c + part.f_coriolis,
                                              f"control force, 1 demo, ({model}), {name}",
                                              out / f"force_1_demo_{model}_{name}.png").name)
    for n, model in ((1, cfg.models[0]), (min(3, max(cfg.subsets)), cfg.models[-1])):
        hist = {v: models[(n, model, v)].history for v in cfg.variants if (n, model, v) in models}
        if hist:
            plots.append(R.plot_training(hist, f"training progress, {n} demo(s), ({model})",
                                         out / f"training_{n}_demos_{model}.png").name)
    for r in offline:
        r.pop("history")
    return {"results": {"offline": offline, "plots": plots, "dataset": {"samples": len(ds), "rate_hz": ds.rate_hz,
                                                                        "identifiable_fraction": ds.identifiable().mean(axis=0).tolist()}},
            "models": models}


def render_report(cfg: ExperimentConfig, results: dict) -> str:
    ex = results.get("execution", {})
    demos = results.get("demonstrations", [])
    lines = [
        "# Impedance learning from demonstration — simulated Duplo assembly",
        "",
        f"vilc {results['server']['version']}, {results['server']['backend']} backend, "
        f"{results['server']['clock']} clock, seed {cfg.seed}; {cfg.demos} training demonstrations + 1 validation; "
        f"{cfg.epochs} epochs; wall time {results.get('wall_time_s', 0):.0f} s.",
        "",
        f"![scene](plots/{results['pictures']['scene']})" if results["pictures"]["scene"].endswith(".png") else
        results["pictures"]["scene"],
        "",
        "## Setup (Table 5.1)",
        "",
        "| parameter | value |", "|---|---|",
        "| control / recording frequency | 1 kHz control; demonstrations and samples at 100 Hz |",
        "| Duplo brick | 2x2, 31.8 mm wide, press fit on four chamfered studs |",
        "| demonstration / total duration | 8.0 s / 10.0 s (goal 3 cm below the seat) |",
        "| translational / rotational stiffness | 800 N/m / 30 Nm/rad, damping d = 2 sqrt(k) |",
        "",
        "## Teaching and execution",
        "",
        f"Teaching: {sum(d['success'] for d in demos)}/{len(demos)} demonstrations inserted the brick. "
        f"Execution: **{sum(r['success'] for r in ex.get('runs_detail', []))}/{ex.get('runs', 0)} seated** "
        f"(within 1 mm of full depth, lateral error < 1 mm).",
        "",
        "| run | seated | depth missing [mm] | lateral [mm] | peak contact force [N] | tracking RMSE [mm] |",
        "|---|---|---|---|---|---|",
    ]
    for r in ex.get("runs_detail", []):
        lines.append(f"| {r['demo']} | {'yes' if r['success'] else 'no'} | {r['depth'] * 1e3:.2f} | "
                     f"{r['lateral'] * 1e3:.2f} | {r['peak_force_n']:.1f} | {r['tracking_rmse_m'] * 1e3:.1f} |")
    lines += ["", "![demonstrations](plots/demonstrations.png)", "", "## Learning (Tables 5.3–5.5)", "",
              R.markdown_tables(results["offline"]), "",
              "Force MSE is each variant's loss target: *faithful* fits the torque command's total force with a "
              "model without its Coriolis term (the thesis's setup); *improved* models the Coriolis term, so its "
              "target is the impedance force. Stiffness MSE compares with the stiffness the controller really used.",
              ""]
    for name in results.get("plots", []):
        lines.append(f"![{name}](plots/{name})")
    if "online" in results:
        from vilc.tools.duplo import online

        lines += ["", online.markdown(results["online"])]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="vilc duplo", description=__doc__.splitlines()[0])
    p.add_argument("--demos", type=int, default=9, help="training demonstrations (+1 for validation); subsets 1, 3, 9 that fit")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="vilc-duplo")
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--realtime", action="store_true", help="drive a wall-clock server (slower, not repeatable)")
    p.add_argument("--connect", help="use a running vilc-server (with --scene duplo) instead of starting one")
    p.add_argument("--models", default="32x16,256x128x64")
    p.add_argument("--variants", default="faithful,improved")
    online = p.add_mutually_exclusive_group()
    online.add_argument("--online", action="store_true", help="run the in-loop (VILC) evaluation (the default)")
    online.add_argument("--no-online", action="store_true", help="skip the in-loop (VILC) evaluation")
    p.add_argument("--online-runs", type=int, default=20)
    p.add_argument("--workers", type=int, default=0, help="simulators run at once, each driven by its own process "
                   "(default: the number of cores); the results do not depend on it")
    a = p.parse_args(argv)
    if a.demos < 1:
        p.error("--demos must be at least 1")
    cfg = ExperimentConfig(demos=a.demos, seed=a.seed, out=Path(a.out), epochs=a.epochs, realtime=a.realtime,
                           connect=a.connect, models=tuple(a.models.split(",")), variants=tuple(a.variants.split(",")),
                           online=not a.no_online, online_runs=a.online_runs, workers=a.workers)
    run(cfg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
