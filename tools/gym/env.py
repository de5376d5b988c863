"""``vilc/DuploInsert-v0``: the Duplo insertion with uncertainty (:mod:`vilc.gym.task`) as a Gymnasium
environment over the ordinary client.

* **Server.** It starts a lockstep simulator (``vilc-server --scene duplo``) or connects to one
  (``connect=``), and holds its clock: each ``step`` advances exactly ``1000 / rate_hz`` ticks.
* **Action** (after VICES, Martín-Martín et al. 2019): the translational stiffness, as a residual on
  the imitation model, ``K = K_imitation(x) * exp(log_range * a[:3])``, and, on the axes where
  ``offset_m`` is not zero, a pose offset ``offset_m * a[3:]`` [m] on the playback's desired position
  (at most ``offset_max`` where that is given: 0 on z makes it an offset that can only press down);
  ``a`` in [-1, 1]^(3 + offset axes), at ``rate_hz`` (20–100 Hz), streamed into a running
  pose-playback skill — the server's safety layer and Theorem 1's guard act on it as on any stream.
  With a vertical offset the offset is the policy's press, and the playback ends at the seat rather
  than §5.1's 3 cm below it (:func:`vilc.gym.task.playback_goal_offset`).
* **Observation**: the thesis's 18 features (:func:`vilc.protocol.geometry.impedance_features`) and the
  phase (the skill's time over its duration), float32 (19,).
* **Reward**, from the server's telemetry of the step's ticks and the simulator's body poses: minus
  the episode's peak deviation across the corridor during the transport, minus how far it took the
  brick below the planned path then (beyond a tolerance), minus its peak contact force after it above
  what seating takes (each step pays for how much it raised the running peaks, see
  :class:`RewardWeights`), plus ``seated_bonus`` when the brick ends seated and ``success_bonus`` when
  the episode ends in success (seated, inside the corridor), minus the depth still missing at the end,
  minus ``wall_penalty`` when the walls ended it.
* ``reset(seed=s)`` repeats an episode bit for bit (the same start, goal error, push and sensor noise).

Against a server whose backend is not the simulator (a libfranka arm) there is no reset and no
lockstep: the episode starts where the arm is (``reset`` moves it back to where it began, under
impedance), runs on the wall clock, has no push and no success test, and its reward is the force and
deviation terms only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple

import gymnasium as gym
import numpy as np
from vilc.client import Arm, Sim
from vilc.client.learning.dataset import R_REF
from vilc.client.stream import ImpedanceStream
from vilc.gym import models
from vilc.gym import task as T
from vilc.gym.models import LOG_RANGE
from vilc.protocol import geometry, model_pb2
from vilc.protocol.limits import MAX_POSE_OFFSET_M


class Peaks(NamedTuple):
    """An episode's running peaks, what the reward charges: the deviation across the corridor during
    the transport [m], the contact force after it [N], and how far the TCP went below the planned path
    during the transport [m]."""

    deviation_m: float = 0.0
    force_n: float = 0.0
    below_m: float = 0.0

    def raised(self, other: Peaks) -> Peaks:
        return Peaks(*(max(a, b) for a, b in zip(self, other)))


@dataclass(frozen=True)
class RewardWeights:
    """The reward's terms, charged on the figures the evaluation reports: the episode's peak deviation
    across the corridor during the transport and its peak contact force after it. Each step pays for
    how much it raised those running peaks, so an episode's step costs sum to ``cost(peaks)`` — dense,
    yet exactly the episode's figures (a cost per step on each step's force had made a long moderate
    press dearer than a short hard one, and the policy learned not to press at all). Seating takes
    about 16-18 N here (the press fit slides at ~18 N, slowly): force up to ``force_free_n`` is free.
    ``depth_mm`` turns the seating into a gradient: the depth missing at the end costs per mm (at most
    5 mm, a jam), so an almost-seated brick is worth more than one on the stud tops. Seating earns
    ``seated_bonus`` even outside the corridor: with the whole bonus tied to the success (which needs
    the corridor too), a policy that had not yet learned to hold the corridor saw pressing only as a
    cost and learned to press at 8 N (measured, 16 000 steps). Below about 12 N the fit does not start
    at all and the missing depth stops changing: a cliff with no gradient back, which 2 N per N above
    17 N drove the policy over (24 576 steps: 11 N, nothing seated), hence 1 N per N above 18 N then.
    With a pose offset in the action the press is cheap to find (40 960 steps: 94 % seated at 23.7 N
    with 1 per N), and 2 per N above 18 N asks for the gentler press the offset makes possible.
    ``below_m``: the transport lowered below the planned path costs beyond ``below_free_m`` (one seed's
    policy pressed its offset from the transport's start, 25-50 mm below the path, and the bricks that
    started low caught the base's edge 28.5 mm short: a cost only once the brick hit something)."""

    deviation_m: float = 0.0005  # each 0.5 mm of the peak deviation costs 1
    force_free_n: float = 18.0  # the peak force seating takes is not penalised ...
    force_n: float = 1.0  # ... each N of peak above it costs `force`
    force: float = 2.0
    seated_bonus: float = 20.0
    success_bonus: float = 20.0  # on top: seated and inside the corridor
    depth_mm: float = 10.0  # per mm of depth missing at the end (at most 5 mm counted)
    wall_penalty: float = 10.0
    below_free_m: float = 0.01  # [m] the transport may run this far below the planned path for free ...
    below_m: float = 0.0005  # ... each 0.5 mm beyond costs 1

    def cost(self, p: Peaks) -> float:
        """The cost of an episode's peaks."""
        return (p.deviation_m / self.deviation_m + self.force * max(0.0, p.force_n - self.force_free_n) / self.force_n
                + max(0.0, p.below_m - self.below_free_m) / self.below_m)

    def terminal(self, m: dict) -> float:
        """The end-of-episode term from the episode's figures (:func:`vilc.gym.task.measure`)."""
        missing = min(max(m["depth_mm"], 0.0), 5.0)
        return (self.seated_bonus * m["seated"] + self.success_bonus * m["success"] - self.depth_mm * missing
                - self.wall_penalty * m["wall"])


def step_reward(cols: dict, run: T.Run, t0: float, w: RewardWeights,
                peaks: Peaks = Peaks()) -> tuple[float, Peaks]:
    """(reward, the step's own peaks) of one step of ``run``, from its telemetry (server history
    columns); ``t0``: the skill time of its first row [s]; ``peaks``: the episode's peaks before this
    step. Deviation and drop (from the planned path) count during the transport, force after; the step
    pays for how much it raised the peaks."""
    if cols["seq"].size == 0:
        return 0.0, Peaks()
    t = t0 + (cols["seq"] - cols["seq"][0]) * run.scene.arm.info.tick_s
    after = t >= run.scene.cfg.transport_s
    force = float(T.contact_force(cols)[after].max()) if after.any() else 0.0
    dev, below = run.transport_peaks(cols, t)
    step = Peaks(dev, force, below)
    return w.cost(peaks) - w.cost(peaks.raised(step)), step


class DuploInsertEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, connect: str | None = None, *, task: T.TaskConfig = T.TaskConfig(), rate_hz: float = 20.0,
                 imitation: model_pb2.ImpedanceModel | None = None, log_range: float = LOG_RANGE,
                 weights: RewardWeights = RewardWeights(), server_log: str | None = None,
                 episode_seconds: float | None = None, robot: str = "panda", tls: str | None = None,
                 offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 offset_max: tuple[float, float, float] | None = None) -> None:
        lo, hi = T.POLICY_RATE_HZ
        if not lo <= rate_hz <= hi:
            raise ValueError(f"rate_hz {rate_hz}: the policy runs at {lo:g}..{hi:g} Hz")
        self.offset_m = np.asarray(offset_m, float)
        if self.offset_m.shape != (3,) or not np.all((self.offset_m >= 0) & (self.offset_m <= MAX_POSE_OFFSET_M)):
            raise ValueError(f"offset_m {offset_m}: three ranges [m] in [0, {MAX_POSE_OFFSET_M}] (0: no offset on that axis)")
        self.offset_axes = np.flatnonzero(self.offset_m > 0)
        self.offset_max = None if offset_max is None else np.asarray(offset_max, float)
        if self.offset_max is not None and (self.offset_max.shape != (3,) or not self.offset_axes.size or not np.all(
                (self.offset_max >= -self.offset_m) & (self.offset_max <= MAX_POSE_OFFSET_M))):
            raise ValueError(f"offset_max {offset_max}: three upper bounds [m] on the pose offset (so offset_m must "
                             f"set one), each in [-offset_m, {MAX_POSE_OFFSET_M}]")
        self.task_cfg, self.rate_hz, self.log_range, self.weights = task, rate_hz, log_range, weights
        self.imitation = imitation if imitation is not None else models.constant_model()
        self.episode_seconds = episode_seconds  # a real arm: how long one episode streams
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (19,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3 + self.offset_axes.size,), np.float32)
        self._server = None
        if connect is None:
            from vilc.tools.embedded import EmbeddedServer

            self._server = EmbeddedServer(scene="duplo", log_path=server_log, extra=["--set", "step_lease_s=3600"])
            connect = self._server.endpoint
        # a server on another host is reached through its router with the lab's certificates (tls=)
        self.arm = Arm(robot, connect, tls=tls)
        self.simulated = self.arm.info.backend == "mujoco"
        self.sim = Sim(robot, connect, tls=tls) if self.simulated else None
        self._lockstep = None
        if self.simulated:
            self._lockstep = self.sim.lockstep(self.arm, chunk=25)
            clock = self._lockstep.__enter__()
            self.scene = T.Scene(self.arm, self.sim, clock, task)
        else:
            self.scene = None
            self.home = self.arm.get_pose()
        self.run: T.Run | None = None
        self._real: ImpedanceStream | None = None
        self.episode: T.Episode | None = None
        self._k = np.full(3, models.THESIS_K)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._end_run()
        ep_seed = seed if seed is not None else int(self.np_random.integers(1 << 31))
        if self.simulated:
            self.episode = self.scene.episode(ep_seed)
            # a vertical offset in the action is the policy's press: the playback then ends at the seat
            self.run = T.Run(self.scene, self.episode, ("stream", models.THESIS_K), rate_hz=self.rate_hz,
                             goal_offset=T.playback_goal_offset(bool(self.offset_m[2] > 0)))
        else:
            self._reset_real()
        self._return = 0.0
        self._peaks = Peaks()  # the episode's running peaks: what the reward charges
        obs = self._obs()
        self._k = self._stiffness(obs, np.zeros(3))
        return obs, {"episode_seed": ep_seed}

    def step(self, action):
        a = np.clip(np.asarray(action, float).reshape(self.action_space.shape), -1.0, 1.0)
        obs = self._obs()
        k = self._stiffness(obs, a[:3])
        self._k = k
        offset = models.action_offset(self.offset_m, a, self.offset_max) if self.offset_axes.size else None
        if self.simulated:
            t0 = max(0.0, (self.run.tick - 1) * self.arm.info.tick_s)
            cols = self.run.advance(k, offset)
            r, p = step_reward(cols, self.run, t0, self.weights, self._peaks)
            self._peaks = self._peaks.raised(p)
            terminated = self.run.done
            info = {"deviation_m": p.deviation_m, "peak_force_n": p.force_n, "below_path_m": p.below_m,
                    "stiffness": k.copy(), "pose_offset": offset}
            if terminated:
                m = self.run.finish()
                info["metrics"] = m
                r += self.weights.terminal(m)
                self.run = None
        else:
            r, terminated, info = self._step_real(k, offset)
        self._return += r
        return self._obs() if not terminated else obs, float(r), bool(terminated), False, info

    def close(self) -> None:
        self._end_run()
        if self._lockstep is not None:
            try:
                self._lockstep.__exit__(None, None, None)
            except Exception:  # the server may be gone already; closing must not raise
                pass
            self._lockstep = None
        if self.sim is not None:
            self.sim.close()
        self.arm.close()
        if self._server is not None:
            self._server.stop()
            self._server = None

    # ------------------------------------------------------------------ helpers
    def _stiffness(self, obs: np.ndarray, a: np.ndarray) -> np.ndarray:
        k = models.imitation_stiffness(self.imitation, obs[:18].astype(float))
        return k * np.exp(self.log_range * a)

    def _phase(self) -> float:
        if self.simulated and self.run is not None:
            t = max(0.0, (self.run.tick - 1) * self.arm.info.tick_s)
            return min(t / self.task_cfg.duration_s, 1.0)
        if self._real is not None:
            return min((time.monotonic() - self._t_real) / self._real_s, 1.0)
        return 1.0

    def _obs(self) -> np.ndarray:
        s = self.arm.state
        f = geometry.impedance_features(s.O_T_EE, s.O_dP_EE, s.O_F_ext_hat_K, R_REF)
        return np.append(f, self._phase()).astype(np.float32)

    def _end_run(self) -> None:
        if self.run is not None:
            self.run.finish()
            self.run = None
        if self._real is not None:
            self._real.close()
            self._real = None

    # ------------------------------------------------------------------ a real arm (libfranka server)
    def _reset_real(self) -> None:
        """Back to where the first episode began under impedance, then a stream that holds that pose."""
        self.arm.goto_pose(self.home, 3.0, stiffness=T.START_STIFFNESS)
        self._real_s = self.episode_seconds or self.task_cfg.duration_s
        self._real = self.arm.start_impedance_stream(stiffness=T.stiffness6(models.THESIS_K), timeout_s=0.5)
        self._real.send(self.home, stiffness=T.stiffness6(models.THESIS_K))
        self._t_real = time.monotonic()
        self._next = self._t_real
        self._seq = self.arm.state.seq

    def _step_real(self, k: np.ndarray, offset: np.ndarray | None):
        self._real.send(self.home, stiffness=T.stiffness6(k), pose_offset=offset)
        self._next += 1.0 / self.rate_hz
        time.sleep(max(0.0, self._next - time.monotonic()))
        seq = self.arm.state.seq
        cols = self.arm.history(since_seq=self._seq + 1, until_seq=seq)
        self._seq = seq
        if cols["seq"].size:
            dev = float(np.linalg.norm(cols["O_T_EE"][:, 12:15] - cols["O_T_EE_d"][:, 12:15], axis=1).max())
            force = float(T.contact_force(cols).max())
        else:
            dev = force = 0.0
        peaks = self._peaks.raised(Peaks(dev, force))
        r = self.weights.cost(self._peaks) - self.weights.cost(peaks)
        self._peaks = peaks
        done = time.monotonic() - self._t_real >= self._real_s or self.arm.is_skill_done(self._real.skill_id)
        if done:
            self._real.close()
            self._real = None
        return r, done, {"deviation_m": dev, "peak_force_n": force, "stiffness": k.copy(), "pose_offset": offset}


def make_vector(n: int, **kw) -> gym.vector.AsyncVectorEnv:
    """N environments, each with its own simulator server, in N processes."""
    # spawned, not forked: a fork would copy this process's Zenoh sessions and their threads
    return gym.vector.AsyncVectorEnv([lambda: DuploInsertEnv(**kw) for _ in range(n)], context="spawn")
