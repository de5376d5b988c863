"""``vilc rl``: the constant-stiffness sweep, RL on the impedance starting from imitation, the evaluation
of six controllers on the same seeded episodes, and a report.

    vilc rl [--seed 0] [--out vilc-rl] [--steps 122880] [--runs 50] [--envs 2] [--ray [--ray-address A]]

Starts its own simulator servers (lockstep, Duplo scene): one for the sweep and the evaluation (or one
per Ray worker with ``--ray``) and one per training environment. Writes DIR/results.json (``evaluation``,
``training``, ``sweep``, ``targets``, every episode's figures in ``runs_detail``), DIR/report.md, DIR/plots/*.png, the exported policy
(DIR/rl_model.pb, an ImpedanceModel with its ResidualPolicy) and the PPO checkpoint.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from vilc.client.learning.variability import stiffness_from_variability
from vilc.gym import models
from vilc.gym import task as T
from vilc.protocol.limits import MAX_POSE_OFFSET_M
from vilc.server.skills.trajectory.profiles import min_jerk
from vilc.tools.bench.calibrate import cpu_times, load, steal
from vilc.tools.duplo import pipeline as P
from vilc.tools.rl import evaluate as E

SWEEP = (100.0, 300.0, 500.0, 800.0, 1200.0, 1600.0, 2000.0)
SOFT, STIFF = 300.0, 2000.0
HAND_PRESS = T.HAND_PRESS
#: the variability baseline's stiffness range [N/m]: the range the RL residual reaches about 800 N/m
VARIABILITY_RANGE = (models.THESIS_K / math.exp(models.LOG_RANGE), models.THESIS_K * math.exp(models.LOG_RANGE))


@dataclass
class RLConfig:
    seed: int = 0
    out: Path = Path("vilc-rl")
    steps: int = 122_880  # the README's run: about 20 minutes of training on 2 cores with 2 environments
    runs: int = 50  # evaluation episodes (start poses, goal errors, pushes), the same for every controller
    sweep: tuple[float, ...] = SWEEP
    envs: int = 2  # training environments, each with its own server, in as many processes
    ray: bool = False
    ray_address: str | None = None
    eval_workers: int = 2  # with --ray
    imitation: str = "demos"  # "demos": taught and trained here (the Duplo pipeline); "constant": 800 N/m
    demos: int = 3
    rate_hz: float = 20.0
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.05)  # the action's pose-offset ranges [m]; 0: none
    # the offset's upper bounds [m]: 0 on z, an offset that can only press down (None: either way)
    offset_max: tuple[float, float, float] | None = (MAX_POSE_OFFSET_M, MAX_POSE_OFFSET_M, 0.0)
    squash: bool = False  # PPO's action tanh-squashed rather than clipped (make_ppo's squash)
    quiet: bool = False
    task: T.TaskConfig = field(default_factory=T.TaskConfig)


def _log(cfg: RLConfig, msg: str) -> None:
    if not cfg.quiet:
        print(f"[vilc rl {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def imitation_model(cfg: RLConfig, ev: E.Evaluator):
    """The thesis's answer: demonstrations taught and executed at 800 N/m, the 32x16 network trained on
    them; and the demonstrations' positions (D, N, 3) (None without demonstrations)."""
    if cfg.imitation == "constant":
        return models.constant_model(name="constant 800 (imitation of the thesis's demonstrations)"), {}, None
    from vilc.client.learning import dataset as D
    from vilc.client.learning import export, train
    from vilc.client.learning import models as M
    from vilc.client.recording import load

    rec = cfg.out / "recordings"
    rec.mkdir(parents=True, exist_ok=True)
    arm, sim, clock, task = ev.arm, ev.sim, ev.scene.clock, ev.scene.task
    paths, ok, demos = [], [], []
    for i in range(cfg.demos):
        d = P.teach(arm, sim, clock, task, i, seed=cfg.seed * 1000 + i)
        demos.append(d)
        e = P.execute(arm, sim, d, rec / f"execution_{i:02d}.mcap")
        paths.append(e.recording)
        ok.append(bool(e.success))
    ds = D.from_recordings([load(p) for p in paths])
    res = train.train(ds, None, "32x16", M.variant("improved"), epochs=100, seed=cfg.seed, threads=2)
    proto = export.to_proto(res.net, name=f"32x16/improved/{cfg.demos}demos")
    return proto, {"demos": cfg.demos, "executions_seated": ok, "samples": len(ds), "train_time_s": res.train_time_s}, \
        np.stack([d.poses[:, :3, 3] for d in demos])


