"""Panda: the libfranka 0.9 line through panda-python, callback style (``Robot.control``)."""

from __future__ import annotations

import logging
from types import ModuleType
from typing import Any

import numpy as np

from vilc.server.backends.base import RobotState, TickFn
from vilc.server.backends.libfranka.arm import Control, _FrankaArm
from vilc.server.backends.libfranka.dynamics import _PandaDynamics
from vilc.server.backends.libfranka.libs import NO_LOWPASS_HZ, import_panda_py
from vilc.server.config import ServerConfig
from vilc.server.description import RobotDescription

log = logging.getLogger("vilc.server.libfranka")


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
                self._to(Control.FAULTED, f"the server's tick raised {type(exc).__name__}: {exc}; call recover() "
                                          "to restart torque control")
                return lf.motion_finished(lf.Torques(zero))
            if not running():
                return lf.motion_finished(cmd)
            return cmd

        while running():
            if self.control_state is Control.STARTING and self.robot is not None:
                self._to(Control.ACTIVE)
                try:
                    self.robot.control(callback, False, NO_LOWPASS_HZ)  # no rate limit, no filter: the safety layer does it
                except Exception as exc:
                    self._fail(exc, "control")
                finally:
                    self.raw_state = None  # the callback's state belongs to libfranka
                if running() and self.control_state is not Control.FAULTED and not self._report:
                    self._to(Control.FAULTED, "libfranka's control loop ended by itself; call recover() to "
                                              "restart torque control")
                continue
            wait()
            s = self.read()
            tick(s)  # keeps the engine, telemetry and state stream going; the torque goes nowhere

    def stop(self) -> None:
        super().stop()
        self._disconnect()
