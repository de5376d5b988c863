"""Kernels of the trajectory generators' per-tick maths (:mod:`vilc.server.skills.trajectory`): the time
scalings, the pose interpolation (position along the scaling, orientation by the rotation exponential),
the joint interpolation, the hold and the playback's interpolation between two samples."""

from __future__ import annotations

import numpy as np

from vilc.server.kernels.linalg import exp3
from vilc.server.kernels.registry import inline, kernel, warmer

LINEAR, MIN_JERK = 0, 1


@inline
def scaling(t, duration, profile):
    """(s, ds/dt, d²s/dt²) of profiles.linear / profiles.min_jerk (the same expressions, so the same numbers)."""
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t >= duration:
        return 1.0, 0.0, 0.0
    if profile == LINEAR:
        return t / duration, 1.0 / duration, 0.0
    tau = t / duration
    tau2 = tau * tau
    s = tau2 * tau * (10.0 - 15.0 * tau + 6.0 * tau2)
    ds = 30.0 * tau2 * (1.0 - 2.0 * tau + tau2) / duration
    dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * tau2) / (duration * duration)
    return s, ds, dds


@inline
def rotate_exp(R0, w0, w1, w2, E, out):
    """out = R0 exp(S(w)); E (3, 3) scratch."""
    exp3(w0, w1, w2, E)
    for i in range(3):
        for j in range(3):
            out[i, j] = R0[i, 0] * E[0, j] + R0[i, 1] * E[1, j] + R0[i, 2] * E[2, j]


@kernel
def pose_interpolation(t, duration, profile, p0, dp, R0, omega_body, omega_world, position, rotation, twist, accel, E):
    """p = p0 + s dp, R = R0 exp(s omega_body), v = ds dp, w = ds omega_world, and the accelerations."""
    s, ds, dds = scaling(t, duration, profile)
    for i in range(3):
        position[i] = dp[i] * s + p0[i]
        twist[i] = dp[i] * ds
        twist[3 + i] = omega_world[i] * ds
        accel[i] = dp[i] * dds
        accel[3 + i] = omega_world[i] * dds
    rotate_exp(R0, omega_body[0] * s, omega_body[1] * s, omega_body[2] * s, E, rotation)


@kernel
def joint_interpolation(t, duration, profile, q0, delta, q, dq, ddq):
    """q = q0 + s delta, dq = ds delta, ddq = dds delta."""
    s, ds, dds = scaling(t, duration, profile)
    for i in range(q0.shape[0]):
        q[i] = delta[i] * s + q0[i]
        dq[i] = delta[i] * ds
        ddq[i] = delta[i] * dds


@kernel
def hold(q_hold, p_hold, R_hold, q, dq, ddq, position, rotation, twist, accel):
    """The held joints and pose, zero velocities and accelerations."""
    for i in range(q.shape[0]):
        q[i] = q_hold[i]
        dq[i] = 0.0
        ddq[i] = 0.0
    for i in range(3):
        position[i] = p_hold[i]
        for j in range(3):
            rotation[i, j] = R_hold[i, j]
    for i in range(6):
        twist[i] = 0.0
        accel[i] = 0.0


@kernel
def sample_interpolation(positions, rotations, omega, i, a, position, rotation, E):
    """Between samples i and i + 1: p = p_i + a (p_i+1 - p_i), R = R_i exp(a omega_i)."""
    for j in range(3):
        position[j] = positions[i, j] + a * (positions[i + 1, j] - positions[i, j])
    rotate_exp(rotations[i], omega[i, 0] * a, omega[i, 1] * a, omega[i, 2] * a, E, rotation)


@warmer
def _warm() -> None:
    z3, z6, z7 = np.zeros(3), np.zeros(6), np.zeros(7)
    pose_interpolation(0.5, 1.0, MIN_JERK, z3, z3, np.eye(3), z3, z3, np.zeros(3), np.eye(3), np.zeros(6),
                       np.zeros(6), np.zeros((3, 3)))
    joint_interpolation(0.5, 1.0, MIN_JERK, z7, z7, np.zeros(7), np.zeros(7), np.zeros(7))
    hold(z7, z3, np.eye(3), np.zeros(7), np.zeros(7), np.zeros(7), np.zeros(3), np.eye(3), z6.copy(), z6.copy())
    sample_interpolation(np.zeros((2, 3)), np.zeros((2, 3, 3)), np.zeros((1, 3)), 0, 0.5, np.zeros(3), np.eye(3),
                         np.zeros((3, 3)))
