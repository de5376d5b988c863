"""The real arm: libfranka behind the libfranka-shaped backend contract.

Two arms, two libfranka lines:

* **FR3** — libfranka 0.21 through ``pylibfranka`` (Franka's official bindings, ``pip install
  pylibfranka``), *active* torque control, pull style: the server's loop calls :meth:`read`
  (``ActiveControlBase.readOnce``, which blocks until the robot's next 1 ms cycle, so the robot is
  the clock), the tick, then :meth:`write` (``writeOnce(Torques)``).
* **Panda** — the libfranka 0.9 line (a Panda on system 4.x refuses newer libfranka) through
  ``panda-python``, which bundles libfranka 0.9.2 and offers only the callback loop
  ``Robot.control(callback)``: :meth:`PandaBackend.control` runs the same tick function from
  libfranka's callback.

Torques sent exclude gravity: the robot adds its own gravity compensation. The collision thresholds
and the load mass of :class:`~vilc.server.config.LibfrankaConfig` are set on the robot when it
connects (and again after a reconnection).

Robot errors never leave the backend as exceptions. A reflex, a joint limit, a
communication_constraints_violation... ends libfranka's control session with an exception: the
backend puts the robot's own message into ``state.error`` for that one tick (the engine fails the
running skill with TERMINATION_ROBOT_ERROR and holds), keeps the reason in :attr:`fault`, commands
nothing and keeps reading the robot's state (``Robot.read_once``, paced by the robot) until
:meth:`recover` (libfranka's automatic error recovery) restarts torque control. A lost connection
(libfranka's UDP receive times out after 1 s) is reported the same way; :meth:`recover` then
reconnects. While disconnected nothing paces the loop, so :meth:`read` sleeps one tick.

:meth:`recover` must run on the loop thread between ticks (``Loop.call_soon``): libfranka's
``Robot`` is not thread-safe.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import threading
import time
from abc import abstractmethod
from types import ModuleType
from typing import Any

import numpy as np

from vilc.server.backends.base import Backend, Gripper, GripperReply, RobotState, TickFn
from vilc.server.config import ServerConfig
from vilc.server.description import RobotDescription
from vilc.server.errors import ConfigError

log = logging.getLogger("vilc.server.libfranka")

REALTIME = ("ignore", "enforce")
#: gravity of the base frame, for robots that leave RobotState.O_ddP_O at zero (franky-sim does)
EARTH_GRAVITY = [0.0, 0.0, -9.81]
#: how long a gripper command may take [s] (homing a Franka Hand takes a few seconds)
COMMAND_TIMEOUT_S = 30.0
#: how long the gripper worker may take to connect [s]
WORKER_START_S = 20.0
#: libfranka's cut-off frequency that turns its torque low-pass filter off (vilc's safety layer shapes torques)
NO_LOWPASS_HZ = 1000.0


def import_pylibfranka() -> ModuleType:
    try:
        import pylibfranka
    except ImportError as exc:
        raise ConfigError(f"the libfranka backend for the FR3 needs Franka's Python bindings ({exc}): "
                          "pip install pylibfranka   (0.21 or newer; torque control runs on any Linux with "
                          "libfranka.realtime = \"ignore\", a PREEMPT_RT kernel is needed for \"enforce\")") from None
    return pylibfranka


def import_panda_py() -> ModuleType:
    try:
        from panda_py import libfranka
    except ImportError as exc:
        raise ConfigError(f"the libfranka backend for the Panda needs libfranka 0.9, which panda-python bundles ({exc}): "
                          "pip install panda-python   (its PyPI build is libfranka 0.9.2, for a Panda on system 4.2; "
                          "for an FR3 use --robot-model fr3)") from None
    return libfranka


#: words of libfranka's messages for errors of the robot (the connection is fine), not of the network
ROBOT_SIDE_WORDS = ("aborted", "rejected", "reflex", "Reflex", "violation")


def _message(exc: BaseException) -> str:
    return str(exc).strip() or type(exc).__name__


def _classes(module: ModuleType, *names: str) -> tuple[type, ...]:
    """The exception classes ``names`` that ``module`` has (panda-python exports none)."""
    return tuple(c for c in (getattr(module, n, None) for n in names) if isinstance(c, type))


# --------------------------------------------------------------------------- libfranka's Model, per library
class _PylibfrankaDynamics:
    """pylibfranka's Model (libfranka ≥ 0.15): end-effector Jacobian only; gravity from the state's O_ddP_O."""

    def __init__(self, model: Any) -> None:
        self.model = model
        self.mass = model.mass
        self.coriolis = model.coriolis
        self.zero_jacobian = model.zero_jacobian

    def gravity(self, raw: Any) -> list[float]:
        g = raw.O_ddP_O  # the real robot reports (0, 0, -9.81); franky-sim reports zeros
        if g[0] == 0.0 and g[1] == 0.0 and g[2] == 0.0:
            raw.O_ddP_O = EARTH_GRAVITY
        return self.model.gravity(raw)


class _PandaDynamics:
    """panda-python's Model (libfranka 0.9): frames are explicit, gravity takes the earth's vector."""

    def __init__(self, model: Any, end_effector: Any) -> None:
        self.model = model
        self.ee = end_effector
        self.mass = model.mass
        self.coriolis = model.coriolis

    def zero_jacobian(self, raw: Any) -> list[float]:
        return self.model.zero_jacobian(self.ee, raw)

    def gravity(self, raw: Any) -> list[float]:
        return self.model.gravity(raw, EARTH_GRAVITY)


# --------------------------------------------------------------------------- the Franka Hand
class LibfrankaGripper(Gripper):
    """The Franka Hand through libfranka's ``Gripper``, driven from a worker process.

    libfranka's Gripper calls hold the Python GIL for as long as they block (measured with
    pylibfranka 0.21.3: a ``move`` of 0.6 s stops every other thread of the process for 0.6 s, and
    the 1 kHz loop misses its cycles), so the hand lives in its own process
    (``python -m vilc.server.backends.libfranka gripper-worker PACKAGE IP``), which also streams its
    width. Commands block until the hand is done (seconds): call them from a worker thread, never
    from the loop. :meth:`width` and ``RobotState.gripper_width`` never block.
    """

    def __init__(self, package: str, ip: str, max_width: float, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self.package = package
        self.ip = ip
        self.max_width = max_width
        self.timeout_s = timeout_s
        self._width = 0.0
        self._lock = threading.Lock()  # one command at a time (the hand does one thing at a time)
        self._reply: dict | None = None
        self._replied = threading.Condition()
        self._next_id = 1
        self._ready = threading.Event()
        self._fatal = ""
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "vilc.server.backends.libfranka", "gripper-worker", package, ip],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        self._reader = threading.Thread(target=self._read, name="vilc-gripper", daemon=True)
        self._reader.start()
        if not self._ready.wait(WORKER_START_S) or self._fatal:
            why = self._fatal or f"no answer within {WORKER_START_S:g} s"
            self.close()
            raise ConnectionError(why)

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if np.isfinite(msg.get("width", np.nan)):
                self._width = float(msg["width"])
            if msg.get("max_width", 0) > 0:
                self.max_width = float(msg["max_width"])
            if "fatal" in msg:
                self._fatal = str(msg["fatal"])
                self._ready.set()
            elif "ready" in msg:
                self._ready.set()
            elif "reply" in msg:
                with self._replied:
                    self._reply = msg
                    self._replied.notify_all()
        with self._replied:  # the worker is gone: wake whoever waits
            self._replied.notify_all()

    def close(self) -> None:
        """Stop the worker (by its own PID): end of input first, then SIGTERM, then SIGKILL."""
        proc = self.proc
        if proc.poll() is None:
            try:
                proc.stdin.close()
                proc.wait(2.0)
            except (OSError, subprocess.TimeoutExpired):
                proc.terminate()
                try:
                    proc.wait(2.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(2.0)

    def _call(self, op: str, *args: float) -> GripperReply:
        with self._lock:
            if not self.alive:
                return GripperReply(False, self._width, f"gripper {op}: the gripper worker exited (code "
                                    f"{self.proc.returncode}); call recover() to restart it")
            req_id = self._next_id
            self._next_id += 1
            with self._replied:
                self._reply = None
                try:
                    self.proc.stdin.write(json.dumps({"id": req_id, "op": op, "args": list(args)}) + "\n")
                    self.proc.stdin.flush()
                except OSError as exc:
                    return GripperReply(False, self._width, f"gripper {op}: the gripper worker is gone ({exc})")
                deadline = time.monotonic() + self.timeout_s
                while (self._reply is None or self._reply.get("reply") != req_id) and self.alive:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return GripperReply(False, self._width, f"gripper {op}: no answer within {self.timeout_s:g} s")
                    self._replied.wait(min(left, 0.5))
                reply = self._reply
            if reply is None or reply.get("reply") != req_id:
                return GripperReply(False, self._width, f"gripper {op}: the gripper worker exited while "
                                    "working; call recover() to restart it")
            return GripperReply(bool(reply["ok"]), self._width, str(reply.get("reason", "")))

    def homing(self) -> GripperReply:
        return self._call("homing")

    def move(self, width: float, speed: float) -> GripperReply:
        bad = self._check(width, speed)
        return GripperReply(False, self._width, bad) if bad else self._call("move", width, speed)

    def grasp(self, width: float, speed: float, force: float, epsilon_inner: float, epsilon_outer: float) -> GripperReply:
        bad = self._check(width, speed)
        if not bad and not (np.isfinite(force) and force > 0):
            bad = f"force {force} N is not a positive number"
        if not bad and not (epsilon_inner >= 0 and epsilon_outer >= 0):
            bad = f"epsilon_inner {epsilon_inner} m and epsilon_outer {epsilon_outer} m must be >= 0"
        if bad:
            return GripperReply(False, self._width, bad)
        return self._call("grasp", width, speed, force, epsilon_inner, epsilon_outer)

    def width(self) -> float:
        return self._width

    def _check(self, width: float, speed: float) -> str:
        if not (np.isfinite(width) and 0.0 <= width <= self.max_width):
            return f"width {width} m is outside [0, {self.max_width:g}] m"
        if not (np.isfinite(speed) and speed > 0):
            return f"speed {speed} m/s is not a positive number"
        return ""


def gripper_worker(package: str, ip: str) -> int:
    """The gripper process: JSON lines in (commands) and out (replies, the hand's width), until stdin closes."""
    franka = import_pylibfranka() if package == "pylibfranka" else import_panda_py()
    out = threading.Lock()

    def send(**msg: Any) -> None:
        with out:
            sys.stdout.write(json.dumps(msg) + "\n")
            sys.stdout.flush()

    try:
        handle = franka.Gripper(ip)
        st = handle.read_once()
    except Exception as exc:
        send(fatal=_message(exc))
        return 1
    send(ready=True, width=st.width, max_width=st.max_width)
    stop = threading.Event()

    def poll() -> None:
        last = None
        while not stop.is_set():
            try:
                st = handle.read_once()  # at the hand's own rate
            except Exception:
                stop.wait(0.5)
                continue
            if last is None or abs(st.width - last) > 1e-5:
                last = st.width
                send(width=st.width, max_width=st.max_width)

    threading.Thread(target=poll, name="gripper-poll", daemon=True).start()
    ops = {"homing": handle.homing, "move": handle.move, "grasp": handle.grasp}
    failed = {"homing": "homing did not complete; check that nothing blocks the fingers",
              "move": "the fingers did not reach the width; something blocks them (use grasp to hold an object)",
              "grasp": "no object grasped: the fingers stopped outside [width - epsilon_inner, width + epsilon_outer]"}
    for line in sys.stdin:
        req: dict = {}
        try:
            req = json.loads(line)
            ok = bool(ops[req["op"]](*req.get("args", [])))
            reason = "" if ok else failed[req["op"]]
        except Exception as exc:  # a refused command (CommandException), a lost hand (NetworkException)
            ok, reason = False, f"gripper {req.get('op', line.strip()[:40])}: {_message(exc)}"
        try:
            width = handle.read_once().width
        except Exception:
            width = float("nan")
        send(reply=req.get("id", 0), ok=ok, width=width, reason=reason)
    stop.set()
    return 0


# --------------------------------------------------------------------------- shared by both arms
class _FrankaArm(Backend):
    name = "libfranka"
    paces_itself = True  # libfranka's read blocks on the robot's 1 kHz cycle
    simulated = False

    #: the pip package, for messages
    package = ""

    def __init__(self, description: RobotDescription, config: ServerConfig, franka: ModuleType,
                 gripper: bool = True) -> None:
        super().__init__(description, config.tick_s)
        self.use_gripper = gripper
        self.cfg = config.libfranka
        if self.cfg.realtime not in REALTIME:
            raise ConfigError(f"libfranka.realtime: {self.cfg.realtime!r} is not one of {', '.join(REALTIME)}")
        if abs(config.tick_s - 0.001) > 1e-12:
            raise ConfigError(f"tick_s: a Franka arm runs at 1 kHz; set tick_s = 0.001 (got {config.tick_s})")
        self._pf = franka
        self._robot_errors = _classes(franka, "ControlException", "CommandException")
        self._realtime_errors = _classes(franka, "RealtimeException")
        self._network_errors = _classes(franka, "NetworkException")
        self.ip = self.cfg.robot_ip
        self.robot: Any = None
        self.dynamics: Any = None  # FrankaDynamics of the connected robot
        self.raw_state: Any = None  # libfranka's RobotState of this tick
        self._gripper: LibfrankaGripper | None = None
        #: why the robot is not under torque control ("" while it is)
        self.fault = ""
        self._report = ""  # goes into state.error on the next read (one tick)
        self._want_control = False
        self._t16 = np.zeros(16)
        #: 1 ms cycles the robot went through without a command from us (readOnce's Duration), total
        self.missed_cycles = 0
        self.connect()

    # ------------------------------------------------------------------ connection
    #: the arm's name, the words of libfranka's protocol-mismatch errors, and what to do then (for messages)
    arm = ""
    version_words: tuple[str, ...] = ()
    version_hint = ""

    def _open(self) -> Any:
        """libfranka's Robot at ``self.ip`` (raises ConfigError saying why not)."""
        pf = self._pf
        rt = pf.RealtimeConfig.kEnforce if self.cfg.realtime == "enforce" else pf.RealtimeConfig.kIgnore
        try:
            return pf.Robot(self.ip, rt)
        except Exception as exc:
            msg = _message(exc)
            hint = "check --robot-ip, the cable, and that FCI is enabled in Desk (activate FCI, unlock the joints)"
            if any(w in msg for w in self.version_words):
                hint = self.version_hint
            if "realtime" in msg.lower() or "real-time" in msg.lower():
                hint = ('libfranka.realtime = "enforce" needs a PREEMPT_RT kernel; set libfranka.realtime = "ignore" '
                        "(--set libfranka.realtime=ignore)")
            raise ConfigError(f"cannot connect to the {self.arm} at {self.ip}: {msg}; {hint}") from None

    @abstractmethod
    def _load_dynamics(self, robot: Any) -> Any:
        """The robot's identified dynamics (libfranka's Model) behind one interface."""

    def connect(self) -> None:
        """Connect, set the collision behaviour and the load, load the model; raises ConfigError."""
        robot = self._open()
        cfg = self.cfg
        lo, hi = cfg.collision_torque
        flo, fhi = cfg.collision_force
        try:
            robot.set_collision_behavior([lo] * 7, [hi] * 7, [flo] * 6, [fhi] * 6)
            robot.set_load(cfg.load_mass, [0.0, 0.0, 0.0], [0.0] * 9)
        except Exception as exc:
            raise ConfigError(f"the robot at {self.ip} refused the configuration (libfranka.collision_torque "
                              f"{cfg.collision_torque}, collision_force {cfg.collision_force}, load_mass "
                              f"{cfg.load_mass}): {_message(exc)}") from None
        try:
            dynamics = self._load_dynamics(robot)
        except Exception as exc:
            raise ConfigError(f"libfranka could not load the robot's model from {self.ip}: {_message(exc)}") from None
        self.robot, self.dynamics = robot, dynamics
        self._connect_gripper(restart=True)  # after a lost connection the old one is dead too

    def _connect_gripper(self, restart: bool = False) -> None:
        """(Re)start the gripper worker; without a hand the arm runs on (arm.gripper calls are refused)."""
        if not self.use_gripper:
            return
        if self._gripper is not None:
            if self._gripper.alive and not restart:
                return
            self._gripper.close()
            self._gripper = None
        try:
            self._gripper = LibfrankaGripper(self.package, self.ip, self.description.gripper_max_width)
        except (ConnectionError, OSError) as exc:
            log.warning("no gripper at %s (%s): arm.gripper calls will be refused", self.ip, exc)

    def _disconnect(self) -> None:
        self.robot = None  # libfranka closes the connection when the object goes
        self.dynamics = None
        self.raw_state = None

    @property
    def gripper(self) -> Gripper | None:
        return self._gripper

    def make_model(self, finger_width: float = 0.08):
        """The server's RobotModel for this arm: libfranka's identified dynamics (see libfranka_model)."""
        from vilc.server.backends.libfranka_model import LibfrankaModel  # not in the gripper worker

        return LibfrankaModel(self.description, self, finger_width)

    # ------------------------------------------------------------------ measurement
    def _fill(self, raw: Any) -> None:
        s = self.state
        s.q[:] = raw.q
        s.dq[:] = raw.dq
        s.tau_J[:] = raw.tau_J
        s.tau_ext_hat[:] = raw.tau_ext_hat_filtered
        self._t16[:] = raw.O_T_EE
        s.O_T_EE[:] = self._t16.reshape(4, 4).T  # libfranka's 16 values are column-major
        s.O_F_ext_hat_K[:] = raw.O_F_ext_hat_K
        s.time = raw.time.to_sec()
        g = self._gripper
        s.gripper_width = g._width if g is not None else 0.0
        self.raw_state = raw

    def _read_idle(self) -> None:
        """Not under control: the robot's state as it streams it (paced by the robot), or a tick's sleep."""
        robot = self.robot
        if robot is None:
            time.sleep(self.tick_s)  # disconnected: nothing else paces the loop
            return
        try:
            self._fill(robot.read_once())
        except Exception as exc:
            self._fail(exc, "read_once")

    def _kind(self, exc: BaseException) -> str:
        """'robot' (a reflex, a refused command: the connection is fine), 'realtime', or 'network'."""
        if isinstance(exc, self._robot_errors):
            return "robot"
        if isinstance(exc, self._realtime_errors):
            return "realtime"
        msg = _message(exc)
        if not isinstance(exc, self._network_errors) and any(w in msg for w in ROBOT_SIDE_WORDS):
            return "robot"  # panda-python maps every libfranka exception to RuntimeError
        return "network"

    def _fail(self, exc: BaseException, where: str) -> None:
        """libfranka raised: torque control is over; say why, and what to do, once."""
        msg = _message(exc)
        kind = self._kind(exc)
        if kind == "robot":
            self.fault = (f"{msg} — the robot stopped; clear the cause, then call recover() "
                          "(libfranka's automatic error recovery)")
        elif kind == "realtime":
            self.fault = (f"{msg} — libfranka.realtime = \"enforce\" needs a PREEMPT_RT kernel; set "
                          "libfranka.realtime = \"ignore\" (--set libfranka.realtime=ignore) and restart")
        else:  # NetworkException, Poco's 'Net Exception', anything unknown: the connection cannot be trusted
            self._disconnect()
            self.fault = (f"lost the connection to the robot at {self.ip} ({msg}); check the cable and that FCI "
                          "is enabled in Desk, then call recover() to reconnect")
        self._report = self.fault
        log.error("libfranka %s: %s", where, self.fault)

    def _take_report(self, s: RobotState) -> None:
        if self._report:
            s.error, self._report = self._report, ""

    # ------------------------------------------------------------------ contract
    def start(self) -> RobotState:
        """Read the first state (torque control starts at the first read, so no cycle is missed before it)."""
        if self.robot is None:
            self.connect()
        self._fill(self.robot.read_once())
        self._want_control = True
        return self.state

    def recover(self) -> str:
        """Reconnect if needed, run automatic error recovery, restart torque control at the next read.

        Returns "" on success (also when there was nothing to recover), else the reason. Loop thread only.
        """
        if not self.fault and not self._report:
            return ""
        try:
            if self.robot is None:
                self.connect()
            self.robot.automatic_error_recovery()
            self._fill(self.robot.read_once())
        except ConfigError as exc:
            return f"recovery failed: {exc}"
        except Exception as exc:
            if self._kind(exc) != "robot":
                self._disconnect()  # the next recover() reconnects
            return (f"recovery failed: {_message(exc)}; if the robot needs it (user stop pressed, a joint outside "
                    "its limits), clear it by hand in Desk, then call recover() again")
        if self._gripper is not None and not self._gripper.alive:
            self._connect_gripper()
        log.info("libfranka: recovered from: %s", self.fault)
        self.fault = ""
        self._report = ""
        self._want_control = True
        return ""

    def stop(self) -> None:
        if self._gripper is not None:
            self._gripper.close()
            self._gripper = None


# --------------------------------------------------------------------------- FR3: pylibfranka, active control
class LibfrankaBackend(_FrankaArm):
    """The FR3 through pylibfranka's active torque control (pull style)."""

    package = "pylibfranka"
    arm = "FR3"
    version_words = ("ncompatible", "version")
    version_hint = ("pylibfranka speaks the FR3's protocol (libfranka 0.21); a Panda needs --robot-model panda "
                    "(panda-python, libfranka 0.9), an FR3 on an older system version needs a system update "
                    "or the matching pylibfranka")

    def __init__(self, description: RobotDescription, config: ServerConfig, franka: ModuleType | None = None,
                 gripper: bool = True) -> None:
        self._ctrl: Any = None
        super().__init__(description, config, franka if franka is not None else import_pylibfranka(), gripper)

    def _load_dynamics(self, robot: Any) -> Any:
        return _PylibfrankaDynamics(robot.load_model())

    def _disconnect(self) -> None:
        self._ctrl = None
        super()._disconnect()

    def read(self) -> RobotState:
        s = self.state
        s.error = ""
        ctrl = self._ctrl
        if ctrl is None and self._want_control and self.robot is not None:
            ctrl = self._start_control()
        if ctrl is not None:
            try:
                raw, period = ctrl.readOnce()  # blocks until the robot's next cycle
            except Exception as exc:
                self._ctrl = None  # never call readOnce on it again: after an exception it blocks for good
                self._fail(exc, "readOnce")
            else:
                self._fill(raw)
                missed = int(round(period.to_sec() * 1000.0)) - 1
                if missed > 0:
                    self.missed_cycles += missed
                if self._report:
                    self._take_report(s)
                return s
        self._read_idle()
        self._take_report(s)
        return s

    def _start_control(self) -> Any:
        self._want_control = False
        try:
            self._ctrl = self.robot.start_torque_control()
        except Exception as exc:
            self._ctrl = None
            self._fail(exc, "start_torque_control")
        return self._ctrl

    def write(self, tau: np.ndarray) -> None:
        ctrl = self._ctrl
        if ctrl is None:  # not under control (error, lost connection): the torque goes nowhere
            return
        pf = self._pf
        try:
            ctrl.writeOnce(pf.Torques(tau.tolist()))
        except ValueError as exc:  # libfranka refuses NaN/inf before sending: send zero, fail the skill
            ctrl.writeOnce(pf.Torques([0.0] * 7))
            self._report = f"libfranka refused the torque {tau.tolist()}: {_message(exc)}"
        except Exception as exc:
            self._ctrl = None
            self._fail(exc, "writeOnce")

    def recover(self) -> str:
        if self._ctrl is not None and not self.fault:
            return ""
        self._ctrl = None
        return super().recover()

    def stop(self) -> None:
        """Finish the torque-control motion (the robot then holds on its own) and release the robot."""
        ctrl, self._ctrl = self._ctrl, None
        if ctrl is not None:
            pf = self._pf
            try:
                ctrl.readOnce()
                done = pf.Torques([0.0] * 7)
                done.motion_finished = True
                ctrl.writeOnce(done)
            except Exception as exc:
                log.warning("libfranka: finishing torque control: %s", _message(exc))
        super().stop()
        self._disconnect()


# --------------------------------------------------------------------------- Panda: libfranka 0.9, callback style
class PandaBackend(_FrankaArm):
    """The Panda through panda-python's libfranka 0.9.2 (``Robot.control(callback)``).

    :meth:`control` owns the loop while torque control runs: libfranka calls the callback every
    millisecond with the robot state, the callback runs the loop's ``wait`` (commands between ticks)
    and the tick, and returns the torques. Outside of control (an error, a lost connection) it runs
    the pull loop on ``Robot.read_once`` until :meth:`recover` lets it restart control.
    Not verified against a robot here: no simulator speaks the Panda's protocol (franky-sim speaks the
    FR3's, which libfranka 0.9.2 rejects with "incorrect object size").
    """

    package = "panda-python"
    arm = "Panda"
    version_words = ("incorrect object size", "ncompatible", "version")
    version_hint = ("the robot does not speak libfranka 0.9.2's protocol (a Panda on system 4.2): an FR3 needs "
                    "--robot-model fr3 (pylibfranka); a Panda on another system version needs the panda-python "
                    "build for its libfranka (panda-python's README lists them)")

    def __init__(self, description: RobotDescription, config: ServerConfig, franka: ModuleType | None = None,
                 gripper: bool = True) -> None:
        super().__init__(description, config, franka if franka is not None else import_panda_py(), gripper)

    def _load_dynamics(self, robot: Any) -> Any:
        return _PandaDynamics(robot.load_model(), self._pf.Frame.kEndEffector)

    def read(self) -> RobotState:
        """The state outside of torque control (inside it, libfranka's callback delivers it)."""
        s = self.state
        s.error = ""
        self._read_idle()
        self._take_report(s)
        return s

    def write(self, tau: np.ndarray) -> None:
        """Outside of torque control the torque goes nowhere (inside it, the callback returns it)."""

    def control(self, tick: TickFn, running, wait) -> None:
        lf = self._pf
        state = self.state
        zero = [0.0] * 7

        def callback(raw: Any, _period: Any) -> Any:
            try:
                wait()
                state.error = ""
                self._fill(raw)
                cmd = lf.Torques(tick(state).tolist())
            except Exception as exc:  # never let an exception unwind through libfranka's loop
                log.exception("the tick raised inside libfranka's callback")
                self.fault = self._report = (f"the server's tick raised {type(exc).__name__}: {exc}; call recover() "
                                             "to restart torque control")
                return lf.motion_finished(lf.Torques(zero))
            if not running():
                return lf.motion_finished(cmd)
            return cmd

        while running():
            if self._want_control and self.robot is not None:
                self._want_control = False
                try:
                    self.robot.control(callback, False, NO_LOWPASS_HZ)  # no rate limit, no filter: the safety layer does it
                except Exception as exc:
                    self._fail(exc, "control")
                finally:
                    self.raw_state = None  # the callback's state belongs to libfranka
                if running() and not self.fault and not self._report:
                    self.fault = self._report = ("libfranka's control loop ended by itself; call recover() to "
                                                 "restart torque control")
                continue
            wait()
            s = self.read()
            tick(s)  # keeps the engine, telemetry and state stream going; the torque goes nowhere

    def stop(self) -> None:
        super().stop()
        self._disconnect()


def make_libfranka_backend(desc: RobotDescription, config: ServerConfig) -> Backend:
    """The real arm named by ``config.robot_model``: FR3 (pylibfranka) or Panda (panda-python)."""
    if config.robot_model == "fr3":
        return LibfrankaBackend(desc, config)
    if config.robot_model == "panda":
        return PandaBackend(desc, config)
    raise ConfigError(f"robot_model: the libfranka backend drives fr3 or panda, not {config.robot_model!r}")


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "gripper-worker":
        sys.exit(gripper_worker(sys.argv[2], sys.argv[3]))
    print("usage: python -m vilc.server.backends.libfranka gripper-worker pylibfranka|panda-python ROBOT_IP",
          file=sys.stderr)
    sys.exit(2)
