"""What the FR3 and the Panda share: connecting, the robot's own dynamics, faults and recovery."""

from __future__ import annotations

import logging
import time
from abc import abstractmethod
from enum import Enum
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from vilc.server.backends.base import Backend, Gripper, RobotState
from vilc.server.backends.libfranka.gripper import LibfrankaGripper
from vilc.server.backends.libfranka.libs import REALTIME, ROBOT_SIDE_WORDS, _classes, _message
from vilc.server.config import ServerConfig
from vilc.server.description import RobotDescription
from vilc.server.errors import ConfigError

if TYPE_CHECKING:  # pinocchio: not imported in the gripper worker
    from vilc.server.model import RobotModel

log = logging.getLogger("vilc.server.libfranka")


class Control(Enum):
    """Where torque control stands (:meth:`_FrankaArm._to` is its only transition)::

        IDLE --start()--> STARTING --next read--> ACTIVE --libfranka raised--> FAULTED --recover()--> STARTING
    """

    IDLE = "idle"  # before start(): connected, not commanding
    STARTING = "starting"  # torque control starts at the next read
    ACTIVE = "active"  # under torque control
    FAULTED = "faulted"  # an error ended it; fault says why, recover() starts it again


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
        #: where torque control stands; changed only by :meth:`_to`, which also keeps :attr:`fault`
        self.control_state = Control.IDLE
        #: why the robot is not under torque control ("" unless faulted)
        self.fault = ""
        self._report = ""  # goes into state.error on the next read (one tick)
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

    def make_model(self, finger_width: float = 0.08) -> RobotModel:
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
            why = (f"{msg} — the robot stopped; clear the cause, then call recover() "
                   "(libfranka's automatic error recovery)")
        elif kind == "realtime":
            why = (f"{msg} — libfranka.realtime = \"enforce\" needs a PREEMPT_RT kernel; set "
                   "libfranka.realtime = \"ignore\" (--set libfranka.realtime=ignore) and restart")
        else:  # NetworkException, Poco's 'Net Exception', anything unknown: the connection cannot be trusted
            self._disconnect()
            why = (f"lost the connection to the robot at {self.ip} ({msg}); check the cable and that FCI "
                   "is enabled in Desk, then call recover() to reconnect")
        self._to(Control.FAULTED, why)
        log.error("libfranka %s: %s", where, self.fault)

    def _to(self, control: Control, why: str = "") -> None:
        """The one transition of the control state. FAULTED keeps ``why`` as :attr:`fault` and reports it
        in the next read's ``state.error`` (once); STARTING (after start or a recovery) clears both."""
        if control is Control.FAULTED:
            self.fault = self._report = why
        elif control is Control.STARTING:
            self.fault = self._report = ""
        self.control_state = control

    def _take_report(self, s: RobotState) -> None:
        if self._report:
            s.error, self._report = self._report, ""

    # ------------------------------------------------------------------ contract
    def start(self) -> RobotState:
        """Read the first state (torque control starts at the first read, so no cycle is missed before it)."""
        if self.robot is None:
            self.connect()
        self._fill(self.robot.read_once())
        self._to(Control.STARTING)
        return self.state

    def recover(self) -> str:
        """Reconnect if needed, run automatic error recovery, restart torque control at the next read.

        Returns "" on success (also when there was nothing to recover), else the reason. Loop thread only.
        """
        if self.control_state is not Control.FAULTED and not self._report:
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
        self._to(Control.STARTING)
        return ""

    def stop(self) -> None:
        if self._gripper is not None:
            self._gripper.close()
            self._gripper = None
