"""The backend contract, shaped like libfranka.

A backend measures a :class:`RobotState` once per tick and takes joint torques that **exclude
gravity** — the backend adds gravity compensation itself, as the real robot does — and holds them
(zero-order hold) until the next write.

Two loop styles share one tick function ``tick(state) -> tau``:

* pull style (MuJoCo, pylibfranka's active control): the server's loop calls :meth:`Backend.read`,
  the tick, then :meth:`Backend.write`; :attr:`Backend.paces_itself` says whether ``read`` blocks
  until the robot's next cycle (a real arm) or the server's clock must pace it (a simulator);
* callback style (libfranka 0.9's ``Robot::control``): the backend owns the loop and calls the tick
  from its own callback — it overrides :meth:`Backend.control`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from vilc.server.description import RobotDescription


@dataclass
class RobotState:
    """One tick's measurement (preallocated; backends fill it in place). Shapes in brackets."""

    q: np.ndarray = field(default_factory=lambda: np.zeros(7))  # [rad] (7,)
    dq: np.ndarray = field(default_factory=lambda: np.zeros(7))  # [rad/s] (7,)
    tau_J: np.ndarray = field(default_factory=lambda: np.zeros(7))  # measured joint torque, gravity incl. [Nm] (7,)
    tau_ext_hat: np.ndarray = field(default_factory=lambda: np.zeros(7))  # external torque estimate [Nm] (7,)
    O_T_EE: np.ndarray = field(default_factory=lambda: np.eye(4))  # EE pose as measured by the robot (4, 4)
    O_F_ext_hat_K: np.ndarray = field(default_factory=lambda: np.zeros(6))  # wrench the EE exerts [N, Nm] (6,)
    time: float = 0.0  # robot time [s]
    gripper_width: float = 0.0  # [m]
    error: str = ""  # a robot error message this tick ("" when none)


@dataclass(frozen=True)
class GripperReply:
    ok: bool
    width: float  # [m]
    reason: str = ""


class Gripper(ABC):
    """A parallel gripper (Franka Hand, or the simulated one). Calls block until done."""

    @abstractmethod
    def homing(self) -> GripperReply: ...

    @abstractmethod
    def move(self, width: float, speed: float) -> GripperReply: ...

    @abstractmethod
    def grasp(self, width: float, speed: float, force: float, epsilon_inner: float, epsilon_outer: float) -> GripperReply: ...

    @abstractmethod
    def width(self) -> float: ...


TickFn = Callable[[RobotState], np.ndarray]


class Backend(ABC):
    """A robot that the server commands in torque at a fixed period."""

    name: str = "backend"
    #: True when :meth:`read` blocks until the robot's next cycle (the robot is the clock).
    paces_itself: bool = False
    #: True for simulators: the vilc/<robot>/sim/** keys work.
    simulated: bool = False

    def __init__(self, description: RobotDescription, tick_s: float) -> None:
        self.description = description
        self.tick_s = tick_s
        self.state = RobotState()

    @abstractmethod
    def start(self) -> RobotState:
        """Connect and begin torque control; return the first state."""

    @abstractmethod
    def read(self) -> RobotState:
        """The next tick's state (a simulator advances one tick under the held torque)."""

    @abstractmethod
    def write(self, tau: np.ndarray) -> None:
        """Command joint torques [Nm], gravity excluded, shape (7,); held until the next write."""

    def stop(self) -> None:
        """Stop torque control and release the robot."""

    def recover(self) -> str:
        """Try to clear a robot error; returns "" on success, else the reason."""
        return ""

    @property
    def gripper(self) -> Gripper | None:
        return None

    def control(self, tick: TickFn, running: Callable[[], bool], wait: Callable[[], None]) -> None:
        """Run ticks until ``running()`` is false. Pull style: wait for the slot, read, tick, write."""
        while running():
            wait()
            state = self.read()
            self.write(tick(state))
