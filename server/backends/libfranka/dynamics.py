"""libfranka's Model, per library: the mass, Coriolis, gravity and Jacobian calls in one shape."""

from __future__ import annotations

from typing import Any

#: gravity of the base frame, for robots that leave RobotState.O_ddP_O at zero (franky-sim does)
EARTH_GRAVITY = [0.0, 0.0, -9.81]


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
        g_tau: list[float] = self.model.gravity(raw)
        return g_tau


class _PandaDynamics:
    """panda-python's Model (libfranka 0.9): frames are explicit, gravity takes the earth's vector."""

    def __init__(self, model: Any, end_effector: Any) -> None:
        self.model = model
        self.ee = end_effector
        self.mass = model.mass
        self.coriolis = model.coriolis

    def zero_jacobian(self, raw: Any) -> list[float]:
        J: list[float] = self.model.zero_jacobian(self.ee, raw)
        return J

    def gravity(self, raw: Any) -> list[float]:
        g_tau: list[float] = self.model.gravity(raw, EARTH_GRAVITY)
        return g_tau
