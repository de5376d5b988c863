"""Time scalings s(t) in [0, 1] with their derivatives, shared by the timed generators."""

from __future__ import annotations


def min_jerk(t: float, duration: float) -> tuple[float, float, float]:
    """Minimum-jerk scaling: s = 10τ³ - 15τ⁴ + 6τ⁵, τ = t / T, clamped to [0, 1].

    Returns (s, ds/dt [1/s], d²s/dt² [1/s²]); velocity and acceleration are zero at both ends.
    """
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t >= duration:
        return 1.0, 0.0, 0.0
    tau = t / duration
    tau2 = tau * tau
    s = tau2 * tau * (10.0 - 15.0 * tau + 6.0 * tau2)
    ds = 30.0 * tau2 * (1.0 - 2.0 * tau + tau2) / duration
    dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * tau2) / (duration * duration)
    return s, ds, dds


def linear(t: float, duration: float) -> tuple[float, float, float]:
    """Constant-velocity scaling s = t / T, clamped to [0, 1]."""
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t >= duration:
        return 1.0, 0.0, 0.0
    return t / duration, 1.0 / duration, 0.0
