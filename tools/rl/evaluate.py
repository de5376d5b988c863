"""Episodes of server-side controllers (a constant stiffness, the imitation model, the RL policy in the
loop) on the seeded task, in this process or spread over workers that each own a simulator server."""

from __future__ import annotations

import numpy as np
from vilc.client import Arm, Sim
from vilc.gym import task as T
from vilc.tools.embedded import EmbeddedServer

EVAL_SEED0 = 10_000  # evaluation episodes are seeds 10 000, 10 001, ... (training draws its own)


class Evaluator:
    """A simulator server of its own, its clock held, and the task's scene; runs episodes on request."""

    def __init__(self, cfg: T.TaskConfig = T.TaskConfig(), connect: str | None = None, log_path=None) -> None:
        self.server = None
        if connect is None:
            self.server = EmbeddedServer(scene="duplo", log_path=log_path, extra=["--set", "step_lease_s=3600"])
            connect = self.server.endpoint
        self.arm = Arm("panda", connect)
        self.sim = Sim("panda", connect)
        self._ctx = self.sim.lockstep(self.arm, chunk=25)
        self.scene = T.Scene(self.arm, self.sim, self._ctx.__enter__(), cfg)

    def run(self, controller: tuple, seeds, trace_seed: int | None = None) -> list[dict]:
        """The figures of one episode per seed (:func:`vilc.gym.task.measure`); with ``trace_seed`` that
        episode also keeps its 100 Hz trace."""
        return [T.run_episode(self.scene, int(s), controller, keep_trace=s == trace_seed) for s in seeds]

    def close(self) -> None:
        try:
            self._ctx.__exit__(None, None, None)
        finally:
            self.sim.close()
            self.arm.close()
            if self.server is not None:
                self.server.stop()


def summarize(name: str, runs: list[dict]) -> dict:
    """One row of results.json's ``evaluation``."""
    ok = [r for r in runs if r["success"]]
    return {"controller": name, "runs": len(runs),
            "success_rate": float(np.mean([r["success"] for r in runs])),
            "peak_force_n": float(np.mean([r["peak_force_n"] for r in runs])),
            "peak_force_max_n": float(np.max([r["peak_force_n"] for r in runs])),
            "mean_force_n": float(np.mean([r["mean_force_n"] for r in runs])),
            "deviation_m": float(np.mean([r["deviation_m"] for r in runs])),
            "deviation_max_m": float(np.max([r["deviation_m"] for r in runs])),
            "insertion_time_s": float(np.mean([r["insertion_time_s"] for r in ok])) if ok else float("nan"),
            "wall_rate": float(np.mean([r["wall"] for r in runs])),
            "guard_clips": int(np.sum([r["guard_clips"] for r in runs])),
            "tick_p99_us": float(np.median([r["tick_p99_us"] for r in runs])),
            "model_p99_us": float(np.median([r["model_p99_us"] for r in runs]))}


def run_local(evaluator: Evaluator, jobs: list[tuple[str, tuple, list[int]]], trace_seed: int | None = None) -> dict:
    """{name: [figures per seed]} for jobs [(name, controller, seeds)], in this process."""
    return {name: evaluator.run(ctrl, seeds, trace_seed) for name, ctrl, seeds in jobs}