def run_jobs(cfg: RLConfig, ev: E.Evaluator | None, jobs, trace_seed=None) -> dict:
    if cfg.ray:
        from vilc.tools.rl.distributed import run_ray

        return run_ray(jobs, cfg.eval_workers, cfg.task, trace_seed, cfg.ray_address)
    return E.run_local(ev, jobs, trace_seed)


def _sweep_row(k: float, runs: list[dict]) -> dict:
    row = E.summarize(f"constant_{k:.0f}", runs)
    row.update(k=k, seated_rate=float(np.mean([r["seated"] for r in runs])),
               in_corridor_rate=float(np.mean([r["in_corridor"] for r in runs])))
    return row


def best_constant(sweep: list[dict]) -> dict:
    """The highest success rate; among equals, the lowest peak force."""
    return min(sweep, key=lambda r: (-r["success_rate"], r["peak_force_n"]))


def initial_offset(cfg: RLConfig) -> list[float] | None:
    """The offset actions' value at the end of the policy's starting press (:func:`press_start`): with a
    vertical offset the playback ends at the seat (:func:`vilc.gym.task.playback_goal_offset`), so the
    policy starts with §5.1's press as an offset, 3 cm below the path (clipped to the offset's range);
    None without one."""
    axes = [i for i in range(3) if cfg.offset_m[i] > 0]
    if 2 not in axes:
        return None
    return [float(np.clip(P.GOAL_OFFSET[2] / cfg.offset_m[2], -0.9, 0.9)) if i == 2 else 0.0 for i in axes]


def press_start(cfg: RLConfig, seat_z: float, n: int = 4096, seed: int = 0) -> tuple[np.ndarray, np.ndarray] | None:
    """Where the policy starts, as (observations (n, 19), actions (n, A)) for :func:`policy.fit_start`:
    imitation's stiffness (0) and §5.1's press as an offset that waits for the extension's phase — none
    during the path, then min-jerk to :func:`initial_offset` over ``extend_s``, as the playback's
    extension pressed — so that the start is §5.1's controller, with the press the policy's to change.
    None without a vertical offset. The observations span the heights from 1 cm below the seat to
    12 cm above it, vertical forces within ±40 N and every phase (a tenth at 1, where it saturates):
    the residual reads those three (:data:`policy.RESIDUAL_INPUTS`), and the start must not depend on
    the first two.

    Why not a constant offset from the first tick: it presses into the descent, 29.6 N at 800 N/m and
    72 N at the transport's 2400 N/m, and seed 1 learned to give the press up (the README's seed 1)."""
    init = initial_offset(cfg)
    if init is None:
        return None
    rng = np.random.default_rng(seed)
    obs = np.tile(models.OBS_MEAN, (n, 1))
    obs[:, models.OBS_NAMES.index("z")] = rng.uniform(seat_z - 0.01, seat_z + 0.12, n)
    obs[:, models.OBS_NAMES.index("fz")] = rng.uniform(-40.0, 40.0, n)
    phase = np.where(rng.random(n) < 0.1, 1.0, rng.random(n))
    obs[:, models.OBS_NAMES.index("phase")] = phase
    d, extend = cfg.task.duration_s, cfg.task.extend_s
    press = np.array([min_jerk(t - (d - extend), extend)[0] for t in phase * d])  # the extension's own profile
    actions = np.zeros((n, 3 + len(init)))
    actions[:, 3:] = np.outer(press, init)
    return obs.astype(np.float32), actions


