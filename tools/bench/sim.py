"""``vilc bench sim``: how fast the lockstep clock runs — simulated seconds per wall second through the
ordinary client (``Sim.lockstep``, blocking moves), in the empty (table) and the Duplo scene, under
joint and Cartesian impedance — and a small ``vilc duplo`` run with its phases timed one by one.

Each case also gives simulated seconds per CPU second of server and client together: on a shared
machine that figure moves less than the wall-clock one. The Duplo scene's Cartesian case is the
insertion itself (the online evaluation's planned path from a seeded start, onto the studs), so its
contact is in the figure.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from vilc.client import Arm, Sim
from vilc.tools.bench.calibrate import load
from vilc.tools.bench.common import POSTURES, _cpu_seconds
from vilc.tools.duplo.workers import CHUNK  # ticks per step while a blocking call waits, as vilc duplo steps
from vilc.tools.embedded import EmbeddedServer


def _joint_moves(arm: Arm, sim: Sim, clock, seconds: float) -> None:
    sim.reset(POSTURES[0], seed=1)
    i = 0
    while clock.ticks * arm.info.tick_s < seconds:
        i += 1
        arm.goto_joints(POSTURES[i % 2], 2.0)


def _cartesian_moves(arm: Arm, sim: Sim, clock, seconds: float) -> None:
    goals = []
    for q in POSTURES:
        sim.reset(q, seed=1)
        goals.append(arm.get_pose())
    i = 0
    while clock.ticks * arm.info.tick_s < seconds:
        i += 1
        arm.goto_pose(goals[i % 2], 2.0)


def _insertions(arm: Arm, sim: Sim, clock, seconds: float) -> None:
    from vilc.client.arm import THESIS_STIFFNESS
    from vilc.tools.duplo import online
    from vilc.tools.duplo import pipeline as P

    task = P.Task.from_sim(arm, sim)
    run = 0
    while clock.ticks * arm.info.tick_s < seconds:
        start = P.random_start(np.random.default_rng(run), task)
        P.move_to_start(arm, sim, start, P.episode_seed("online_start", run + 1))
        path = online.planned_path(arm.get_pose(), task.goal)
        arm.execute_pose_trajectory(path, online.RATE_HZ, stiffness=THESIS_STIFFNESS, goal_offset=P.GOAL_OFFSET,
                                    extend_s=P.EXTEND_S, name=f"bench_insertion_{run}")
        run += 1


WORK = {("table", "joint"): _joint_moves, ("table", "cartesian"): _cartesian_moves,
        ("duplo", "joint"): _joint_moves, ("duplo", "cartesian"): _insertions}


def lockstep_rate(scene: str, controller: str, seconds: float = 10.0) -> dict:
    """At least ``seconds`` of simulated time of the case's work, stepped through the client."""
    # (a first start after a change compiles the tick's kernels into their cache: minutes when loaded)
    with EmbeddedServer(clock="lockstep", scene=scene, startup_timeout=300.0) as server, \
            Arm("panda", connect=server.endpoint) as arm, Sim("panda", connect=server.endpoint) as sim:
        with sim.lockstep(arm, chunk=CHUNK) as clock:
            sim.reset(seed=1)
            clock.step(1)
            clock.ticks = 0
            wall, cpu, srv = time.perf_counter(), time.process_time(), _cpu_seconds(server.proc.pid)
            WORK[scene, controller](arm, sim, clock, seconds)
            wall = time.perf_counter() - wall
            cpu = time.process_time() - cpu + _cpu_seconds(server.proc.pid) - srv
            sim_s = clock.ticks * arm.info.tick_s
    return {"scene": scene, "controller": controller, "sim_s": sim_s, "wall_s": wall, "cpu_s": cpu,
            "rate": sim_s / wall, "rate_cpu": sim_s / cpu, "load": load()}


def duplo_phases(workers: int = 0, demos: int = 1, online_runs: int = 2) -> dict:
    """A small ``vilc duplo`` (seeded, the default networks and epochs): its timings, phase by phase."""
    from vilc.tools.duplo import experiment

    with tempfile.TemporaryDirectory(prefix="vilc-bench-duplo-") as tmp:
        cfg = experiment.ExperimentConfig(demos=demos, seed=0, out=Path(tmp), online_runs=online_runs, quiet=True,
                                          workers=workers)
        results = experiment.run(cfg)
    return {"config": f"--demos {demos} --online-runs {online_runs}", "timings": results["timings"], "load": load()}


def bench_sim(seconds: float = 10.0, duplo: bool = True, workers: int = 0) -> dict:
    cases = [lockstep_rate(scene, ctrl, seconds) for scene in ("table", "duplo") for ctrl in ("joint", "cartesian")]
    out = {"cases": cases, "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()}
    if duplo:
        out["duplo"] = duplo_phases(workers)
    return out
