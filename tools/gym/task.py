"""The task where impedance matters: the Duplo insertion with uncertainty the planner does not know, a
push during transport and a corridor of virtual walls — seeded, so one seed is one episode, bit for bit.

* **Goal error.** The planner aims at the seat displaced by a random lateral offset and yaw (``TaskConfig
  .goal_error_m``, ``yaw_error_rad``). It is the planner's goal that is wrong, not the base brick that is
  moved: relative to the arm the two are the same uncertainty (the seat is not where the plan thinks),
  and a wrong goal needs no change to the scene's fixed, contact-tuned base brick. A stiff lateral
  impedance holds the brick on the wrong spot and presses it on the studs' chamfers; a compliant one
  lets the chamfers guide it in.
* **Push.** A lateral push of random size, sign and time during the transport (``push_n`` for
  ``push_s``), across the corridor.
* **Corridor.** The transport runs along y at the planned x, and the brick must stay within
  ``corridor_m`` of it (judged from the telemetry's measured position against the planned path, not
  against the desired one, which a pose offset moves). A soft
  arm is pushed out of it, a stiff one stays inside. Virtual walls (the server's termination) stand at
  ``walls_m``, further out: a very soft arm that reaches them ends the skill (the arm holds) — a
  failure whose deviation counts only up to the wall. The walls are not the corridor itself because a
  run they end has no further deviation to measure.

Every measure comes from the server's own telemetry (the tick's estimated wrench, the measured and the
desired pose) and the simulator's body poses (the success: the held brick seated on its seat), never
from what a controller reports.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pinocchio as pin
from vilc.client import Arm, Sim
from vilc.client.stream import ImpedanceStream
from vilc.client.terminations import VirtualWalls
from vilc.protocol.limits import MAX_POSE_OFFSET_M as MAX_OFFSET
from vilc.tools.duplo import online
from vilc.tools.duplo import pipeline as P

ROTATIONAL = (30.0, 30.0, 30.0)  # [Nm/rad] Table 5.1, for every controller
START_STIFFNESS = [2500.0] * 3 + [200.0] * 3  # the move to the start pose
POLICY_RATE_HZ = (20.0, 100.0)  # [Hz] the lowest and highest rate a policy streams at
CONTACT_N = 2.0  # a force above this counts as contact (the Duplo pipeline's threshold)


@dataclass(frozen=True)
class TaskConfig:
    goal_error_m: float = 0.001  # [m] the planner's goal is off by up to this in x and in y
    yaw_error_rad: float = float(np.deg2rad(1.5))  # ... and turned by up to this about z
    push_n: tuple[float, float] = (10.0, 15.0)  # [N] the push's size, along ±x
    push_s: float = 0.3  # [s]
    push_window: tuple[float, float] = (0.35, 0.75)  # the push starts in this fraction of the transport
    corridor_m: float = 0.012  # [m] the corridor's half-width about the planned x
    walls_m: float = 0.036  # [m] the virtual walls' half-width about it
    start_y: tuple[float, float] = (0.08, 0.14)  # [m] the start's distance from the seat along ±y
    start_z: tuple[float, float] = (0.07, 0.11)  # [m] the start's height above the seat
    path_s: float = 5.0  # [s] the planned path (online.planned_path: transport half of it, then down)
    extend_s: float = 1.5  # [s] to the playback's goal after the path (3 cm below the seat, or the seat)
    rate_hz: float = 100.0  # the path's sample rate

    @property
    def transport_s(self) -> float:
        return 0.6 * self.path_s  # planned_path: to above the seat in 0.5, a pause to 0.6

    @property
    def duration_s(self) -> float:
        """The playback skill's duration [s] (the path and the extension)."""
        n = int(round(self.path_s * self.rate_hz))
        return (n - 1) / self.rate_hz + self.extend_s


