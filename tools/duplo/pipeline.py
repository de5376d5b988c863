"""The stages of the Duplo experiment (thesis Algorithm 1 on SPEC §4's task), each driving the server
only through the client — so the same code runs against any vilc server with the duplo scene.

The whole experiment runs under a held lockstep clock: every tick is stepped by this process, so the
same seed gives the same demonstrations, executions and datasets on every run and machine.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from vilc.client import Arm, Sim
from vilc.tools.duplo.operator import HumanPath, OperatorConfig, VirtualOperator

HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
GOAL_OFFSET = (0.0, 0.0, -0.03)  # §5.1: the goal 3 cm below the real one
EXTEND_S = 2.0  # 8 s of demonstration → 10 s of execution
SEATED_DEPTH_M = 1e-3  # success: seated within 1 mm of full depth ...
LATERAL_M = 1e-3  # ... with a lateral error below 1 mm


@dataclass
class Task:
    """The seat and how the held brick sits in the hand, read from the simulator's body poses."""

    goal: np.ndarray  # TCP pose with the held brick fully seated, 4x4
    tcp_from_held: np.ndarray  # 4x4

    @staticmethod
    def from_sim(arm: Arm, sim: Sim) -> "Task":
        T_seat = sim.body_pose("brick_seat")
        T_held = sim.body_pose("brick_held")
        tcp_from_held = np.linalg.inv(arm.get_pose()) @ T_held
        return Task(goal=T_seat @ np.linalg.inv(tcp_from_held), tcp_from_held=tcp_from_held)


def insertion(sim: Sim) -> tuple[float, float]:
    """(missing depth [m], lateral error [m]) of the held brick against its seat."""
    T_seat = sim.body_pose("brick_seat")
    T_held = sim.body_pose("brick_held")
    d = T_held[:3, 3] - T_seat[:3, 3]
    return float(d[2]), float(np.linalg.norm(d[:2]))


def seated(depth: float, lateral: float) -> bool:
    return depth <= SEATED_DEPTH_M and lateral < LATERAL_M


@dataclass
class Demonstration:
    index: int
    seed: int
    q_start: np.ndarray  # joints the demonstration starts from [rad]
    poses: np.ndarray  # (N, 4, 4) end-effector poses at rate_hz
    rate_hz: float
    depth: float  # at the end of the demonstration [m]
    lateral: float
    success: bool

    def save(self, folder: Path) -> Path:
        p = folder / f"demo_{self.index:02d}.npz"
        np.savez_compressed(p, q_start=self.q_start, poses=self.poses, rate_hz=self.rate_hz, seed=self.seed,
                            depth=self.depth, lateral=self.lateral, success=self.success)
        return p


@dataclass
class Execution:
    demo: int
    recording: str
    depth: float
    lateral: float
    success: bool
    peak_force_n: float
    mean_contact_force_n: float
    seconds: float  # robot time of the playback
    tracking_rmse_m: float


def random_start(rng: np.random.Generator, task: Task) -> np.ndarray:
    """A start pose above the table: off the seat by a random offset, tilted and turned a little."""
    T = task.goal.copy()
    T[:3, 3] += [rng.uniform(-0.10, 0.10), rng.uniform(-0.15, 0.15), rng.uniform(0.12, 0.24)]
    tilt = np.array([rng.uniform(-0.12, 0.12), rng.uniform(-0.12, 0.12), rng.uniform(-0.25, 0.25)])
    T[:3, :3] = T[:3, :3] @ pin.exp3(tilt)
    return T


EPISODES = ("teach", "execute", "online_start", "online")


def episode_seed(kind: str, seed: int) -> int:
    """The simulator's noise seed for one episode (``Sim.reset(seed=...)``): one per kind and seed, never 0,
    so an episode's numbers do not depend on how many ticks the server ran before it."""
    return int(np.random.SeedSequence([EPISODES.index(kind), seed]).generate_state(1, np.uint64)[0]) | 1


def move_to_start(arm: Arm, sim: Sim, start: np.ndarray, seed: int) -> np.ndarray:
    """Home, then a stiff Cartesian move to ``start``; returns the joints reached. ``seed``: the
    simulator's noise seed for the move (see :func:`episode_seed`)."""
    sim.reset(HOME, seed=seed)
    arm.goto_pose(start, 2.5, stiffness=[2500] * 3 + [200] * 3)
    return arm.get_joints()


