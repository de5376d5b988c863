"""``Arm``: the researcher's handle on one robot served by ``vilc-server``.

>>> from vilc.client import Arm
>>> with Arm("panda", connect="tcp/127.0.0.1:7447") as arm:
...     arm.goto_joints([0, -0.6, 0, -2.2, 0, 1.6, 0.8], duration=3.0)
...     arm.goto_pose_delta([0, 0, -0.05], duration=2.0, stiffness=[800] * 3 + [30] * 3)

Every call is a skill submitted to the server (trajectory generator + feedback controller +
termination handler); with ``block=True`` it waits for the skill's end and returns its
:class:`~vilc.client.state.SkillResult`, raising :class:`~vilc.client.errors.SkillFailed` when the
server reports a failure. The same script drives the simulator and a real arm.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from vilc.client import poses
from vilc.client import requests as rq
from vilc.client.errors import SkillFailed, Timeout
from vilc.client.gripper import ArmGripper
from vilc.client.link import CONNECT_TIMEOUT_S, DEFAULT_ENDPOINT, QUERY_TIMEOUT_S, STATE_SILENCE_S, ArmLink, open_arms
from vilc.client.requests import DEFAULT_CARTESIAN_STIFFNESS, THESIS_STIFFNESS
from vilc.client.state import SkillResult
from vilc.client.stream import ImpedanceStream, JointStreamHandle, TorqueStream
from vilc.client.terminations import Termination, VirtualWalls
from vilc.protocol import skill_pb2

log = logging.getLogger("vilc.client")

__all__ = ["Arm", "ArmGripper", "open_arms", "DEFAULT_ENDPOINT", "QUERY_TIMEOUT_S", "STATE_SILENCE_S",
           "CONNECT_TIMEOUT_S", "DEFAULT_CARTESIAN_STIFFNESS", "THESIS_STIFFNESS"]


class Arm(ArmLink):
    """A connection to one robot's server. Thread-safe for reading state; issue skills from one thread.

    ``timeout`` [s]: how long to wait for the server's first state. When nothing at all answers at
    ``connect`` (no server, no router), the Arm gives up after ``min(timeout, 2 s)`` instead; pass
    ``wait=True`` to wait the whole ``timeout`` for a server that is still starting.

    ``tls``: this workstation's certificate folder (``vilc certs``; default ``$VILC_TLS_DIR``) for a
    server on another machine (``connect="tls/10.0.0.1:7447"``); ``insecure``: reach one without TLS.

    The first command (a skill, a stream, a simulator or robot operation) takes the robot's commander
    lease: while this process holds it, other clients are refused (:class:`~vilc.client.errors.NotInControl`,
    naming this one). It is given back on :meth:`close` and at exit; :meth:`take_control` takes it
    explicitly (``force=True`` from another holder, whose running skill then ends). Reads (state,
    history, recording) never need it.
    """

    @property
    def gripper(self) -> ArmGripper:
        """The robot's gripper (the Franka Hand on a real arm)."""
        return ArmGripper(self)

    # ------------------------------------------------------------------ motions (requests: vilc.client.requests)
    def goto_joints(self, q: npt.ArrayLike, duration: float = 3.0, *, block: bool = True,
                    stiffness: npt.ArrayLike | None = None, damping: npt.ArrayLike | None = None,
                    termination: Termination | None = None, timeout: float | None = None,
                    name: str = "goto_joints") -> SkillResult | int:
        """Min-jerk move to joints ``q`` [rad] (7,) in ``duration`` [s], joint impedance with Coriolis
        compensation. Ends when the joints are within 5e-4 rad of ``q`` (or 2 s after the trajectory)."""
        req = rq.goto_joints(q, duration, stiffness=stiffness, damping=damping, termination=termination, name=name)
        return self._run(req, block, timeout if timeout is not None else duration + 10.0)

    def goto_pose(self, pose: poses.PoseLike, duration: float = 3.0, *, block: bool = True,
                  stiffness: npt.ArrayLike = DEFAULT_CARTESIAN_STIFFNESS, damping: npt.ArrayLike | None = None,
                  damping_ratio: float | None = 1.0, linear: bool = False, inertia_shaping: bool = False,
                  inertia: npt.ArrayLike | None = None, geometric_stiffness: bool = False,
                  nullspace: dict | None = None, termination: Termination | None = None,
                  walls: VirtualWalls | None = None, timeout: float | None = None,
                  name: str = "goto_pose") -> SkillResult | int:
        """Move the end effector to ``pose`` (4x4, or (position, quaternion w-x-y-z)) in ``duration`` [s]
        under Cartesian impedance. ``stiffness``: 6 values [N/m x3, Nm/rad x3] or a 6x6 SPD matrix;
        damping: explicit, else ``damping_ratio`` zeta (d = 2 zeta sqrt(k lambda)), else None → the thesis's
        d = 2 sqrt(k). Ends at the goal (1 mm, 0.01 rad) or 2 s after the trajectory."""
        gains = rq.CartesianGains(stiffness, damping, damping_ratio, inertia_shaping, inertia, geometric_stiffness,
                                  nullspace)
        req = rq.goto_pose(pose, duration, gains=gains, linear=linear, termination=termination, walls=walls, name=name)
        return self._run(req, block, timeout if timeout is not None else duration + 10.0)

    def goto_pose_delta(self, translation: npt.ArrayLike = (0.0, 0.0, 0.0), rotation: npt.ArrayLike | None = None,
                        duration: float = 3.0, *, frame: str = "base", block: bool = True,
                        stiffness: npt.ArrayLike = DEFAULT_CARTESIAN_STIFFNESS, damping: npt.ArrayLike | None = None,
                        damping_ratio: float | None = 1.0, linear: bool = False, nullspace: dict | None = None,
                        termination: Termination | None = None, walls: VirtualWalls | None = None,
                        timeout: float | None = None, name: str = "goto_pose_delta") -> SkillResult | int:
        """Move by ``translation`` [m] and ``rotation`` (quaternion, rotation vector or matrix) from the
        pose the skill starts at, expressed in the ``"base"`` frame or the ``"ee"`` frame."""
        gains = rq.CartesianGains(stiffness, damping, damping_ratio, nullspace=nullspace)
        req = rq.goto_pose_delta(translation, rotation, duration, frame=frame, gains=gains, linear=linear,
                                 termination=termination, walls=walls, name=name)
        return self._run(req, block, timeout if timeout is not None else duration + 10.0)

    def execute_pose_trajectory(self, trajectory: Sequence[poses.PoseLike] | np.ndarray, rate_hz: float, *,
                                stiffness: npt.ArrayLike | Callable = THESIS_STIFFNESS,
                                stiffness_profile: npt.ArrayLike | None = None, profile_rate_hz: float = 100.0,
                                damping: npt.ArrayLike | None = None, damping_ratio: float | None = None,
                                goal_offset: npt.ArrayLike = (0.0, 0.0, 0.0), extend_s: float | None = None,
                                velocity_feedforward: bool = False, termination: Termination | None = None,
                                walls: VirtualWalls | None = None, block: bool = True, timeout: float | None = None,
                                variable: bool = False, learned_model=None, stability_guard: bool = True,
                                name: str = "pose_playback") -> SkillResult | int:
        """Play back recorded poses at ``rate_hz`` under Cartesian impedance (the thesis's execution phase).

        ``trajectory``: (N, 4, 4) poses or a sequence of poses; ``goal_offset`` [m] is reached ``extend_s``
        after the last sample (default 2 s when an offset is given) — the thesis presses the brick home
        with a goal 3 cm below. ``stiffness_profile``: optional (N, 3) translational stiffness per sample.
        ``stiffness`` may also be a callable ``f(t, state) -> (k_x, k_y, k_z)`` [N/m] of the playback time
        [s] and the :class:`ArmState`: it is evaluated at ``profile_rate_hz`` and streamed into the skill
        (in step with a held lockstep clock, else on the wall clock); rotational stiffness is then 30.
        ``variable``: also take stiffness streamed during the playback by someone else.
        ``learned_model``: an exported ``ImpedanceModel`` (vilc.client.learning.export.to_proto) that the
        server evaluates every tick for the translational stiffness (in-loop VILC); ``stability_guard``
        keeps Theorem 1's guard on it. Damping defaults to the thesis's d = 2 sqrt(k).
        :func:`vilc.client.requests.pose_playback` builds the same request from typed options."""
        profile = stiffness if callable(stiffness) else None
        k: npt.ArrayLike = THESIS_STIFFNESS
        if profile is not None:  # its first value starts the skill; the rest are streamed
            k0 = np.asarray(profile(0.0, self.state), dtype=float).ravel()
            if k0.shape != (3,):
                raise ValueError(f"the stiffness profile must return 3 values (k_x, k_y, k_z), got shape {k0.shape}")
            k, variable, block = [*k0, *THESIS_STIFFNESS[3:]], True, False
        elif not callable(stiffness):
            k = stiffness
        gains = rq.CartesianGains(k, damping, damping_ratio, variable=variable)
        if profile is not None:  # as before: a streamed profile replaces a per-sample one and a model
            stiffness_profile = learned_model = None
        req = rq.pose_playback(trajectory, rate_hz, gains=gains, goal=rq.PlaybackGoal(goal_offset, extend_s),
                               stiffness_profile=stiffness_profile, velocity_feedforward=velocity_feedforward,
                               learned_model=learned_model, stability_guard=stability_guard, termination=termination,
                               walls=walls, name=name)
        if profile is not None:
            return self._execute_with_profile(req, profile, profile_rate_hz, timeout)
        return self._run(req, block, timeout if timeout is not None else rq.playback_duration(req) + 10.0)

    def _followed(self, stream):
        """Under a held lockstep clock, every step waits for this stream's newest message (so what the
        ticks see does not depend on when a message happened to arrive)."""
        self.clock.follow(stream)
        return stream

    def _execute_with_profile(self, request: skill_pb2.SkillRequest, profile: Callable, profile_rate_hz: float,
                              timeout: float | None) -> SkillResult:
        """Run a variable-impedance playback, streaming ``profile(t, state)`` [N/m] at ``profile_rate_hz``."""
        rot = THESIS_STIFFNESS[3:]
        skill_id = self.submit(request)
        stream = self._followed(ImpedanceStream(self, skill_id))
        ticks = max(1, int(round(1.0 / (profile_rate_hz * self.info.tick_s))))
        period = 1.0 / profile_rate_hz
        since = self._since()
        t_start = None
        try:
            while not self.is_skill_done(skill_id):
                state = self.state
                if state.skill_id == skill_id:
                    t_start = state.time if t_start is None else t_start
                    k = np.asarray(profile(state.time - t_start, state), dtype=float).ravel()
                    stream.send(stiffness=[*k, *rot])
                elif t_start is not None:  # it ran and the newest state shows it over: its status is on its way
                    break
                self.clock.advance(period, ticks)
                if timeout is not None and self._elapsed(since) > timeout:
                    raise Timeout(f"playback with a stiffness profile still running after {timeout:g} s")
        finally:
            self.clock.unfollow(stream)
        result = self.wait_for_skill(10.0, skill_id)
        if result.state == "failed":
            raise SkillFailed(result)
        return result

    def run_guide_mode(self, duration: float, *, block: bool = True, damping: npt.ArrayLike | None = None,
                       termination: Termination | None = None, timeout: float | None = None,
                       name: str = "guide_mode") -> SkillResult | int:
        """Gravity compensation only for ``duration`` [s]: the arm can be moved by hand (kinaesthetic
        teaching). ``timeout`` [s]: how long a blocking call waits (wall time, or robot time under a held
        lockstep clock), by default the duration + 10 s."""
        return self._run(rq.guide_mode(duration, damping=damping, termination=termination, name=name), block,
                         timeout if timeout is not None else duration + 10.0)

    def hold(self, *, block: bool = False, termination: Termination | None = None, name: str = "hold",
             stiffness: npt.ArrayLike | None = None) -> SkillResult | int:
        """Hold the current joints with joint impedance (until another skill or the termination)."""
        return self._run(rq.hold(stiffness=stiffness, termination=termination, name=name), block, None)

    # ------------------------------------------------------------------ streams
    def start_impedance_stream(self, *, stiffness: npt.ArrayLike = DEFAULT_CARTESIAN_STIFFNESS,
                               damping: npt.ArrayLike | None = None, damping_ratio: float | None = 1.0,
                               timeout_s: float = 0.1, velocity_feedforward: bool = False,
                               inertia_shaping: bool = False, inertia: npt.ArrayLike | None = None,
                               nullspace: dict | None = None, termination: Termination | None = None,
                               walls: VirtualWalls | None = None, name: str = "impedance_stream") -> ImpedanceStream:
        """Start a pose stream under variable Cartesian impedance; returns the stream to ``send`` targets to.

        The newest target wins; stiffness and damping may be streamed too. When nothing arrives for
        ``timeout_s`` the skill ends and the arm holds where it is. Use as a context manager."""
        gains = rq.CartesianGains(stiffness, damping, damping_ratio, inertia_shaping, inertia, nullspace=nullspace,
                                  variable=True)
        req = rq.impedance_stream(gains=gains, timeout_s=timeout_s, velocity_feedforward=velocity_feedforward,
                                  termination=termination, walls=walls, name=name)
        return self._followed(ImpedanceStream(self, self.submit(req)))

    def start_joint_stream(self, *, stiffness: npt.ArrayLike | None = None, timeout_s: float = 0.1,
                           velocity_feedforward: bool = False, name: str = "joint_stream") -> JointStreamHandle:
        """Start a joint-position stream under joint impedance; ``send(q=...)`` targets to it."""
        req = rq.joint_stream(stiffness=stiffness, timeout_s=timeout_s, velocity_feedforward=velocity_feedforward,
                              name=name)
        return self._followed(JointStreamHandle(self, self.submit(req)))

    def start_torque_stream(self, *, tau: npt.ArrayLike | None = None, timeout_s: float = 0.1,
                            name: str = "torque_stream") -> TorqueStream:
        """Joint torques passed through (gravity excluded; clamped and rate-limited by the server's
        safety layer); ``send(tau=...)`` them. The arm holds where it is when the stream stops."""
        return self._followed(TorqueStream(self, self.submit(rq.torque_stream(tau=tau, timeout_s=timeout_s, name=name))))

    def __enter__(self) -> "Arm":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

