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

The package: :mod:`.libs` (the two bindings, imported on demand), :mod:`.dynamics` (libfranka's
Model per library), :mod:`.gripper` (the hand's client and worker process), :mod:`.arm` (what
both arms share), :mod:`.fr3`, :mod:`.panda`.
"""

from __future__ import annotations

from vilc.server.backends.base import Backend
from vilc.server.backends.libfranka.arm import Control
from vilc.server.backends.libfranka.dynamics import EARTH_GRAVITY
from vilc.server.backends.libfranka.fr3 import LibfrankaBackend
from vilc.server.backends.libfranka.gripper import LibfrankaGripper, gripper_worker
from vilc.server.backends.libfranka.libs import REALTIME, import_panda_py, import_pylibfranka
from vilc.server.backends.libfranka.panda import PandaBackend
from vilc.server.config import ServerConfig
from vilc.server.description import RobotDescription
from vilc.server.errors import ConfigError

__all__ = ["EARTH_GRAVITY", "REALTIME", "Control", "LibfrankaBackend", "LibfrankaGripper", "PandaBackend", "gripper_worker",
           "import_panda_py", "import_pylibfranka", "make_libfranka_backend"]


def make_libfranka_backend(desc: RobotDescription, config: ServerConfig) -> Backend:
    """The real arm named by ``config.robot_model``: FR3 (pylibfranka) or Panda (panda-python)."""
    if config.robot_model == "fr3":
        return LibfrankaBackend(desc, config)
    if config.robot_model == "panda":
        return PandaBackend(desc, config)
    raise ConfigError(f"robot_model: the libfranka backend drives fr3 or panda, not {config.robot_model!r}")
