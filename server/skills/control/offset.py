"""A pose offset on the generator's target (VICES's other half), streamed or given by a policy: its
newest value is followed at a bounded speed (``safety.max_offset_speed``), so that no message or
policy output steps the target — in the Duplo task, an offset of about 3 cm set at once, before the
brick touched, threw it onto the studs at 100-160 N."""

from __future__ import annotations

import math

import numpy as np


class OffsetRamp:
    """The offset [m] (3,) applied this tick: moves toward the newest one by at most ``max_speed * dt``
    per tick (along the straight line), from zero when the skill starts."""

    def __init__(self, max_speed: float, dt: float) -> None:
        self.step = max_speed * dt  # [m] per tick
        self.value = np.zeros(3)
        self._d = np.zeros(3)

    @classmethod
    def default(cls) -> "OffsetRamp":
        """The configuration's default speed on a 1 kHz tick (for parts built outside a skill request)."""
        from vilc.server.config import SafetyConfig

        return cls(SafetyConfig().max_offset_speed, 0.001)

    def follow(self, target: np.ndarray) -> np.ndarray:
        """The offset for this tick, given the newest target offset (3,) [m] (a reused buffer)."""
        d = np.subtract(target, self.value, out=self._d)
        n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        if n > self.step:
            d *= self.step / n
            self.value += d
        else:
            self.value[:] = target
        return self.value
