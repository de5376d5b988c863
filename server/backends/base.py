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
from vilc.server.model import RobotModel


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
    def homing(self) -> GripperReply:
        """Home the hand (a full open and close that calibrates its width)."""

    @abstractmethod
    def move(self, width: float, speed: float) -> GripperReply:
        """Move the fingers to ``width`` [m] at ``speed`` [m/s]; not ok when they stop short or a number is
        out of range."""

    @abstractmethod
    def grasp(self, width: float, speed: float, force: float, epsilon_inner: float, epsilon_outer: float) -> GripperReply:
        """Close at ``speed`` [m/s] and hold with ``force`` [N]; ok when the width ends in
        [width - epsilon_inner, width + epsilon_outer] [m]."""

    @abstractmethod
    def width(self) -> float:
        """The fingers' opening now [m]."""


TickFn = Callable[[RobotState], np.ndarray]


class Backend(ABC):
    """A robot that the server commands in torque at a fixed period."""

    name: str = "backend"
    #: True when :meth:`read` blocks until the robot's next cycle (the robot is the clock).
    paces_itself: bool = False
    #: True for simulators (a :class:`SimulatorBackend`): the vilc/<robot>/sim/** keys work.
    simulated: bool = False
    #: why the robot is not under torque control now ("" when it is); a skill is refused with it
    fault: str = ""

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

    def make_model(self, finger_width: float = 0.08) -> RobotModel:
        """The dynamics the tick uses, with the fingers locked at ``finger_width`` [m]: by default
        pinocchio's model of the description; a real arm gives its own identified one."""
        return RobotModel(self.description, finger_width=finger_width)

    def stop(self) -> None:
        """Stop torque control and release the robot."""

    def recover(self) -> str:
        """Try to clear a robot error; returns "" on success, else the reason."""
        return ""

    @property
    def gripper(self) -> Gripper | None:
        """The robot's gripper, or None when it has none."""
        return None

    def control(self, tick: TickFn, running: Callable[[], bool], wait: Callable[[], None]) -> None:
        """Run ticks until ``running()`` is false. Pull style: wait for the slot, read, tick, write."""
        while running():
            wait()
            state = self.read()
            self.write(tick(state))


class SimulatorBackend(Backend):
    """A simulated robot: what the vilc/<robot>/sim/** operations need (:mod:`vilc.server.sim_ops`).

    Every method runs on the loop thread between ticks, except :meth:`body_id` (a name check on a
    network thread) and :meth:`render` (on a thread of its own, from a snapshot taken between ticks)."""

    simulated = True

    @abstractmethod
    def reset(self, q: np.ndarray | None = None, keep_objects: bool = False, seed: int = 0) -> None:
        """Teleport the arm to ``q`` [rad] shape (7,) (None: home), at rest; restart the noise from ``seed``;
        the objects go back to their start poses unless ``keep_objects``."""

    @abstractmethod
    def body_id(self, name: str, field: str = "body") -> int:
        """The id of body ``name``; raises Refusal(``field``) listing the bodies when there is none."""

    @abstractmethod
    def apply_wrench(self, wrench: np.ndarray, frame: str, duration: float) -> None:
        """Push body ``frame`` with ``wrench`` [N, Nm] shape (6,) for ``duration`` [s] (0: until cleared)."""

    @abstractmethod
    def clear_wrench(self) -> None:
        """End the applied wrench now."""

    @property
    @abstractmethod
    def wrench_active(self) -> bool:
        """A wrench acts now (a lockstep clock then runs on, as while a skill runs)."""

    @abstractmethod
    def body_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] shape (3,) and quaternion (w, x, y, z) shape (4,) of body ``name``, base frame."""

    @abstractmethod
    def set_body_pose(self, name: str, position: np.ndarray, quat: np.ndarray) -> None:
        """Place a free body at ``position`` [m] shape (3,) with orientation ``quat`` (w, x, y, z), at rest."""

    @abstractmethod
    def snapshot_for_render(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A copy of what a picture needs, taken between ticks."""

    @abstractmethod
    def render(self, width: int, height: int, camera: str,
               snapshot: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> bytes:
        """A PNG of ``width`` x ``height`` pixels from ``camera`` ("": the free view) of ``snapshot``
        (None: one taken now)."""