def train_policy(cfg: RLConfig, imitation, seat_z: float) -> tuple:
    """PPO for cfg.steps, the residual's height standardised about ``seat_z`` [m] (the seat's height);
    returns (model, training dict, episode returns [(step, return)])."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
    from vilc.gym.env import DuploInsertEnv
    from vilc.tools.rl.policy import fit_start, make_ppo, residual_standardisation

    curve: list[tuple[int, float]] = []

    class Curve(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                if "episode" in info:
                    curve.append((self.num_timesteps, float(info["episode"]["r"])))
            return True

    kw = dict(imitation=imitation, task=cfg.task, rate_hz=cfg.rate_hz, offset_m=cfg.offset_m, offset_max=cfg.offset_max)
    vec_cls = SubprocVecEnv if cfg.envs > 1 else DummyVecEnv
    vec_kw = {"start_method": "spawn"} if cfg.envs > 1 else None  # not forked: no copied Zenoh sessions
    env = make_vec_env(DuploInsertEnv, n_envs=cfg.envs, seed=cfg.seed, env_kwargs=kw, vec_env_cls=vec_cls,
                       vec_env_kwargs=vec_kw)
    try:
        model = make_ppo(env, seed=cfg.seed, n_steps=max(64, 512 // cfg.envs),
                         standardisation=residual_standardisation(seat_z), squash=cfg.squash)
        start = press_start(cfg, seat_z, seed=cfg.seed)
        start_error = fit_start(model, *start) if start is not None else 0.0
        t0, cpu0 = time.monotonic(), cpu_times()
        model.learn(cfg.steps, callback=Curve())
        wall = time.monotonic() - t0
        cpu_steal = steal(cpu0, cpu_times())
    finally:
        env.close()
    return model, {"steps": int(model.num_timesteps), "wall_s": wall, "envs": cfg.envs, "rate_hz": cfg.rate_hz,
                   "algorithm": "PPO (stable-baselines3)", "squash": cfg.squash, "load": load(),
                   "cpu_steal": cpu_steal, "start_fit_error": start_error}, curve


def targets(rows: dict[str, dict], sweep: list[dict], cfg: RLConfig, training: dict) -> list[dict]:
    rl, best, c800 = rows["rl"], rows["best_constant"], rows["constant_800"]
    succeeding = [r for r in sweep if r["success_rate"] > 0]
    stiffest = max(succeeding, key=lambda r: r["k"]) if succeeding else None
    out = [{"target": "RL success rate ≥ the best constant's",
            "measured": f"{rl['success_rate'] * 100:.0f} % vs {best['success_rate'] * 100:.0f} % ({best['controller']})",
            "met": rl["success_rate"] >= best["success_rate"]},
           {"target": "RL peak contact force ≤ 0.7 × constant 800's",
            "measured": f"{rl['peak_force_n']:.1f} N vs 0.7 × {c800['peak_force_n']:.1f} = {0.7 * c800['peak_force_n']:.1f} N",
            "met": rl["peak_force_n"] <= 0.7 * c800["peak_force_n"]}]
    if stiffest is not None:
        out.append({"target": "RL deviation under the push ≤ 1.2 × that of the stiffest constant that succeeds",
                    "measured": f"{rl['deviation_m'] * 1e3:.1f} mm vs 1.2 × {stiffest['deviation_m'] * 1e3:.1f} mm "
                                f"({stiffest['controller']})",
                    "met": rl["deviation_m"] <= 1.2 * stiffest["deviation_m"]})
    out.append({"target": "training ≤ 30 min wall on this machine",
                "measured": f"{training['wall_s'] / 60:.1f} min, {training['steps']} steps (load {training['load']}"
                            + (f", CPU steal {training['cpu_steal'] * 100:.0f} %" if training.get("cpu_steal") is not None
                               else "") + ")",
                "met": training["wall_s"] <= 1800})
    # lockstep on a shared machine: the tick's absolute time measures the load, so the policy's tick is
    # compared with the constant's in the same run (the speed issue's realtime targets: vilc bench model)
    out.append({"target": "the model in the loop keeps the tick's time (tick p99 ≤ 1.5 × the constant's, same run)",
                "measured": f"tick p99 {rl['tick_p99_us']:.0f} µs vs constant 800 {c800['tick_p99_us']:.0f} µs; "
                            f"model p99 {rl['model_p99_us']:.0f} µs (lockstep, load {training['load']})",
                "met": rl["tick_p99_us"] <= 1.5 * c800["tick_p99_us"]})
    return out


def run(cfg: RLConfig) -> dict:
    from vilc.tools.rl import policy as RLP
    from vilc.tools.rl import report as R

    cfg.out = Path(cfg.out)
    (cfg.out / "plots").mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    seeds = [E.EVAL_SEED0 + i for i in range(cfg.runs)]
    ev = E.Evaluator(cfg.task, log_path=cfg.out / "server.log")
    try:
        _log(cfg, f"imitation model ({cfg.imitation})")
        imitation, imit_info, demo_positions = imitation_model(cfg, ev)
        (cfg.out / "imitation_model.pb").write_bytes(imitation.SerializeToString())
        _log(cfg, f"sweep of {len(cfg.sweep)} constant stiffnesses × {cfg.runs} episodes")
        t0 = time.monotonic()
        sweep_runs = run_jobs(cfg, ev, [(f"constant_{k:.0f}", ("constant", k), seeds) for k in cfg.sweep])
        sweep = [_sweep_row(k, sweep_runs[f"constant_{k:.0f}"]) for k in cfg.sweep]
        sweep_s = time.monotonic() - t0
        _log(cfg, f"sweep done in {sweep_s:.0f} s; training PPO for {cfg.steps} steps on {cfg.envs} environment(s)")
        model, training, curve = train_policy(cfg, imitation, float(ev.scene.task.goal[2, 3]))
        model.save(cfg.out / "ppo_policy.zip")
        residual = RLP.to_residual(model, models.LOG_RANGE, cfg.task.duration_s, cfg.offset_m, cfg.offset_max)
        rl_model = models.with_residual(imitation, residual)
        (cfg.out / "rl_model.pb").write_bytes(rl_model.SerializeToString())
        _log(cfg, f"trained: {training['steps']} steps in {training['wall_s']:.0f} s; evaluating")
        t0 = time.monotonic()
        # the hand schedules: what the stiffness alone, and with a pose offset, reach here; sanity
        # checks beside RL (not learned)
        jobs = [("imitation", ("model", imitation), seeds), ("rl", ("model", rl_model), seeds),
                ("hand_schedule", ("schedule", T.HandSchedule()), seeds), ("hand_press", ("schedule", HAND_PRESS), seeds)]
        if demo_positions is not None:  # Calinon et al. 2010: the stiffness from the demonstrations' spread
            K = stiffness_from_variability(demo_positions, *VARIABILITY_RANGE)
            jobs.append(("variability", ("schedule", T.ProfileSchedule(K)), seeds))
        learned = run_jobs(cfg, ev, jobs, trace_seed=seeds[0])
        eval_s = time.monotonic() - t0
        trace_800 = ev.run(("constant", 800.0), [seeds[0]], trace_seed=seeds[0])[0]["trace"]
    finally:
        ev.close()
    best = best_constant(sweep)
    by_k = {r["k"]: r for r in sweep}
    rows = {}
    soft = SOFT if SOFT in by_k else min(by_k)
    stiff = STIFF if STIFF in by_k else max(by_k)
    for name, k in (("constant_800", 800.0), ("best_constant", best["k"]), ("soft_constant", soft),
                    ("stiff_constant", stiff)):
        row = dict(by_k[k])
        row.update(controller=name, k_label=f"{k:.0f}")
        rows[name] = row
    labels = {"imitation": "model", "rl": "model × exp(residual)", "hand_schedule": "hand schedule (not learned)",
              "hand_press": "hand schedule with a pose offset (not learned)",
              "variability": "from the demonstrations' spread (Calinon et al. 2010)"}
    for name, label in labels.items():
        if name not in learned:
            continue
        rows[name] = E.summarize(name, learned[name])
        rows[name]["k_label"] = label
    evaluation = [rows[n] for n in ("constant_800", "best_constant", "soft_constant", "stiff_constant", "imitation", "rl",
                                    "variability", "hand_schedule", "hand_press") if n in rows]
    traces = {"rl": learned["rl"][0].pop("trace"), "hand_schedule": learned["hand_schedule"][0].pop("trace"),
              "hand_press": learned["hand_press"][0].pop("trace"), "constant_800": trace_800}
    for name in ("imitation", "variability"):
        if name in learned:
            learned[name][0].pop("trace", None)
    R.plot_sweep(sweep, cfg.task.corridor_m, cfg.out / "plots" / "sweep.png")
    R.plot_pareto(sweep, [rows[n] for n in ("imitation", "rl", "variability", "hand_schedule", "hand_press") if n in rows],
                  cfg.out / "plots" / "pareto.png")
    R.plot_profile(traces, cfg.task.transport_s, cfg.out / "plots" / "profile.png")
    baseline = float(np.mean([r for _, r in curve[:5]])) if curve else 0.0
    R.plot_training(curve, baseline, cfg.out / "plots" / "training.png")
    results = {"config": {"seed": cfg.seed, "steps": cfg.steps, "runs": cfg.runs, "envs": cfg.envs, "ray": cfg.ray,
                          "imitation": cfg.imitation, "rate_hz": cfg.rate_hz, "offset_m": list(cfg.offset_m),
                          "offset_max": None if cfg.offset_max is None else list(cfg.offset_max),
                          # the RL policy's playback goal relative to the seat [m] (its press is its offset)
                          "rl_playback_goal_offset": list(T.playback_goal_offset(cfg.offset_m[2] > 0))},
               "task": asdict(cfg.task), "imitation": {"model": imitation.name, **imit_info},
               "sweep": sweep, "best_constant_k": best["k"], "evaluation": evaluation,
               "training": {**training, "curve": curve}, "timing": {"sweep_s": sweep_s, "eval_s": eval_s},
               "runs_detail": {**sweep_runs, **learned},  # every episode's figures, by controller
               "hand_schedule": asdict(T.HandSchedule()), "hand_press": asdict(HAND_PRESS), "traces": traces}
    results["targets"] = targets(rows, sweep, cfg, training)
    results["wall_time_s"] = time.monotonic() - t_start
    P.write_json(cfg.out / "results.json", results)
    (cfg.out / "report.md").write_text(R.markdown(results))
    _log(cfg, f"done in {results['wall_time_s']:.0f} s: {cfg.out / 'report.md'}")
    return results


def _checked(ap: argparse.ArgumentParser, a: argparse.Namespace) -> tuple[float, ...]:
    """The arguments checked before anything starts (a bad one would otherwise fail minutes in); the
    sweep's stiffnesses [N/m]. Exits through ``ap.error`` naming the option and the reason."""
    try:
        sweep = tuple(float(x) for x in a.sweep.split(","))
    except ValueError:
        ap.error(f"--sweep {a.sweep!r}: comma-separated stiffnesses in N/m, e.g. 300,800,2000")
    if not all(np.isfinite(k) and k > 0 for k in sweep):
        ap.error(f"--sweep {a.sweep!r}: each stiffness must be a positive number of N/m")
    if 800.0 not in sweep:
        ap.error("--sweep must include 800 (the thesis's constant, a row of the evaluation)")
    for name in ("steps", "runs", "envs", "eval_workers", "demos"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} {getattr(a, name)}: must be at least 1")
    lo, hi = T.POLICY_RATE_HZ
    if not lo <= a.rate_hz <= hi:
        ap.error(f"--rate-hz {a.rate_hz:g}: the policy runs at {lo:g}..{hi:g} Hz")
    if not 0.0 <= a.offset_z <= MAX_POSE_OFFSET_M:
        ap.error(f"--offset-z {a.offset_z:g}: the vertical offset's range is 0..{MAX_POSE_OFFSET_M:g} m (0: none)")
    if a.offset_lifts and a.offset_z == 0:
        ap.error("--offset-lifts needs a vertical offset: set --offset-z above 0")
    return sweep


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="vilc rl", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("vilc-rl"))
    ap.add_argument("--steps", type=int, default=RLConfig.steps, help="PPO environment steps")
    ap.add_argument("--runs", type=int, default=RLConfig.runs, help="evaluation episodes per controller")
    ap.add_argument("--sweep", default=",".join(f"{k:.0f}" for k in SWEEP), help="constant stiffnesses [N/m]")
    ap.add_argument("--envs", type=int, default=RLConfig.envs, help="training environments (one server and process each)")
    ap.add_argument("--ray", action="store_true", help="evaluation episodes on Ray workers (the ray extra)")
    ap.add_argument("--ray-address", default=None, help="a running Ray cluster (default: a local one)")
    ap.add_argument("--eval-workers", type=int, default=2, help="Ray workers (with --ray)")
    ap.add_argument("--imitation", choices=("demos", "constant"), default="demos")
    ap.add_argument("--demos", type=int, default=3)
    ap.add_argument("--rate-hz", type=float, default=20.0)
    ap.add_argument("--offset-z", type=float, default=RLConfig.offset_m[2],
                    help="the action's vertical pose-offset range [m] (0: the stiffness alone)")
    ap.add_argument("--offset-lifts", action="store_true",
                    help="let the vertical offset lift the target as well as press it down (by default it "
                         "only presses)")
    ap.add_argument("--squash", action="store_true",
                    help="squash PPO's actions with tanh rather than clip them (the export's last layer tanh)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    sweep = _checked(ap, a)
    cfg = RLConfig(seed=a.seed, out=a.out, steps=a.steps, runs=a.runs, sweep=sweep, envs=a.envs, ray=a.ray,
                   ray_address=a.ray_address, eval_workers=a.eval_workers, imitation=a.imitation, demos=a.demos,
                   rate_hz=a.rate_hz, offset_m=(0.0, 0.0, a.offset_z), squash=a.squash, quiet=a.quiet,
                   offset_max=None if a.offset_z == 0 or a.offset_lifts else RLConfig.offset_max)
    res = run(cfg)
    for t in res["targets"]:
        print(f"{'met   ' if t['met'] else 'MISSED'} {t['target']}: {t['measured']}")
    return 0