@dataclass(frozen=True)
class Episode:
    """One seeded episode: where it starts, where the planner thinks the seat is, when and how it is pushed."""

    seed: int
    start: np.ndarray  # TCP start pose, 4x4
    plan_goal: np.ndarray  # the planner's (wrong) goal, 4x4
    goal_error: np.ndarray  # (dx, dy, dyaw) [m, m, rad]
    push_t: float  # [s] after the skill starts
    push: np.ndarray  # (3,) [N], base frame
    noise_seed: int  # the simulator's sensor-noise seed (Sim.reset)

    def walls(self, cfg: TaskConfig) -> VirtualWalls:
        x = self.plan_goal[0, 3]
        return VirtualWalls(lower=[x - cfg.walls_m, -1.0, -0.05], upper=[x + cfg.walls_m, 1.0, 1.0])


def sample_episode(seed: int, task: P.Task, cfg: TaskConfig) -> Episode:
    """The episode of ``seed`` (a pure function of it and the scene)."""
    rng = np.random.default_rng(np.random.SeedSequence([14, seed]))
    err = np.array([rng.uniform(-1, 1) * cfg.goal_error_m, rng.uniform(-1, 1) * cfg.goal_error_m,
                    rng.uniform(-1, 1) * cfg.yaw_error_rad])
    goal = task.goal.copy()
    goal[:2, 3] += err[:2]
    goal[:3, :3] = pin.exp3(np.array([0.0, 0.0, err[2]])) @ goal[:3, :3]
    start = goal.copy()
    start[1, 3] += rng.choice([-1.0, 1.0]) * rng.uniform(*cfg.start_y)
    start[2, 3] += rng.uniform(*cfg.start_z)
    start[:3, :3] = pin.exp3(np.array([0.0, 0.0, rng.uniform(-0.2, 0.2)])) @ goal[:3, :3]
    push_t = rng.uniform(*cfg.push_window) * 0.5 * cfg.path_s
    push = np.array([rng.choice([-1.0, 1.0]) * rng.uniform(*cfg.push_n), 0.0, 0.0])
    noise = int(np.random.SeedSequence([14, seed, 1]).generate_state(1, np.uint64)[0]) | 1
    return Episode(seed, start, goal, err, float(push_t), push, noise)


class Scene:
    """The Duplo cell under a held lockstep clock: the task read once, a nominal posture above the seat."""

    def __init__(self, arm: Arm, sim: Sim, clock, cfg: TaskConfig = TaskConfig()) -> None:
        self.arm, self.sim, self.clock, self.cfg = arm, sim, clock, cfg
        sim.reset(P.HOME, seed=1)
        self.task = P.Task.from_sim(arm, sim)
        above = self.task.goal.copy()
        above[2, 3] += np.mean(cfg.start_z)
        move(arm, clock, above, 2.5)
        self.q_nominal = arm.get_joints()

    def episode(self, seed: int) -> Episode:
        return sample_episode(seed, self.task, self.cfg)

    def true_goal(self) -> np.ndarray:
        return self.task.goal


