"""FR3: libfranka 0.21 through pylibfranka, active torque control, pull style."""

from __future__ import annotations

import logging
from types import ModuleType
from typing import Any

import numpy as np

from vilc.server.backends.base import RobotState
from vilc.server.backends.libfranka.arm import Control, _FrankaArm
from vilc.server.backends.libfranka.dynamics import _PylibfrankaDynamics
from vilc.server.backends.libfranka.libs import _message, import_pylibfranka
from vilc.server.config import ServerConfig
from vilc.server.description import RobotDescription

log = logging.getLogger("vilc.server.libfranka")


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
        if ctrl is None and self.control_state is Control.STARTING and self.robot is not None:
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
        try:
            self._ctrl = self.robot.start_torque_control()
            self._to(Control.ACTIVE)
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
        if self._ctrl is not None and self.control_state is not Control.FAULTED:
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
