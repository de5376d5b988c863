"""A virtual operator for kinaesthetic teaching: a hand that pulls the end effector along a
human-like path with a spring-damper (the arm is in guide mode, gravity compensated only).

Human-like, as the thesis's demonstrations were ("oscillatory", §5.1): the path approaches a point
above the seat along a minimum-jerk curve with an uneven pace, hesitates on the way, descends onto
the studs and presses the brick home; the hand trembles (a few band-limited sines, 6–11 Hz, under a
millimetre) and its grip is soft (a lightly damped spring), so the arm overshoots and wobbles.
Everything is drawn from a seeded generator: the same seed gives the same demonstration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin  # rotation maths only (log/exp maps)


@dataclass(frozen=True)
class OperatorConfig:
    duration_s: float = 8.0  # Table 5.1
    rate_hz: float = 100.0  # the operator updates its force (and the demonstration is sampled) at this rate
    k_pos: float = 350.0  # [N/m] how hard the hand pulls towards the path while it travels
    d_pos: float = 12.0  # [Ns/m] (lightly damped: the arm wobbles along)
    k_rot: float = 6.0  # [Nm/rad]
    d_rot: float = 0.25  # [Nms/rad]
    # near the seat a person stiffens the arm and steadies the hand, as humans do for precise work
    k_pos_fine: float = 900.0
    d_pos_fine: float = 60.0
    k_rot_fine: float = 15.0
    d_rot_fine: float = 0.8
    tremor_fine: float = 0.25  # tremor scale near the seat
    press_n: float = 25.0  # [N] the final push that seats the brick
    tremor_m: float = 6e-4  # amplitude of the tremor per axis [m]
    approach_height: float = 0.035  # [m] above the seat before descending


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


class HumanPath:
    """Where the operator's hand wants the end effector at time t (position, rotation, press force)."""

    def __init__(self, rng: np.random.Generator, start_p: np.ndarray, start_R: np.ndarray, goal_p: np.ndarray,
                 goal_R: np.ndarray, cfg: OperatorConfig) -> None:
        self.cfg = cfg
        self.p0, self.R0 = np.asarray(start_p, float), np.asarray(start_R, float)
        self.goal_p, self.goal_R = np.asarray(goal_p, float), np.asarray(goal_R, float)
        self.above = self.goal_p + np.array([0.0, 0.0, cfg.approach_height])
        T = cfg.duration_s
        # phases: approach (with a hesitation inside), settle above the seat, descend, press
        self.t_approach = T * rng.uniform(0.42, 0.52)
        self.t_settle = self.t_approach + T * rng.uniform(0.05, 0.09)
        self.t_descend = self.t_settle + T * rng.uniform(0.12, 0.17)
        self.t_hesitate = self.t_approach * rng.uniform(0.35, 0.6)
        self.hesitation = T * rng.uniform(0.04, 0.08)
        # a curved approach: a via point off the straight line
        mid = 0.5 * (self.p0 + self.above)
        self.via = mid + np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.04, 0.04), rng.uniform(0.0, 0.05)])
        self.omega = pin.log3(self.R0.T @ self.goal_R)
        self.freqs = rng.uniform(6.0, 11.0, size=(3, 3))
        self.phases = rng.uniform(0, 2 * np.pi, size=(3, 3))
        self.amps = cfg.tremor_m * rng.uniform(0.3, 1.0, size=(3, 3)) / 3

    def _approach_progress(self, t: float) -> float:
        """Progress in [0, 1] along the approach, holding still during the hesitation."""
        if t < self.t_hesitate:
            tt = t
        elif t < self.t_hesitate + self.hesitation:
            tt = self.t_hesitate
        else:
            tt = t - self.hesitation
        return _min_jerk(tt / (self.t_approach - self.hesitation))

    def target(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        s = self._approach_progress(t)
        # quadratic Bezier through the via point
        p = (1 - s) ** 2 * self.p0 + 2 * (1 - s) * s * self.via + s**2 * self.above
        R = self.R0 @ pin.exp3(self.omega * min(1.0, s * 1.15))  # orientation aligned a little early
        press = 0.0
        if t >= self.t_settle:
            d = _min_jerk((t - self.t_settle) / (self.t_descend - self.t_settle))
            p = self.above + d * (self.goal_p - self.above)
            R = self.goal_R
        if t >= self.t_descend:
            press = self.cfg.press_n * _min_jerk((t - self.t_descend) / 0.6)
        tremor = (self.amps * np.sin(2 * np.pi * self.freqs * t + self.phases)).sum(axis=1)
        if t >= self.t_approach:
            tremor *= self.cfg.tremor_fine
        return p + tremor, R, press

    def fine(self, t: float) -> float:
        """0 while travelling, 1 near the seat (a smooth ramp over the settling phase)."""
        return _min_jerk((t - self.t_approach) / max(1e-6, self.t_settle - self.t_approach))


class VirtualOperator:
    def __init__(self, path: HumanPath, cfg: OperatorConfig) -> None:
        self.path = path
        self.cfg = cfg

    def wrench(self, t: float, O_T_EE: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """The wrench (f, m) the hand exerts on the end effector, base frame [N, Nm]."""
        cfg = self.cfg
        p_d, R_d, press = self.path.target(t)
        p, R = O_T_EE[:3, 3], O_T_EE[:3, :3]
        a = self.path.fine(t)
        k, d = (1 - a) * cfg.k_pos + a * cfg.k_pos_fine, (1 - a) * cfg.d_pos + a * cfg.d_pos_fine
        kr, dr = (1 - a) * cfg.k_rot + a * cfg.k_rot_fine, (1 - a) * cfg.d_rot + a * cfg.d_rot_fine
        f = k * (p_d - p) - d * twist[:3]
        f[2] -= press
        m = kr * (R @ pin.log3(R.T @ R_d)) - dr * twist[3:]
        return np.concatenate([f, m])