@dataclass(frozen=True)
class HandSchedule:
    """A hand-written variable impedance, the sanity check of what a schedule can reach here (not a
    learned controller): stiff on every axis during the transport; after it ``k_lateral`` laterally
    and, vertically, a press of about ``force_n``:

    * without ``press_offset``, the stiffness alone: ``k_z = force_n / (z - z_d)`` at the current
      distance below the desired pose, within [``k_min``, ``k_max``] (``k_descent`` while the arm is
      not below its target);
    * with ``press_offset`` (VICES's pose offset): the playback's own descent at ``k_descent`` until
      the brick touches (a force above ``CONTACT_N``), then ``k_z = k_press`` and the desired position
      moved toward ``force_n / k_press`` below where the brick is, at most ``offset_speed`` per second
      (within the offset's bounds): a force press, whatever the goal's error or the playback's
      extension below the seat. (An offset set at once, before the contact, threw the brick onto the
      studs: peaks of 100-160 N.)

    Called once per control period with the run; gives the stiffness (3,) [N/m] and the pose offset
    (3,) [m] (None without ``press_offset``), streamed."""

    k_transport: float = 2400.0  # [N/m]
    k_lateral: float = 1200.0
    force_n: float = 18.0  # [N] about what the press fit slides at
    k_descent: float = 800.0
    k_min: float = 200.0
    k_max: float = 2400.0
    press_offset: bool = False
    k_press: float = 600.0  # [N/m] the vertical stiffness of the force press
    offset_speed: float = 0.05  # [m/s] how fast the press's offset moves
    #: within ``ease_m`` of full depth the press eases to ``ease_n``: a brick driven home at the press's
    #: force hits the base brick with a 3-4 N spike (measured); the last ``ease_m`` are inside "seated"
    ease_m: float = 0.0008
    ease_n: float = 12.0

    def __call__(self, run: Run) -> tuple[np.ndarray, np.ndarray | None]:
        state, cfg = run.scene.arm.state, run.scene.cfg
        if run.t < cfg.transport_s:
            return np.full(3, self.k_transport), (np.zeros(3) if self.press_offset else None)
        if self.press_offset:
            last = run.sent_offset[2]
            if last == 0.0 and not np.linalg.norm(state.O_F_ext_hat_K[:3]) > CONTACT_N:  # not touched yet
                return np.array([self.k_lateral, self.k_lateral, self.k_descent]), np.zeros(3)
            z_plan = state.O_T_EE_d[2, 3] - last  # the playback's own target
            depth = state.O_T_EE[2, 3] - run.scene.true_goal()[2, 3]  # the goal's error is lateral only
            force = self.ease_n if depth < self.ease_m else self.force_n
            want = state.O_T_EE[2, 3] - force / self.k_press - z_plan
            step = self.offset_speed / run.rate_hz
            dz = float(np.clip(np.clip(want, last - step, last + step), -MAX_OFFSET, MAX_OFFSET))
            return np.array([self.k_lateral, self.k_lateral, self.k_press]), np.array([0.0, 0.0, dz])
        d = float(state.O_T_EE[2, 3] - state.O_T_EE_d[2, 3])
        kz = self.k_descent if not d > 0 else float(np.clip(self.force_n / d, self.k_min, self.k_max))
        return np.array([self.k_lateral, self.k_lateral, kz]), None


#: the press as ``vilc rl`` evaluates it: laterally soft after the transport, so the chamfers can turn
#: the brick (with 1200 N/m the bricks with the largest yaw errors, 1.45°, stuck 2.8-3.1 mm short;
#: with 300 N/m they seated, 18.6-18.8 N)
HAND_PRESS = HandSchedule(press_offset=True, k_lateral=300.0)


@dataclass(frozen=True)
class ProfileSchedule:
    """A stiffness profile along the planned path, streamed each control period: ``K`` (N, 3, 3) [N/m]
    sampled evenly over ``path_s`` (then its last value). The variability baseline
    (:func:`vilc.client.learning.variability.stiffness_from_variability`) runs as one."""

    K: np.ndarray

    def __call__(self, run: Run) -> tuple[np.ndarray, None]:
        u = min(run.t / run.scene.cfg.path_s, 1.0)
        return self.K[int(round(u * (len(self.K) - 1)))], None


SETTLE_S = 0.2  # [s] after a move, before the next skill


