"""The parts of a skill and the values that flow between them in one tick.

A skill = :class:`TrajectoryGenerator` → :class:`FeedbackController` → :class:`TerminationHandler`.
Each part is *pure*: its outputs are a function of the tick's inputs (:class:`TickContext`: the
measured state, the robot model, the newest stream sample, the skill time) and of parameters fixed
when the skill was built — no I/O, no Zenoh, no clock — so parts can be unit-tested and replayed
from a recording. Parts write into preallocated outputs (:class:`Desired`, :class:`Impedance`,
:class:`Command`) instead of returning new arrays; ``start`` captures initial conditions once.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from vilc.protocol import common_pb2
from vilc.server.backends.base import RobotState
from vilc.server.model import RobotModel


class Space(IntEnum):
    JOINT = 0
    CARTESIAN = 1


@dataclass
class StreamSample:
    """One validated stream message, as numpy (fields the message did not carry are None)."""

    skill_id: int
    sender: int
    seq: int
    sent_time: float
    position: np.ndarray | None = None  # [m] (3,)
    rotation: np.ndarray | None = None  # (3, 3)
    twist: np.ndarray | None = None  # (6,)
    q: np.ndarray | None = None  # (7,)
    dq: np.ndarray | None = None
    stiffness: np.ndarray | None = None  # (6, 6)
    damping: np.ndarray | None = None  # (6, 6)
    stiffness_diagonal: bool = True
    tau: np.ndarray | None = None
    pose_offset: np.ndarray | None = None  # [m] (3,), on the desired position
    used: bool = False  # set by the first tick that reads it


@dataclass
class TickContext:
    """Inputs of one tick, shared by the three parts of the running skill."""

    state: RobotState
    model: RobotModel
    t: float = 0.0  # time since the skill started [s]
    dt: float = 0.001  # tick period [s]
    seq: int = 0
    stream: StreamSample | None = None  # newest stream sample for this skill (None: none yet)
    stream_age: float = np.inf  # [s] of robot time since the newest stream sample arrived


def _nan(*shape: int) -> np.ndarray:
    return np.full(shape, np.nan)


@dataclass
class Desired:
    """A trajectory generator's output. Joint generators fill q/dq/ddq, pose generators the rest."""

    space: Space = Space.JOINT
    q: np.ndarray = field(default_factory=lambda: np.zeros(7))  # [rad]
    dq: np.ndarray = field(default_factory=lambda: np.zeros(7))
    ddq: np.ndarray = field(default_factory=lambda: np.zeros(7))
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [m]
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    twist: np.ndarray = field(default_factory=lambda: np.zeros(6))  # (v, w)
    accel: np.ndarray = field(default_factory=lambda: np.zeros(6))
    #: translational stiffness requested by the trajectory itself (playback profiles), NaN: none
    stiffness: np.ndarray = field(default_factory=lambda: _nan(3))
    finished: bool = False  # the generator reached its end (t >= duration)
    goal_q: np.ndarray | None = None  # for final-joints termination
    goal_position: np.ndarray | None = None  # for final-pose termination
    goal_rotation: np.ndarray | None = None


@dataclass
class Impedance:
    """Cartesian (6x6, base frame, translation first) and joint (diagonal) impedance of one tick."""

    K: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))  # [N/m, Nm/rad]
    D: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))  # [Ns/m, Nms/rad]
    diagonal: bool = True
    derive_damping: bool = True  # D follows from K after the safety layer has bounded K
    K_q: np.ndarray = field(default_factory=lambda: np.zeros(7))  # [Nm/rad]
    D_q: np.ndarray = field(default_factory=lambda: np.zeros(7))
    #: for Theorem 1's rise-rate bound: damping ratio and mass per axis
    zeta: np.ndarray = field(default_factory=lambda: np.ones(6))
    mass: np.ndarray = field(default_factory=lambda: np.ones(6))
    #: set by a learned-impedance controller on a tick whose model output was unusable (counted)
    model_fault: bool = False


@dataclass
class Command:
    """A controller's output."""

    tau: np.ndarray = field(default_factory=lambda: np.zeros(7))  # [Nm], gravity excluded
    wrench: np.ndarray = field(default_factory=lambda: np.zeros(6))  # h_c [N, Nm] (Cartesian controllers)
    coriolis_wrench: np.ndarray = field(default_factory=lambda: np.zeros(6))  # Jbar^T C dq - Lambda Jdot dq
    pose_error_clipped: bool = False  # the Cartesian law clipped its pose error this tick (a far target)


