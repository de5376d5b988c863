"""Evaluation episodes placed on Ray workers (the optional ``ray`` extra): one actor per worker, each
owning its simulator server (:class:`vilc.tools.rl.evaluate.Evaluator`); the seeds of every job are
dealt round-robin over them. Episodes are seeded, so the results equal a local run's bit for bit.

``address=None`` starts a local Ray instance for the call; ``address="auto"`` (or a cluster's address)
places the workers on a running cluster — its nodes need vilc and the simulator installed.
"""

from __future__ import annotations

from vilc.gym import task as T
from vilc.tools.rl.evaluate import Evaluator


def run_ray(jobs: list[tuple[str, tuple, list[int]]], workers: int, cfg: T.TaskConfig = T.TaskConfig(),
            trace_seed: int | None = None, address: str | None = None) -> dict:
    """{name: [figures per seed]} for jobs [(name, controller, seeds)], on ``workers`` Ray actors."""
    import ray

    started = not ray.is_initialized()
    if started:
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
    try:
        remote = ray.remote(num_cpus=1)(Evaluator)
        actors = [remote.remote(cfg) for _ in range(workers)]
        try:
            pending = []
            for name, ctrl, seeds in jobs:
                for i, actor in enumerate(actors):
                    part = list(seeds)[i::workers]
                    if part:
                        pending.append((name, part, actor.run.remote(ctrl, part, trace_seed)))
            by_seed: dict[str, dict[int, dict]] = {name: {} for name, _, _ in jobs}
            for name, part, ref in pending:
                for s, m in zip(part, ray.get(ref)):
                    by_seed[name][s] = m
        finally:
            # each actor stops its own server (by its PID) before it is killed; generous on a loaded machine
            for actor in actors:
                try:
                    ray.get(actor.close.remote(), timeout=300)
                finally:
                    ray.kill(actor)
        return {name: [by_seed[name][s] for s in seeds] for name, _, seeds in jobs}
    finally:
        if started:
            ray.shutdown()
