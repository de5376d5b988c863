"""The simulated Panda: MuJoCo behind the libfranka-shaped backend contract.

Each tick runs ``tick_s / timestep`` physics sub-steps under the held torque (zero-order hold). The
arm's bodies are gravity-compensated by the simulator itself, so commanded torques exclude gravity
as on the real robot. Measurements mirror the Panda's: joint positions and velocities, link-side
joint torques ``tau_J`` (the motor torque including gravity compensation, with Gaussian sensor
noise), and the external torque / wrench *estimated* from them by a momentum observer with the
nominal model (:mod:`.observer`) — there is no wrist force sensor, and with
``inertia_mismatch > 0`` the estimate carries the model error a real arm has.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from vilc.server import kernels
from vilc.server.backends import scene as scene_mod
from vilc.server.backends.base import Gripper, GripperReply, RobotState, SimulatorBackend
from vilc.server.backends.observer import MomentumObserver
from vilc.server.backends.render_worker import RenderError, RenderWorker
from vilc.server.config import ServerConfig
from vilc.server.description import RobotDescription
from vilc.server.errors import ConfigError, Refusal
from vilc.server.model import RobotModel

#: ticks of sensor noise drawn at once (the same numbers, in the same order, as one draw per tick)
NOISE_BLOCK = 256


@dataclass
class _Wrench:
    """An external wrench applied by the simulator (a person, the virtual operator, a test)."""

    force: np.ndarray
    torque: np.ndarray
    body: int
    point_local: np.ndarray  # application point in the body frame [m]
    until: float  # the tick count at which it stops (inf: until cleared)


class MujocoBackend(SimulatorBackend):
    name = "mujoco"
    paces_itself = False
    simulated = True

    def __init__(self, description: RobotDescription, config: ServerConfig,
                 add_objects: Callable[[mujoco.MjSpec], object] | None = None) -> None:
        super().__init__(description, config.tick_s)
        cfg = config.mujoco
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed)
        spec, self.names = scene_mod.build(description, cfg.timestep, cfg.gripper_width)
        self.objects = add_objects(spec) if add_objects is not None else None
        self.mismatch = scene_mod.apply_inertia_mismatch(spec, cfg.inertia_mismatch, np.random.default_rng(cfg.seed + 1))
        self.spec = spec
        self.m = spec.compile()
        self.d = mujoco.MjData(self.m)
        # the scene may set its own physics step (the Duplo scene's is the tick)
        self.substeps = int(round(config.tick_s / self.m.opt.timestep))
        if self.substeps < 1 or abs(self.substeps * self.m.opt.timestep - config.tick_s) > 1e-12:
            raise ConfigError(f"mujoco.timestep: the scene's physics step {self.m.opt.timestep} s must divide "
                              f"tick_s {config.tick_s} s")
        m = self.m
        joints = [m.joint(n) for n in description.arm_joints]
        self.qadr = np.array([j.qposadr[0] for j in joints])
        self.vadr = np.array([j.dofadr[0] for j in joints])
        self.act = np.array([m.actuator(f"tau_{n}").id for n in description.arm_joints])
        self.grip_act = m.actuator(self.names.gripper_actuator).id
        self.finger_qadr = [m.joint(n).qposadr[0] for n in description.finger_joints]
        self.finger_vadr = [m.joint(n).dofadr[0] for n in description.finger_joints]
        self.ee_body = m.body(self.names.ee_body).id
        self.home = np.array(cfg.home) if cfg.home else description.home.copy()
        if self.home.shape != (description.dof,):
            raise ConfigError(f"mujoco.home: expected {description.dof} joint values, got {self.home.size}")
        self.observer = MomentumObserver(description, cfg.observer_gain, config.tick_s, cfg.gripper_width)
        # preallocated views of the measured quantities (MjData's arrays never move)
        d = self.d
        self._q_src, self._dq_src = _gather(d.qpos, self.qadr), _gather(d.qvel, self.vadr)
        self._force_src, self._gravcomp_src = _gather(d.actuator_force, self.act), _gather(d.qfrc_gravcomp, self.vadr)
        self._ctrl = _gather(d.ctrl, self.act)
        self._ee_xmat = d.xmat[self.ee_body].reshape(3, 3)
        self._ee_xpos = d.xpos[self.ee_body]
        noise = cfg.noise
        #: per tick, the noisy measurements in the order their noise is drawn, and each one's std
        st = self.state
        noisy = [(a, std) for a, std in ((st.tau_J, noise.tau_J_std), (st.q, noise.q_std), (st.dq, noise.dq_std))
                 if std > 0]
        self._noisy = [a for a, _ in noisy]
        self._noise = np.zeros((NOISE_BLOCK, len(noisy), description.dof))
        self._noise_std = np.array([std for _, std in noisy]).reshape(-1, 1)
        self._noise_next = NOISE_BLOCK  # row of the next tick's noise (NOISE_BLOCK: draw a new block)
        self._fast = kernels.compiled()
        if self._fast:
            from vilc.server.kernels import measurement as kmeas

            self._measure_kernel = kmeas.measure
            order = {id(st.tau_J): kmeas.TAU_J, id(st.q): kmeas.Q, id(st.dq): kmeas.DQ}
            self._noise_which = np.array([order[id(a)] for a in self._noisy], dtype=np.int64)
            self._no_noise = np.zeros((0, description.dof))
        # robot time [s] is the tick count times the tick, not a running sum: a sum's rounding grows with
        # the time, and a push of 0.3 s lasted 301 ticks once the server had run 250 s (300 before)
        self.ticks = 0
        self.wrench: _Wrench | None = None
        self.gripper_target = cfg.gripper_width / 2  # per finger [m], what the servo is commanded now
        self._grip_goal = self.gripper_target  # per finger [m], where the target moves to
        self._grip_speed = 0.1  # [m/s] of the opening
        self._gripper = SimGripper(self)
        self._tau = np.zeros(description.dof)
        self._tau_m = np.zeros(description.dof)
        self._qfrc = np.zeros(m.nv)
        self._renderer: RenderWorker | None = None  # started on the first picture
        self._renderer_lock = threading.Lock()
        self._initial_qpos = self.d.qpos.copy()  # objects' poses as built (keyframe of the scene)

    # ------------------------------------------------------------------ backend contract
    def start(self) -> RobotState:
        self.reset(self.home)
        return self.state

    def make_model(self, finger_width: float = 0.08) -> RobotModel:
        """The server's RobotModel: the momentum observer's own nominal model when the fingers are locked at
        the same width, so that the engine's update at this tick's measured (q, dq) is already computed."""
        if finger_width == self.observer.finger_width:
            return self.observer.model
        return RobotModel(self.description, finger_width)

    def read(self) -> RobotState:
        m, d = self.m, self.d
        self._ctrl[:] = self._tau
        if self.gripper_target != self._grip_goal:  # the hand moves its fingers at the commanded speed
            step = self._grip_speed / 2 * self.tick_s
            delta = self._grip_goal - self.gripper_target
            self.gripper_target = self._grip_goal if abs(delta) <= step else self.gripper_target + np.sign(delta) * step
        d.ctrl[self.grip_act] = self.gripper_target
        if self.wrench is None:
            mujoco.mj_step(m, d, nstep=self.substeps)  # one call for the sub-steps (MuJoCo loops them itself)
        else:
            for _ in range(self.substeps):  # the wrench's application point moves with its body
                self._apply_wrench()
                mujoco.mj_step(m, d)
        self.ticks += 1
        if self.wrench is not None and self.ticks >= self.wrench.until:
            self.wrench = None
            d.qfrc_applied[:] = 0.0
        self._measure()
        return self.state

    def write(self, tau: np.ndarray) -> None:
        self._tau[:] = tau

    @property
    def gripper(self) -> Gripper:
        return self._gripper

    def gripper_command(self, width: float, speed: float, force: float) -> None:
        """Move the fingers to ``width`` [m] (total) at ``speed`` [m/s], pushing with at most ``force`` [N]."""
        self._grip_goal = float(np.clip(width, 0.0, self.description.gripper_max_width)) / 2
        self._grip_speed = float(np.clip(speed, 1e-3, 0.2))
        self.m.actuator_forcerange[self.grip_act] = [-force, force]

    # ------------------------------------------------------------------ measurement
    def _measure(self) -> None:
        d, s = self.d, self.state
        if self._fast:
            if self._noisy:
                if self._noise_next == NOISE_BLOCK:
                    self._draw_noise()
                row = self._noise[self._noise_next]
                self._noise_next += 1
            else:
                row = self._no_noise
            self._measure_kernel(self._q_src, self._dq_src, self._force_src, self._gravcomp_src, row,
                                 self._noise_which, self._ee_xmat, self._ee_xpos, s.q, s.dq, s.tau_J, s.O_T_EE)
            self.observer.update(s.q, s.dq, s.tau_J)
            s.tau_ext_hat[:] = self.observer.tau_ext_hat
            s.O_F_ext_hat_K[:] = self.observer.O_F_ext_hat_K
            s.time = self.time
            s.gripper_width = float(d.qpos[self.finger_qadr[0]] + d.qpos[self.finger_qadr[1]])
            return
        s.q[:] = self._q_src
        s.dq[:] = self._dq_src
        # Link-side joint torque: what the motor delivers, gravity compensation included.
        np.add(self._force_src, self._gravcomp_src, out=s.tau_J)
        if self._noisy:
            if self._noise_next == NOISE_BLOCK:
                self._draw_noise()
            row = self._noise[self._noise_next]
            self._noise_next += 1
            for a, n in zip(self._noisy, row):
                a += n
        self.observer.update(s.q, s.dq, s.tau_J)
        s.tau_ext_hat[:] = self.observer.tau_ext_hat
        s.O_F_ext_hat_K[:] = self.observer.O_F_ext_hat_K
        s.O_T_EE[:3, :3] = self._ee_xmat
        s.O_T_EE[:3, 3] = self._ee_xpos
        s.time = self.time
        s.gripper_width = float(d.qpos[self.finger_qadr[0]] + d.qpos[self.finger_qadr[1]])

    def _draw_noise(self) -> None:
        """The next NOISE_BLOCK ticks of sensor noise, scaled: the generator's numbers in the order one
        draw per quantity per tick would take them, so a seeded episode is the same bit for bit."""
        self.rng.standard_normal(out=self._noise)
        self._noise *= self._noise_std
        self._noise_next = 0

    def _apply_wrench(self) -> None:
        w = self.wrench
        if w is None:
            return
        d = self.d
        point = d.xpos[w.body] + d.xmat[w.body].reshape(3, 3) @ w.point_local
        self._qfrc[:] = 0.0
        mujoco.mj_applyFT(self.m, d, w.force, w.torque, point, w.body, self._qfrc)
        d.qfrc_applied[:] = self._qfrc

    @property
    def time(self) -> float:
        """Robot time [s]: the ticks stepped times the tick."""
        return self.ticks * self.tick_s

    # ------------------------------------------------------------------ simulation operations
    def reset(self, q: np.ndarray | None = None, keep_objects: bool = False, seed: int = 0) -> None:
        """The arm at ``q`` (default: home) at rest, objects back unless kept; ``seed`` > 0 restarts the
        sensor noise from (the server's seed, ``seed``), so that an episode repeats bit for bit."""
        if seed:
            self.rng = np.random.default_rng([self.cfg.seed, seed])
            self._noise_next = NOISE_BLOCK  # the rest of the block came from the old generator
        m, d = self.m, self.d
        objects = d.qpos.copy()
        mujoco.mj_resetData(m, d)
        d.qpos[:] = objects if keep_objects else self._initial_qpos
        d.qpos[self.qadr] = self.home if q is None else q
        for adr in self.finger_qadr:
            d.qpos[adr] = self.gripper_target
        d.qvel[:] = 0.0
        self._tau[:] = 0.0
        self.wrench = None
        mujoco.mj_forward(m, d)
        self.observer.reset()
        self._measure()

    def body_id(self, name: str, field: str = "body") -> int:
        if name in ("ee", ""):
            return int(self.ee_body)
        bid = int(mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_BODY, name))
        if bid < 0:
            bodies = [self.m.body(i).name for i in range(1, self.m.nbody)]
            raise Refusal(field, f"no body {name!r} in the scene; bodies: ee, {', '.join(bodies)}")
        return bid

    def apply_wrench(self, wrench: np.ndarray, frame: str, duration: float) -> None:
        """Exert ``wrench`` (f, m) [N, Nm], base-frame components, at the origin of body ``frame``."""
        body = self.body_id(frame, "apply_wrench.frame")
        until = self.ticks + max(1, round(duration / self.tick_s)) if duration > 0 else np.inf
        self.wrench = _Wrench(np.array(wrench[:3], float), np.array(wrench[3:], float), body, np.zeros(3), until)

    def clear_wrench(self) -> None:
        self.wrench = None
        self.d.qfrc_applied[:] = 0.0

    @property
    def wrench_active(self) -> bool:
        return self.wrench is not None

    def body_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] and quaternion (w, x, y, z) of a body in the base (world) frame."""
        bid = self.body_id(name, "body_pose.body")
        return self.d.xpos[bid].copy(), self.d.xquat[bid].copy()

    def set_body_pose(self, name: str, position: np.ndarray, quat: np.ndarray) -> None:
        bid = self.body_id(name, "set_body_pose.body")
        jnt = self.m.body_jntadr[bid]
        if jnt < 0 or self.m.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
            raise Refusal("set_body_pose.body", f"body {name!r} is not a free object (only free bodies can be moved)")
        adr = self.m.jnt_qposadr[jnt]
        self.d.qpos[adr : adr + 3] = position
        self.d.qpos[adr + 3 : adr + 7] = quat
        self.d.qvel[self.m.jnt_dofadr[jnt] : self.m.jnt_dofadr[jnt] + 6] = 0.0
        mujoco.mj_forward(self.m, self.d)

    def snapshot_for_render(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copy what a picture needs (joint and mocap positions; microseconds), on the loop thread."""
        d = self.d
        return d.qpos.copy(), d.mocap_pos.copy(), d.mocap_quat.copy()

    def render(self, width: int, height: int, camera: str,
               snapshot: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> bytes:
        """A PNG of the scene, drawn by a worker process (see :mod:`.render_worker`: in this process the
        drawing would hold the GIL, and so the loop, for up to 0.6 s). Call it from a worker thread."""
        cams = [self.m.camera(i).name for i in range(self.m.ncam)]
        if camera and camera not in cams:
            raise Refusal("render.camera", f"no camera {camera!r}; cameras: {', '.join(cams)} (or empty: free view)")
        qpos, mocap_pos, mocap_quat = snapshot if snapshot is not None else self.snapshot_for_render()
        with self._renderer_lock:
            if self._renderer is None:
                self._renderer = RenderWorker(self.m)
            worker = self._renderer
        try:
            return worker.render(width, height, camera, qpos, mocap_pos, mocap_quat)
        except RenderError as exc:
            raise Refusal("render", str(exc)) from None

    def stop(self) -> None:
        with self._renderer_lock:
            worker, self._renderer = self._renderer, None
        if worker is not None:
            worker.close()
        super().stop()


def _gather(array: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``array[index]`` as a view (the arm's joints and actuators are consecutive in the scene)."""
    if index.size and np.array_equal(index, np.arange(index[0], index[0] + index.size)):
        return array[index[0]: index[0] + index.size]
    raise ConfigError(f"the arm's MuJoCo addresses {index.tolist()} are not consecutive")


class SimGripper(Gripper):
    """The simulated Franka Hand: the same calls as the real one, each blocking until the fingers
    have arrived or stopped (on an object). Run from a worker thread, never from the loop; in a
    stepped lockstep simulation it completes as the client steps the clock."""

    MAX_FORCE = 70.0  # [N] the Franka Hand's continuous grasp force
    TIMEOUT_S = 30.0  # wall clock

    def __init__(self, backend: "MujocoBackend") -> None:
        self.b = backend
        self._lock = threading.Lock()

    def width(self) -> float:
        return self.b.state.gripper_width

    def _wait(self, goal: float) -> float:
        """Until the target reached the goal and the fingers stopped moving; returns the width."""
        import time

        b = self.b
        deadline = time.monotonic() + self.TIMEOUT_S
        last, still_since = self.width(), b.time
        while time.monotonic() < deadline:
            time.sleep(0.002)
            w = self.width()
            if abs(w - last) > 2e-5:
                last, still_since = w, b.time
            elif b.gripper_target == b._grip_goal and b.time - still_since > 0.05:
                return w
        return self.width()

    def move(self, width: float, speed: float) -> GripperReply:
        max_w = self.b.description.gripper_max_width
        if not 0.0 <= width <= max_w:
            return GripperReply(False, self.width(), f"width {width} m is outside [0, {max_w}] m")
        with self._lock:
            self.b.gripper_command(width, speed, self.MAX_FORCE)
            w = self._wait(width)
        if abs(w - width) > 0.002:
            return GripperReply(False, w, f"the fingers stopped at {w:.4f} m, not {width:.4f} m: something is in the way")
        return GripperReply(True, w)

    def homing(self) -> GripperReply:
        return self.move(self.b.description.gripper_max_width, 0.1)

    def grasp(self, width: float, speed: float, force: float, epsilon_inner: float, epsilon_outer: float) -> GripperReply:
        if not 0.0 < force <= self.MAX_FORCE:
            return GripperReply(False, self.width(), f"force {force} N is outside (0, {self.MAX_FORCE}] N")
        with self._lock:
            self.b.gripper_command(0.0, speed, force)  # close until the object stops the fingers
            w = self._wait(0.0)
        if not width - epsilon_inner <= w <= width + epsilon_outer:
            return GripperReply(False, w, f"grasp failed: the fingers closed to {w:.4f} m, outside "
                                          f"[{width - epsilon_inner:.4f}, {width + epsilon_outer:.4f}] m")
        return GripperReply(True, w)