def teach(arm: Arm, sim: Sim, clock, task: Task, index: int, seed: int, cfg: OperatorConfig = OperatorConfig()) -> Demonstration:
    """Kinaesthetic teaching (Algorithm 1, step 1): guide mode, the virtual operator's hand, the pose
    recorded at ``cfg.rate_hz`` for ``cfg.duration_s``."""
    rng = np.random.default_rng(seed)
    q_start = move_to_start(arm, sim, random_start(rng, task), episode_seed("teach", seed))
    T0 = arm.get_pose()
    path = HumanPath(rng, T0[:3, 3], T0[:3, :3], task.goal[:3, 3], task.goal[:3, :3], cfg)
    operator = VirtualOperator(path, cfg)
    ticks = int(round(1.0 / (cfg.rate_hz * arm.info.tick_s)))
    n = int(round(cfg.duration_s * cfg.rate_hz))
    skill = arm.run_guide_mode(cfg.duration_s + 1.0, block=False, name=f"teach_{index}")
    clock.step(1)
    poses = np.empty((n, 4, 4))
    for k in range(n):
        s = arm.state
        poses[k] = s.O_T_EE
        clock.step(ticks, wrench=operator.wrench(k / cfg.rate_hz, s.O_T_EE, s.O_dP_EE))
    sim.clear_wrench()
    arm.stop_skill(skill)
    clock.step(5)
    depth, lateral = insertion(sim)
    return Demonstration(index, seed, q_start, poses, cfg.rate_hz, depth, lateral, seated(depth, lateral))


def execute(arm: Arm, sim: Sim, demo: Demonstration, path: Path,
            stiffness: float | Callable = 800.0, rotational: float = 30.0) -> Execution:
    """Impedance-controlled execution (Algorithm 1, step 2): the demonstration played back at its
    rate from its start posture, the goal 3 cm below and 2 s longer, telemetry recorded to MCAP."""
    sim.reset(demo.q_start, seed=episode_seed("execute", demo.seed))
    if callable(stiffness):
        k = stiffness
    else:
        k = [stiffness] * 3 + [rotational] * 3
    with arm.record(path):
        result = arm.execute_pose_trajectory(demo.poses, demo.rate_hz, stiffness=k, goal_offset=GOAL_OFFSET,
                                             extend_s=EXTEND_S, name=f"execute_{demo.index}")
        arm.wait_for_state(result.end_seq + 20)
    depth, lateral = insertion(sim)
    cols = arm.history(since_seq=result.start_seq, until_seq=result.end_seq - 1)  # end_seq: the hold took over
    force = np.linalg.norm(cols["O_F_ext_hat_K"][:, :3], axis=1)
    contact = force > 2.0
    T, Td = cols["O_T_EE"][:, 12:15], cols["O_T_EE_d"][:, 12:15]
    return Execution(demo.index, str(path), depth, lateral, seated(depth, lateral), float(force.max()),
                     float(force[contact].mean()) if contact.any() else 0.0, (cols["seq"].size - 1) * arm.info.tick_s,
                     float(np.sqrt(np.mean(np.sum((T - Td) ** 2, axis=1)))))


def teach_and_execute(arm: Arm, sim: Sim, clock, task: Task, index: int, seed: int,
                      folder: Path) -> tuple[Demonstration, Execution]:
    """Demonstration ``index`` taught (its npz saved in ``folder``) and played back (recorded there)."""
    demo = teach(arm, sim, clock, task, index, seed=seed, cfg=OperatorConfig())
    demo.save(folder)
    return demo, execute(arm, sim, demo, folder / f"execution_{index:02d}.mcap")


@dataclass
class Stage:
    """What a run keeps of each stage, for results.json and the report."""

    demos: list[Demonstration] = field(default_factory=list)
    executions: list[Execution] = field(default_factory=list)

    def executions_json(self) -> list[dict]:
        return [asdict(e) for e in self.executions]


def write_json(path: Path, data) -> None:
    path.write_text(json.dumps(data, indent=2, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
