"""The Duplo press fit's physics, measured in-process (no network): the contact force along a slow push
and in a push at the experiment's pace. The contact model was made cheaper (condim, solver, physics
step; server/backends/duplo.py); these figures were measured with the model before that change
(condim 4, Newton, two 0.5 ms steps per tick) and must stay within 10 %."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from vilc.protocol import common_pb2, geometry, skill_pb2
from vilc.server import config as config_mod
from vilc.server import kernels
from vilc.server import description
from vilc.server.backends.duplo import GEOMETRY as G
from vilc.server.backends.duplo import add_duplo
from vilc.server.backends.mujoco import MujocoBackend
from vilc.server.skills import build
from vilc.server.skills.engine import Engine
from vilc.server.telemetry import Telemetry

RTOL = 0.10
# contact force [N] on the held brick along a slow push (the goal 4 mm/s down, 800 N/m), at 3, 2, 1
# and 0.2 mm before it is seated: measured with the contact model before it was made cheaper
SLOW_PUSH_N = {3.0: 6.19, 2.0: 9.46, 1.0: 11.29, 0.2: 12.40}
# a push at the experiment's pace (the goal 4 cm down in 1 s, 800 N/m), with the same old model: the
# peak of the estimated contact force (what the experiment reports) [N], the contact's impulse over
# the 20 ms around seating [N s], and the time from the goal's start to seated within 0.2 mm [s].
# (The one-tick spike of the true force as the brick bottoms out is the stiff contact's discretisation,
# not physics: it reads 43 N with 0.5 ms steps, 57 N with 1 ms, for the same impulse.)
FAST_PUSH_PEAK_N = 30.25
FAST_PUSH_IMPULSE_NS = 0.474
FAST_PUSH_SEATED_S = 1.023


class PressRig:
    """The Duplo scene's arm under a Cartesian impedance skill, stepped here; noise off."""

    def __init__(self) -> None:
        cfg = config_mod.load(overrides=[{"mujoco": {"scene": "duplo", "noise": {"tau_J_std": 0.0, "q_std": 0.0,
                                                                               "dq_std": 0.0}}}])
        cfg.mujoco.gripper_width = min(cfg.mujoco.gripper_width, G.grip_width)  # as the server does
        kernels.configure(cfg.kernels)  # as the server does, before anything of the tick is built
        desc = description.panda()
        self.backend = MujocoBackend(desc, cfg, add_duplo)
        model = self.backend.make_model(cfg.mujoco.gripper_width)
        self.engine = Engine(desc, model, cfg, Telemetry(10.0, cfg.tick_s), lambda status: None)
        self.ctx = build.BuildContext(desc, cfg)
        self.engine.start(self.backend.start())
        self.held = self.backend.m.body("brick_held").id

    def contact_fz(self) -> float:
        """Upward contact force on the held brick [N], world z."""
        m, d = self.backend.m, self.backend.d
        f = np.zeros(6)
        fz = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            if self.held in (b1, b2):
                mujoco.mj_contactForce(m, d, i, f)
                fz += (c.frame.reshape(3, 3).T @ f[:3])[2] * (1.0 if b2 == self.held else -1.0)
        return fz

    def push(self, position, duration: float, k: float, ticks: int) -> np.ndarray:
        """A linear move of the TCP to ``position`` [m] (hand down); (ticks, 3): depth left [m], contact
        force [N], estimated contact force (|O_F_ext_hat_K| translational) [N]."""
        req = skill_pb2.SkillRequest(name="push", cartesian_impedance=skill_pb2.CartesianImpedance(
            stiffness=[k] * 3 + [200.0] * 3, damping_ratio=1.0))
        quat = geometry.matrix_to_quat(np.diag([1.0, -1.0, -1.0]))
        req.linear_pose.CopyFrom(skill_pb2.LinearPose(goal=common_pb2.Pose(position=list(position),
                                                                            quaternion=list(quat)), duration=duration))
        self.engine.submit(build.build(req, self.ctx))
        out = np.empty((ticks, 3))
        b = self.backend
        for i in range(ticks):
            b.write(self.engine.tick(b.read()))
            out[i] = (b.d.xpos[self.held][2] - G.base_top, self.contact_fz(),
                      np.linalg.norm(b.state.O_F_ext_hat_K[:3]))
        return out


def _above_the_seat() -> PressRig:
    rig = PressRig()
    rig.push(G.seated_tcp + [0.0, 0.0, 0.010], 3.0, 2500.0, 3500)
    return rig


@pytest.mark.timeout(600)  # a sanity bound: ~10 s of CPU, but the shared machine may be 20x oversubscribed
def test_a_slow_push_meets_the_press_fits_forces():
    r = _above_the_seat().push(G.seated_tcp - [0.0, 0.0, 0.030], 10.0, 800.0, 10000)
    depth, force, _ = r.T
    assert depth[-1] < 0.2e-3  # seated
    for mm, expected in SLOW_PUSH_N.items():
        i = int(np.argmax(depth <= mm * 1e-3))
        assert force[i] == pytest.approx(expected, rel=RTOL), f"{mm} mm before seated"


@pytest.mark.timeout(600)  # a sanity bound: ~10 s of CPU, but the shared machine may be 20x oversubscribed
def test_a_push_at_the_experiments_pace_peaks_and_seats_as_before():
    r = _above_the_seat().push(G.seated_tcp - [0.0, 0.0, 0.030], 1.0, 800.0, 2000)
    depth, force, estimate = r.T
    seated = depth <= 0.2e-3
    assert seated.any()
    at = int(np.argmax(seated))
    assert at * 1e-3 == pytest.approx(FAST_PUSH_SEATED_S, rel=RTOL)
    assert float(estimate.max()) == pytest.approx(FAST_PUSH_PEAK_N, rel=RTOL)
    assert float(force[at - 10 : at + 10].sum() * 1e-3) == pytest.approx(FAST_PUSH_IMPULSE_NS, rel=RTOL)