@dataclass(frozen=True)
class Capabilities:
    """What a part declares to the engine and the safety layer (read, never probed with ``getattr``).

    A part class sets ``caps`` once; a part whose capabilities follow from its parameters (a
    Cartesian impedance with streamed stiffness) sets its own in ``__init__``."""

    #: its K, D [N/m, Nm/rad; Ns/m, Nms/rad] are Cartesian: the safety layer bounds them every tick
    cartesian: bool = False
    #: its stiffness varies while it runs: Theorem 1's bound on how fast it may rise applies
    varying: bool = False
    #: the stability guard's floor (Theorem 1's condition 1) applies too (only with ``varying``)
    guarded: bool = False
    #: it evaluates a model every tick and reports its time in ``model_ns`` [ns] (telemetry column)
    model_timing: bool = False


@dataclass(frozen=True)
class Ending:
    """Why a termination handler fired."""

    reason: common_pb2.TerminationReason
    detail: str


class TrajectoryGenerator(ABC):
    space: Space = Space.CARTESIAN
    #: length of a timed trajectory [s] (None: runs until terminated, e.g. streams)
    duration: float | None = None
    #: stream fields this generator reads
    stream_fields: frozenset[str] = frozenset()
    caps: Capabilities = Capabilities()
    #: the goal pose known when the skill is built: position [m] shape (3,), rotation shape (3, 3);
    #: None when it depends on where the skill starts
    goal: tuple[np.ndarray, np.ndarray] | None = None

    def follow(self, spaces: frozenset[Space]) -> bool:
        """Can a controller that follows targets in ``spaces`` follow this generator? A generator
        that can give either kind (a hold) settles its space here."""
        return self.space in spaces

    def outside(self, lower: np.ndarray, upper: np.ndarray) -> tuple[str, str] | None:
        """The first target known when built that lies outside the box [lower, upper] [m], shape (3,)
        each, as (field under the generator's message, reason); None when all are inside."""
        if self.goal is not None and not np.all((self.goal[0] >= lower) & (self.goal[0] <= upper)):
            return "goal.position", f"{np.round(self.goal[0], 4).tolist()} is outside the skill's virtual walls"
        return None

    def start(self, ctx: TickContext) -> None:
        """Capture initial conditions (the state the skill starts from)."""

    @abstractmethod
    def step(self, ctx: TickContext, out: Desired) -> None:
        """Write this tick's desired motion (``ctx.t`` [s] since the skill started) into ``out``."""


class FeedbackController(ABC):
    #: the generator spaces this controller can follow
    spaces: frozenset[Space] = frozenset({Space.JOINT, Space.CARTESIAN})
    stream_fields: frozenset[str] = frozenset()
    caps: Capabilities = Capabilities()
    #: with ``caps.model_timing``: how long its model took this tick [ns]
    model_ns: int = 0

    def hold(self, imp: Impedance) -> FeedbackController | None:
        """The controller that holds the arm after this one ended normally, given the last tick's
        bounded impedance ``imp``; None: the server's default joint hold. A hold that follows
        Cartesian targets holds the pose, else the joints."""
        return None

    def start(self, ctx: TickContext) -> None:
        """Capture initial conditions."""

    def impedance(self, ctx: TickContext, desired: Desired, out: Impedance) -> None:
        """Phase 1: the impedance this tick asks for (before the safety layer bounds it)."""

    def damping(self, ctx: TickContext, out: Impedance) -> None:
        """Phase 2: damping from the bounded stiffness when ``out.derive_damping``."""

    @abstractmethod
    def torque(self, ctx: TickContext, desired: Desired, imp: Impedance, out: Command) -> None:
        """Phase 3: the command for the bounded impedance."""


class TerminationHandler(ABC):
    stream_fields: frozenset[str] = frozenset()

    def start(self, ctx: TickContext, generator: TrajectoryGenerator) -> None:
        """Capture initial conditions; may read the generator's duration and goal."""

    @abstractmethod
    def check(self, ctx: TickContext, desired: Desired, command: Command) -> Ending | None:
        """An Ending when the skill should end this tick, else None (after the controller's command)."""


# Which SkillState a termination reason leads to.
FAILED_REASONS = frozenset(
    {common_pb2.TERMINATION_NON_FINITE, common_pb2.TERMINATION_JOINT_LIMIT, common_pb2.TERMINATION_ROBOT_ERROR}
)
#: reasons after which the arm holds the *desired* end of the trajectory (else: where it is)
HOLD_DESIRED_REASONS = frozenset(
    {
        common_pb2.TERMINATION_TIME,
        common_pb2.TERMINATION_FINAL_JOINTS,
        common_pb2.TERMINATION_FINAL_POSE,
        common_pb2.TERMINATION_TRAJECTORY_END,
    }
)