def move(arm: Arm, clock, pose: np.ndarray, seconds: float) -> None:
    """A stiff Cartesian move stepped for exactly ``seconds + SETTLE_S`` of robot time: a blocking move
    would step until its end's status arrived, a number of ticks that depends on message timing."""
    skill = arm.goto_pose(pose, seconds, stiffness=START_STIFFNESS, block=False)
    n = int(round((seconds + SETTLE_S) / arm.info.tick_s))
    for _ in range(n // 100):
        clock.step(100)
    if n % 100:
        clock.step(n % 100)
    result = arm.wait_for_skill(10.0, skill)
    if result.state not in ("done",):
        raise RuntimeError(f"the move to the episode's start ended {result.state}: {result.reason} {result.detail}")


def stiffness6(k) -> list[float]:
    """The Cartesian stiffness a stream or skill takes, from a translational one: (3,) [N/m] on the
    diagonal (or a scalar on each axis), or (3, 3) whole; the rotational part :data:`ROTATIONAL`."""
    k = np.asarray(k, float)
    if k.shape == (3, 3):
        K = np.diag([0.0, 0.0, 0.0, *ROTATIONAL])
        K[:3, :3] = 0.5 * (k + k.T)
        return K.ravel().tolist()
    return [*np.broadcast_to(k, (3,)), *ROTATIONAL]


def presses_with_offset(controller: tuple) -> bool:
    """Whether ``controller`` presses the brick down with a vertical pose offset of its own: a model whose
    residual has one (``offset_range`` on z), or a hand schedule with ``press_offset``."""
    kind, value = controller
    if kind == "model":
        return value.HasField("residual") and len(value.residual.offset_range) == 3 and value.residual.offset_range[2] > 0
    return kind == "schedule" and bool(getattr(value, "press_offset", False))


def playback_goal_offset(offset_press: bool) -> tuple[float, float, float]:
    """The playback's goal relative to the seat [m] (the skill's ``goal_offset``, reached over ``extend_s``
    after the path): §5.1's 3 cm below it for a controller that presses with its stiffness alone, the
    seat itself for one that presses with a vertical pose offset (``offset_press``; for a controller,
    :func:`presses_with_offset`). That offset is its press; with the extension as well the two add up,
    and the RL policy's press climbed from 14 N to 21 N after the brick was home (measured: its peak
    force 22.1 N with the extension, 15.6 N without it, the same policy on the same 12 episodes)."""
    return (0.0, 0.0, 0.0) if offset_press else P.GOAL_OFFSET


class Run:
    """One episode being executed: start it, ``advance`` it one control period at a time, then ``finish``.

    ``controller``: ``("constant", k)`` k in N/m; ``("model", ImpedanceModel)`` evaluated by the server
    every tick; ``("stream", k0)`` stiffness (and a pose offset) sent by the caller each period
    (``advance(k, offset)``); ``("schedule", HandSchedule)`` a stream the schedule gives each period.
    ``goal_offset``: the playback's goal relative to the seat [m] (None: :func:`playback_goal_offset` of
    :func:`presses_with_offset`)."""

    def __init__(self, scene: Scene, ep: Episode, controller: tuple, rate_hz: float = 20.0, name: str = "duplo_rl",
                 goal_offset=None) -> None:
        self.scene, self.ep = scene, ep
        arm, sim, cfg = scene.arm, scene.sim, scene.cfg
        sim.reset(scene.q_nominal, seed=ep.noise_seed)
        move(arm, scene.clock, ep.start, 1.0)
        self.clips0 = arm.state.safety["stiffness_rate"]
        path = online.planned_path(arm.get_pose(), ep.plan_goal, cfg.path_s, cfg.rate_hz)
        self.plan = path[:, :3, 3].copy()  # [m] (N, 3) the planned positions at cfg.rate_hz (x: the corridor's centre)
        kind, value = controller
        goal_offset = playback_goal_offset(presses_with_offset(controller)) if goal_offset is None else goal_offset
        kw = dict(goal_offset=list(goal_offset), extend_s=cfg.extend_s, walls=ep.walls(cfg), block=False, name=name)
        self.stream: ImpedanceStream | None = None
        self.schedule = value if kind == "schedule" else None
        self.sent_offset = np.zeros(3)  # [m] the last pose offset streamed
        self.tick = 0  # ticks since the skill was submitted
        if kind == "schedule":
            kind, value = "stream", value(self)[0]
        if kind == "constant":
            self.skill = arm.execute_pose_trajectory(path, cfg.rate_hz, stiffness=stiffness6(value), **kw)
        elif kind == "model":
            self.skill = arm.execute_pose_trajectory(path, cfg.rate_hz, stiffness=stiffness6(800.0),
                                                     learned_model=value, **kw)
        elif kind == "stream":
            self.skill = arm.execute_pose_trajectory(path, cfg.rate_hz, stiffness=stiffness6(value), variable=True, **kw)
            self.stream = arm._followed(ImpedanceStream(arm, self.skill))
        else:
            raise ValueError(f"controller {kind!r}: use 'constant', 'model', 'stream' or 'schedule'")
        self.rate_hz = rate_hz
        self.ticks_per_step = max(1, int(round(1.0 / (rate_hz * arm.info.tick_s))))
        self.push_tick = int(round(ep.push_t / arm.info.tick_s))
        self.last_seq = arm.state.seq
        self.done = False

    @property
    def t(self) -> float:
        """Time since the skill was submitted [s]."""
        return self.tick * self.scene.arm.info.tick_s

    def planned(self, t: np.ndarray, axis: int) -> np.ndarray:
        """The planned path's position along ``axis`` [m] at skill times ``t`` [s] (N,), interpolated as
        the playback does (its last sample after it; the extension below the seat is not in it)."""
        return np.interp(t, np.arange(len(self.plan)) / self.scene.cfg.rate_hz, self.plan[:, axis])

    def deviation(self, cols: dict, t: np.ndarray) -> np.ndarray:
        """(N,) [m] the end effector's distance across the corridor (x) from the planned path, for rows
        ``cols`` at skill times ``t`` [s]."""
        return np.abs(cols["O_T_EE"][:, 12] - self.planned(t, 0))

    def below(self, cols: dict, t: np.ndarray) -> np.ndarray:
        """(N,) [m] how far the end effector is below the planned path (negative: above it)."""
        return self.planned(t, 2) - cols["O_T_EE"][:, 14]

    def transport_peaks(self, cols: dict, t: np.ndarray) -> tuple[float, float]:
        """(peak deviation across the corridor, peak drop below the planned path, at least 0) [m] over
        the rows of ``cols`` (skill times ``t``) that fall in the transport; (0, 0) for none."""
        transport = t < self.scene.cfg.transport_s
        if not transport.any():
            return 0.0, 0.0
        return float(self.deviation(cols, t)[transport].max()), max(0.0, float(self.below(cols, t)[transport].max()))

    def advance(self, stiffness: np.ndarray | None = None, pose_offset: np.ndarray | None = None) -> dict:
        """Send ``stiffness`` (3,) [N/m] and ``pose_offset`` (3,) [m] (stream controllers; None: not
        sent), step one control period (applying the push at its tick), and return the period's
        telemetry columns (server history, one row per tick)."""
        arm, sim, clock = self.scene.arm, self.scene.sim, self.scene.clock
        if self.stream is not None and (stiffness is not None or pose_offset is not None):
            k = None if stiffness is None else stiffness6(stiffness)
            self.stream.send(stiffness=k, pose_offset=pose_offset)
            if pose_offset is not None:
                self.sent_offset = np.asarray(pose_offset, float)
        n = self.ticks_per_step
        if self.tick <= self.push_tick < self.tick + n:
            k1 = self.push_tick - self.tick
            if k1:
                clock.step(k1)
            sim.apply_wrench([*self.ep.push, 0.0, 0.0, 0.0], "ee", duration=self.scene.cfg.push_s)
            clock.step(n - k1)
        else:
            clock.step(n)
        self.tick += n
        seq = arm.state.seq
        cols = arm.history(since_seq=self.last_seq + 1, until_seq=seq)
        self.last_seq = seq
        self.done = arm.is_skill_done(self.skill)  # under the held clock: as the stepped state shows it
        return cols

    def finish(self) -> dict:
        """Run to the skill's end (if it still runs) and measure the episode; see :func:`measure`."""
        arm = self.scene.arm
        while not self.done:
            self.advance(*(() if self.schedule is None else self.schedule(self)))
        if self.stream is not None:
            self.stream.close(stop=False)
            if self.stream in getattr(self.scene.clock, "streams", []):
                self.scene.clock.streams.remove(self.stream)
        result = arm.wait_for_skill(10.0, self.skill)
        arm.wait_for_state(result.end_seq + 5)
        cols = arm.history(since_seq=result.start_seq, until_seq=result.end_seq - 1)
        return measure(cols, self, result.reason)


def seated_now(sim: Sim) -> tuple[bool, float, float]:
    """(seated, missing depth [m], lateral error [m]) from the simulator's body poses."""
    depth, lateral = P.insertion(sim)
    return P.seated(depth, lateral), depth, lateral


def contact_force(cols: dict) -> np.ndarray:
    """|f| (N,) [N] of the tick's estimated external wrench."""
    return np.linalg.norm(cols["O_F_ext_hat_K"][:, :3], axis=1)


def measure(cols: dict, run: Run, ended: str) -> dict:
    """An episode's figures from the server's telemetry of ``run``'s skill and the simulator's body
    poses; ``ended``: the skill's termination reason. Success: seated, inside the corridor, not
    stopped by the walls."""
    scene, ep = run.scene, run.ep
    cfg = scene.cfg
    seated, depth, lateral = seated_now(scene.sim)
    t = (cols["seq"] - cols["seq"][0]) * scene.arm.info.tick_s
    force = contact_force(cols)
    transport = t < cfg.transport_s
    contact = (force > CONTACT_N) & ~transport
    p = cols["O_T_EE"][:, 12:15]
    seat = scene.true_goal()[:3, 3]
    at = (np.abs(p[:, 2] - seat[2]) <= P.SEATED_DEPTH_M) & (np.linalg.norm(p[:, :2] - seat[:2], axis=1) < P.LATERAL_M)
    first = int(np.argmax(at)) if at.any() else None
    dev, below = run.transport_peaks(cols, t)
    wall = ended == "virtual_wall"
    ok = seated and dev <= cfg.corridor_m and not wall
    return {"seed": ep.seed, "success": bool(ok), "seated": bool(seated), "in_corridor": dev <= cfg.corridor_m,
            "wall": wall, "ended": ended, "depth_mm": depth * 1e3, "lateral_mm": lateral * 1e3,
            "peak_force_n": float(force[~transport].max()) if (~transport).any() else 0.0,
            "mean_force_n": float(force[contact].mean()) if contact.any() else 0.0,
            "deviation_m": dev, "below_path_m": below,
            "insertion_time_s": float(t[first]) if first is not None else float("nan"),
            "guard_clips": int(cols["safety.stiffness_rate"][-1] - run.clips0),
            "tick_p99_us": float(np.percentile(cols["compute_ns"], 99) / 1e3),
            "model_p99_us": float(np.percentile(cols["model_ns"], 99) / 1e3),
            "goal_error": ep.goal_error.tolist(), "push_n": float(ep.push[0])}


def trace(cols: dict, run: Run, every: int = 10) -> dict:
    """A 100 Hz excerpt for the stiffness-profile plot: time, force, stiffness (3), depth to the seat
    (the TCP's and its target's) and the deviation across the corridor."""
    scene = run.scene
    t = (cols["seq"] - cols["seq"][0]) * scene.arm.info.tick_s
    return {"t": t[::every], "force": contact_force(cols)[::every], "K": cols["K"][::every][:, [0, 7, 14]],
            "depth": cols["O_T_EE"][::every, 14] - scene.true_goal()[2, 3],
            "target_depth": cols["O_T_EE_d"][::every, 14] - scene.true_goal()[2, 3],
            "deviation": run.deviation(cols, t)[::every]}


def run_episode(scene: Scene, seed: int, controller: tuple, keep_trace: bool = False) -> dict:
    """One whole episode of a server-side controller (constant or model) or a hand schedule; its figures."""
    run = Run(scene, scene.episode(seed), controller)
    m = run.finish()
    if keep_trace:
        arm = scene.arm
        r = arm.skill_result(run.skill)
        m["trace"] = trace(arm.history(since_seq=r.start_seq, until_seq=r.end_seq - 1), run)
    return m


def config_dict(cfg: TaskConfig) -> dict:
    return asdict(cfg)
