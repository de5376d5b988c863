"""The drawing maths of ``vilc view``: the stiffness ellipsoid from K's eigen-decomposition, the force
arrow, the operator's rate-limited target, the plots' window."""

from __future__ import annotations

import numpy as np
import pytest

from vilc.protocol import geometry
from vilc.tools.view import drawing
from vilc.tools.view.live import WALLS, step_towards


def _spd(rng, eig) -> np.ndarray:
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return Q @ np.diag(eig) @ Q.T


def test_ellipsoid_axes_are_K_eigenvectors_with_lengths_from_the_eigenvalues(rng):
    for _ in range(50):
        eig = rng.uniform(100.0, 3000.0, 3)  # all above the drawn minimum (3 mm: 38 N/m)
        Kt = _spd(rng, eig)
        K = np.zeros((6, 6))
        K[:3, :3], K[3:, 3:] = Kt, np.diag([30.0, 40.0, 50.0])
        e = drawing.stiffness_ellipsoid(K.ravel())
        np.testing.assert_allclose(e.eigenvalues, np.sort(eig), rtol=1e-9)
        for i in range(3):  # K_t a_i = λ_i a_i: each semi-axis lies along an eigenvector
            np.testing.assert_allclose(Kt @ e.axes[:, i], e.eigenvalues[i] * e.axes[:, i], atol=1e-8 * eig.max())
        np.testing.assert_allclose(e.axes.T @ e.axes, np.eye(3), atol=1e-12)
        assert np.linalg.det(e.axes) == pytest.approx(1.0)  # a rotation: the drawn node's quaternion exists
        np.testing.assert_allclose(e.lengths, np.sort(eig) * drawing.ELLIPSOID_M_PER_N_PER_M)
        # the drawn node (unit sphere, scaled by the lengths, turned by wxyz) is K_t's ellipsoid: its
        # matrix R diag(l) Rᵀ is K_t times the scale
        R = geometry.quat_to_matrix(e.wxyz)
        np.testing.assert_allclose(R @ np.diag(e.lengths) @ R.T, Kt * drawing.ELLIPSOID_M_PER_N_PER_M, atol=1e-9)


def test_ellipsoid_of_a_diagonal_stiffness_and_of_none():
    e = drawing.stiffness_ellipsoid(np.diag([200.0, 800.0, 2000.0, 30, 30, 30]))
    np.testing.assert_allclose(e.lengths, np.array([200.0, 800.0, 2000.0]) * drawing.ELLIPSOID_M_PER_N_PER_M)
    np.testing.assert_allclose(np.abs(e.axes), np.eye(3), atol=1e-12)
    zero = drawing.stiffness_ellipsoid(np.zeros(36))  # a joint-space skill: no Cartesian stiffness
    np.testing.assert_allclose(zero.lengths, drawing.ELLIPSOID_MIN_AXIS_M)
    with pytest.raises(ValueError, match="K: expected a 6x6 or 3x3"):
        drawing.stiffness_ellipsoid(np.zeros(7))


def _row(T=np.eye(4), Td=None, f=(0.0, 0.0, 0.0)) -> dict:
    return {"O_T_EE": geometry.to_column_major(T), "O_T_EE_d": np.full(16, np.nan) if Td is None else
            geometry.to_column_major(Td), "O_F_ext_hat_K": np.array([*f, 0, 0, 0], float),
            "K": np.diag([100.0, 200.0, 300.0, 1, 1, 1]).ravel(), "time": 0.0}


def test_the_force_arrow_points_the_way_the_arm_is_pushed():
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.1, 0.3)
    # libfranka's sign: the arm pressing down on a table (it exerts -z) is pushed up (+z) by it
    arrow = drawing.wrench_arrow(_row(T, f=(0.0, 0.0, -10.0)))
    np.testing.assert_allclose(arrow[0], T[:3, 3])
    np.testing.assert_allclose(arrow[1] - arrow[0], [0, 0, 10.0 * drawing.ARROW_M_PER_N])


def test_tracking_error_and_stiffness_of_a_row():
    T, Td = np.eye(4), np.eye(4)
    Td[:3, 3] = (0.003, 0.004, 0.0)
    assert drawing.tracking_error(_row(T, Td)) == pytest.approx(0.005)
    assert np.isnan(drawing.tracking_error(_row(T)))  # joint space: no desired pose
    np.testing.assert_allclose(drawing.translational_stiffness(_row()), [100, 200, 300])


def test_plots_keep_the_window_and_survive_overflow():
    p = drawing.Plots(window_s=1.0, capacity=100)
    for i in range(1000):
        row = _row(f=(0.0, 0.0, float(i)))
        row["time"] = i * 0.01
        p.add(row)
    t, v = p.series()
    assert t[-1] == 0.0 and t[0] >= -1.0 - 1e-9 and t.size > 40
    assert v[-1, 0] == pytest.approx(999.0)  # |f| of the newest row
    np.testing.assert_allclose(v[-1, 1:4], [100, 200, 300])


def test_the_operator_target_moves_at_most_its_speed_and_stays_inside_the_walls():
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.0, 0.4)
    goal = np.eye(4)
    goal[:3, 3] = (0.5, 0.0, -1.0)  # below the table: beyond the lower wall
    goal[:3, :3] = geometry.quat_to_matrix([np.cos(0.5), np.sin(0.5), 0, 0])  # 1 rad about x
    out = step_towards(T, goal, 0.01, 0.1)
    assert np.linalg.norm(out[:3, 3] - T[:3, 3]) == pytest.approx(0.01)
    angle = np.linalg.norm(geometry.rotation_log(T[:3, :3].T @ out[:3, :3]))
    assert angle == pytest.approx(0.1, abs=1e-9)
    for _ in range(200):
        out = step_towards(out, goal, 0.01, 0.1)
    assert out[2, 3] == pytest.approx(WALLS[0][2])  # reached the wall, not the goal
    np.testing.assert_allclose(out[:3, :3], goal[:3, :3], atol=1e-9)
