"""The clock an :class:`~vilc.client.arm.Arm` waits on.

:data:`WALL` — time passes by itself (a realtime server, or a lockstep one running freely): a
blocking call waits for states and statuses to arrive. A held lockstep clock
(:class:`vilc.client.sim.Stepper`, from ``Sim.lockstep(arm)``, which gives it to the arm with
:meth:`Arm.use_clock`) — time passes only when this client steps it: a blocking call steps the
simulation instead of waiting, so what it sees depends on the ticks alone.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Protocol


class Clock(Protocol):
    """What an Arm asks of its clock."""

    #: True for a held lockstep clock (time advances only by :meth:`advance`)
    held: bool
    #: ticks per step while an arm waits for a skill to end
    chunk: int

    def now(self, tick_s: float) -> float:
        """A time [s] to measure a wait by: wall time, or the robot time stepped so far."""
        ...

    def wait(self, cond: threading.Condition, seconds: float, ticks: int) -> Any:
        """With ``cond`` held: let time pass — wait on ``cond`` up to ``seconds`` [s], or step ``ticks``
        (releasing ``cond`` meanwhile). Returns the newest stepped state, or None."""
        ...

    def advance(self, seconds: float, ticks: int) -> Any:
        """Let ``seconds`` [s] (``ticks`` of a held clock) pass."""
        ...

    def follow(self, stream: Any) -> None:
        """Make every step wait for ``stream``'s newest message (a held clock; else nothing)."""
        ...

    def unfollow(self, stream: Any) -> None:
        """Stop waiting for ``stream``."""
        ...


class WallClock:
    """Time passes by itself."""

    held = False
    chunk = 0

    def now(self, tick_s: float) -> float:
        """The monotonic wall time [s]."""
        return time.monotonic()

    def wait(self, cond: threading.Condition, seconds: float, ticks: int) -> None:
        """Wait on ``cond`` (held) up to ``seconds`` [s]; ``ticks`` is a held clock's and unused here."""
        cond.wait(seconds)

    def advance(self, seconds: float, ticks: int) -> None:
        """Sleep ``seconds`` [s]: the server's own clock moves the robot meanwhile."""
        time.sleep(seconds)

    def follow(self, stream: Any) -> None:
        """Nothing: a free-running server takes stream messages when they arrive."""
        pass

    def unfollow(self, stream: Any) -> None:
        """Nothing (see :meth:`follow`)."""
        pass


#: the clock of every Arm outside ``Sim.lockstep``
WALL = WallClock()
