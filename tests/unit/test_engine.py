"""The skill engine in process (MuJoCo backend, no network): replacement without a gap, holds after
every kind of end, faults never leave the arm uncommanded."""

from __future__ import annotations

import numpy as np

from tests.unit.harness import Harness
from vilc.protocol import common_pb2, skill_pb2
from vilc.server.skills.base import Desired, FeedbackController, Space
from vilc.server.skills.build import SkillSpec
from vilc.server.skills.termination.compose import Never
from vilc.server.skills.trajectory.hold import Hold

Q1 = [0.3, -0.5, 0.2, -2.2, 0.1, 1.8, 0.6]


def _goto(q, duration=1.0, term=None):
    req = skill_pb2.SkillRequest(name="goto", min_jerk_joints=skill_pb2.MinJerkJoints(q_goal=q, duration=duration),
                                 joint_impedance=skill_pb2.JointImpedance())
    if term is not None:
        req.termination.CopyFrom(term)
    return req


def test_goto_joints_reaches_the_goal_and_the_idle_hold_keeps_it():
    h = Harness()
    sid = h.submit(_goto(Q1, 1.0))
    h.run(3000)
    st = h.last_status(sid)
    assert st.state == common_pb2.SKILL_DONE and st.reason == common_pb2.TERMINATION_TIME
    assert np.abs(h.state.q - Q1).max() < 1e-3
    cols = h.columns()
    assert cols["skill_id"][-1] == 0 and cols["skill_state"][-1] == common_pb2.SKILL_IDLE
    assert np.abs(cols["q_d"][-1] - Q1).max() < 1e-12  # holds the trajectory's end, not where it stopped


def test_a_new_skill_replaces_the_running_one_between_two_ticks():
    h = Harness()
    first = h.submit(_goto(Q1, 3.0))
    h.run(500)
    second = h.submit(_goto(list(h.desc.home), 2.0))
    h.run(10)
    cols = h.columns()
    ids = cols["skill_id"]
    switch = int(np.argmax(ids == second))
    assert ids[switch - 1] == first and np.all(ids[switch:] == second)
    assert np.all(np.diff(cols["seq"]) == 1)  # no tick missing around the swap
    assert h.last_status(first).state == common_pb2.SKILL_PREEMPTED
    # the command stays continuous: at most the torque-rate limit per tick
    assert np.abs(np.diff(cols["tau_c"], axis=0)).max() <= 1.0 + 1e-9


class _NaNController(FeedbackController):
    spaces = frozenset({Space.JOINT, Space.CARTESIAN})

    def torque(self, ctx, desired, imp, out):
        out.tau[:] = np.nan if ctx.t > 0.05 else 0.0


class _Raising(FeedbackController):
    def torque(self, ctx, desired, imp, out):
        raise ZeroDivisionError("oops")


def _spec(ctrl):
    return SkillSpec("bad", Hold(Space.JOINT), ctrl, Never(), [], frozenset(), False)


def test_a_nan_command_is_never_sent_the_arm_holds_and_the_skill_fails():
    h = Harness()
    q0 = h.state.q.copy()
    sid = h.engine.submit(_spec(_NaNController()))
    h.run(400)
    st = h.last_status(sid)
    assert st.state == common_pb2.SKILL_FAILED and st.reason == common_pb2.TERMINATION_NON_FINITE
    cols = h.columns()
    assert np.isfinite(cols["tau_c"]).all()
    assert cols["safety.non_finite"][-1] == 1
    assert np.abs(h.state.q - q0).max() < 1e-3


def test_a_raising_controller_is_replaced_by_a_hold():
    h = Harness()
    sid = h.engine.submit(_spec(_Raising()))
    h.run(50)
    st = h.last_status(sid)
    assert st.state == common_pb2.SKILL_FAILED and "ZeroDivisionError" in st.detail
    assert h.engine.current.id == 0


def test_stop_holds_where_the_arm_is():
    h = Harness()
    sid = h.submit(_goto(Q1, 2.0))
    h.run(700)
    ok, _ = h.engine.request_stop(sid)
    assert ok
    h.run(1)
    q_stop = h.state.q.copy()
    h.run(1000)
    assert h.last_status(sid).state == common_pb2.SKILL_STOPPED
    assert np.abs(h.state.q - q_stop).max() < 0.02  # stops near where it was, not at the goal
    assert np.abs(h.state.q - Q1).max() > 0.05
    ok, reason = h.engine.request_stop(99)
    assert not ok and "not running" in reason


def test_final_joints_termination_fires_only_after_the_trajectory():
    h = Harness()
    term = skill_pb2.Termination(final_joints=skill_pb2.FinalJoints(position_tolerance=5e-4))
    sid = h.submit(_goto(list(h.state.q), 1.0, term))  # goal == start: within tolerance from tick 0
    h.run(1200)
    st = h.last_status(sid)
    assert st.reason == common_pb2.TERMINATION_FINAL_JOINTS
    assert st.end_seq - st.start_seq >= 1000


def test_desired_defaults_are_independent():
    a, b = Desired(), Desired()
    a.q[0] = 1.0
    assert b.q[0] == 0.0
