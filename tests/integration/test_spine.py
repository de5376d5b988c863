"""Server and client as separate processes over 127.0.0.1: moves, clocks, and every bad input refused
with its field while the server keeps running and the arm keeps holding."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from tests.conftest import JOINT_ATOL
from vilc.client import Arm, Refused
from vilc.protocol import codec, sim_pb2, skill_pb2, state_pb2
from vilc.tools.embedded import EmbeddedServer

TARGETS = [
    [0.3, -0.5, 0.2, -2.2, 0.1, 1.8, 0.6],
    [-0.4, -0.9, -0.3, -2.5, -0.2, 1.5, 1.1],
    [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
]


@pytest.fixture(scope="module")
def lockstep():
    with EmbeddedServer(clock="lockstep") as server:
        with Arm(connect=server.endpoint) as arm:
            yield server, arm


@pytest.mark.timeout(120)
def test_goto_joints_reaches_three_targets(lockstep):
    _, arm = lockstep
    for q in TARGETS:
        result = arm.goto_joints(q, duration=2.0)
        assert result.state == "done", result
        err = np.abs(arm.get_joints() - q).max()
        assert err < JOINT_ATOL, f"final error {err:.2e} rad to {q}"
        # the torque stayed inside the limits on every tick (from the state messages themselves)
        cols = arm.history(since_seq=result.start_seq, until_seq=result.end_seq)
        assert np.all(np.abs(cols["tau_c"]) <= [87, 87, 87, 87, 12, 12, 12])
        assert np.abs(np.diff(cols["tau_c"], axis=0)).max() <= 1.0 + 1e-9  # 1000 Nm/s at 1 kHz


@pytest.mark.timeout(120)
def test_lockstep_runs_a_5_s_move_in_under_2_s(lockstep):
    _, arm = lockstep
    start = arm.state.time
    t0 = time.monotonic()
    result = arm.goto_joints(TARGETS[0], duration=5.0, termination=None)
    wall = time.monotonic() - t0
    sim_time = result.time - start
    assert sim_time >= 5.0
    assert wall < 2.0, f"a {sim_time:.2f} s move took {wall:.2f} s of wall time"


@pytest.mark.timeout(120)
def test_after_a_reset_the_arm_reports_the_new_posture_at_once(lockstep):
    """sim.reset replies with the first state after the reset, and this process's Arm takes it: no
    stale pose right after (free-running clock), and no deadlock with the clock held."""
    server, arm = lockstep
    from vilc.client import Sim

    with Sim(connect=server.endpoint) as sim:
        arm.goto_joints(TARGETS[1], duration=1.0)
        home = sim.reset()
        np.testing.assert_allclose(arm.get_joints(), home.q, atol=1e-12)
        assert np.linalg.norm(arm.get_joints() - np.asarray(TARGETS[1])) > 0.5
        with sim.lockstep(arm) as clock:
            clock.step(5)
            seq = arm.state.seq
            again = sim.reset(TARGETS[0])
            assert again.seq == seq + 1  # the one tick that shows the reset
            np.testing.assert_allclose(arm.get_joints(), TARGETS[0], atol=1e-9)
            clock.step(3)
            assert arm.state.seq == seq + 4


def test_a_seeded_reset_repeats_an_episode_exactly(lockstep):
    """The same seeded episode, after a different number of ticks, gives the same numbers bit for bit
    (sensor noise restarted by the reset, skill time counted in ticks, the clock held through a long
    step), and another seed gives other noise."""
    server, arm = lockstep
    from vilc.client import Sim

    def episode(seed: int, ticks_before: int) -> tuple[np.ndarray, np.ndarray]:
        with sim.lockstep(arm) as clock:
            clock.step(ticks_before)
            sim.reset(TARGETS[0], seed=seed)
            skill = arm.goto_joints(TARGETS[2], duration=0.3, block=False)
            clock.step(300)
            cols = arm.history(since_seq=arm.state.seq - 299)
            arm.stop_skill(skill)
            clock.step(2)
        assert cols["seq"].size == 300
        return cols["tau_J"], cols["q"]

    with Sim(connect=server.endpoint) as sim:
        tau_a, q_a = episode(7, ticks_before=3)
        # a step longer than the clock's lease (2 s of wall time): the hold must outlast it. How many
        # ticks that is depends on the machine, so it is measured (the ticks before an episode do not
        # matter to it: that is what this test shows)
        with sim.lockstep(arm) as clock:
            clock.step(2000)  # (the first steps run slower: caches, the first states' subscribers)
            t0 = time.monotonic()
            clock.step(5000)
            rate = 5000 / (time.monotonic() - t0)
        t0 = time.monotonic()
        tau_b, q_b = episode(7, ticks_before=int(rate * 6.0) | 1)  # 6 s at that rate: three times the lease
        assert time.monotonic() - t0 > 2.0, "make the long step longer than the lease"
        tau_c, _ = episode(8, ticks_before=3)
    assert np.array_equal(tau_a, tau_b) and np.array_equal(q_a, q_b)
    assert not np.array_equal(tau_a, tau_c)  # the noise is the seed's
    with pytest.raises(ValueError, match="seed -1"):
        sim.reset(seed=-1)


@pytest.mark.timeout(120)
@pytest.mark.realtime
def test_realtime_state_stream_runs_at_1_khz():
    with EmbeddedServer(clock="realtime") as server, Arm(connect=server.endpoint) as arm:
        received = []
        arm.transport.subscribe(arm.keys.state, lambda payload: received.append(len(payload)))
        time.sleep(1.0)
        s0, t0, n0 = arm.state.seq, time.monotonic(), len(received)
        time.sleep(5.0)
        s1, t1, n1 = arm.state.seq, time.monotonic(), len(received)
        rate = (s1 - s0) / (t1 - t0)
        got = (n1 - n0) / (t1 - t0)
        # Paced by the wall clock: never faster than 1 kHz; a shared 2-core machine may make it
        # skip a few ticks (as the robot does), so slower is only a sanity bound (bench loop measures).
        assert 930.0 <= rate <= 1010.0, f"server ticks at {rate:.1f} Hz"
        assert got >= 0.97 * rate, f"client received {got:.1f} states/s of {rate:.1f} ticks/s"


# --------------------------------------------------------------------------- bad input


def _start(**fields) -> bytes:
    return codec.encode(skill_pb2.SkillCommand(start=skill_pb2.SkillRequest(**fields)))


def _joints(q, duration=1.0) -> bytes:
    return _start(min_jerk_joints=skill_pb2.MinJerkJoints(q_goal=q, duration=duration),
                  joint_impedance=skill_pb2.JointImpedance())


HOME = TARGETS[2]
BAD_SKILLS = {
    "wrong shape": (_joints(HOME[:6]), "start.min_jerk_joints.q_goal", "has 6 values; expected 7"),
    "nan": (_joints(HOME[:2] + [math.nan] + HOME[3:]), "start.min_jerk_joints.q_goal[2]", "not a finite number"),
    "inf": (_joints(HOME[:5] + [math.inf] + HOME[6:]), "start.min_jerk_joints.q_goal[5]", "not a finite number"),
    "outside limits": (_joints(HOME[:3] + [-3.5] + HOME[4:]), "start.min_jerk_joints.q_goal[3]", "below joint 4's limit"),
    "zero duration": (_joints(HOME, 0.0), "start.min_jerk_joints.duration", "not a positive duration"),
    "negative duration": (_joints(HOME, -1.0), "start.min_jerk_joints.duration", "not a positive duration"),
    # an unknown generator type (a field number this server does not know) leaves the oneof unset
    "unknown type": (codec.encode(skill_pb2.SkillCommand()) + b"\x12\x03" + b"\xea\x01\x00",
                     "start.trajectory", "is not set; set one of"),
    "wrong version": (skill_pb2.SkillCommand(protocol_version=7, stop=skill_pb2.StopSkill()).SerializeToString(),
                      "payload", "protocol_version 7 is not this side's version"),
    "garbage": (b"\xde\xad\xbe\xef" * 8, "payload", "vilc.SkillCommand"),
    "empty": (b"", "payload", "protocol_version is missing"),
    "no controller": (_start(min_jerk_joints=skill_pb2.MinJerkJoints(q_goal=HOME, duration=1.0)),
                      "start.controller", "is not set"),
    "incompatible": (_start(min_jerk_joints=skill_pb2.MinJerkJoints(q_goal=HOME, duration=1.0),
                            cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[500] * 6)),
                     "start.trajectory", "cannot follow"),
}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("case", sorted(BAD_SKILLS))
def test_bad_skill_request_is_refused_with_its_field(lockstep, case):
    _, arm = lockstep
    payload, field, reason = BAD_SKILLS[case]
    deadline = time.monotonic() + 10.0  # the arm at rest first (an earlier test may have left it settling)
    while np.abs(arm.state.dq).max() > 1e-3 and time.monotonic() < deadline:
        arm.wait_for_state(arm.state.seq + 10)
    q_before = arm.get_joints()
    with pytest.raises(Refused) as refused:
        arm.transport.query(arm.keys.skill, payload, 10.0)
    assert refused.value.field == field
    assert reason in refused.value.reason
    seq = arm.state.seq
    arm.wait_for_state(seq + 50)  # still ticking
    assert np.abs(arm.get_joints() - q_before).max() < 1e-3  # and holding


@pytest.mark.timeout(120)
def test_garbage_on_every_key_leaves_the_server_running(lockstep):
    server, arm = lockstep
    t = arm.transport
    q_before = arm.get_joints()
    refused0 = arm.state.safety["stream_refused"]
    garbage = b"\x08\x07\xff\xff\xff not protobuf"
    t.put(arm.keys.stream, garbage)
    t.put(arm.keys.state, garbage)  # someone else publishing on our key: clients count and drop it
    t.put(arm.keys.status, garbage)
    with pytest.raises(Refused, match="payload"):
        t.query(arm.keys.history, garbage, 10.0)
    for op in ("step", "reset", "apply_wrench", "render"):
        with pytest.raises(Refused) as refused:
            t.query(arm.keys.sim(op), garbage, 10.0)
        assert refused.value.field == "payload"
    mismatched = codec.encode(sim_pb2.SimRequest(reset=sim_pb2.SimReset()))
    with pytest.raises(Refused, match="reset request but was sent to sim/step"):
        t.query(arm.keys.sim("step"), mismatched, 10.0)
    t.query(arm.keys.info, garbage, 10.0)  # info takes no payload: answered regardless
    deadline = time.monotonic() + 5.0  # the count comes with a state, the notice on the status key: either first
    while (arm.state.safety["stream_refused"] == refused0 or not arm.notices) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert arm.state.safety["stream_refused"] == refused0 + 1
    assert arm.bad_messages >= 2
    assert any(n.field == "payload" for n in arm.notices)
    assert server.alive()
    arm.wait_for_state(arm.state.seq + 100)
    assert np.abs(arm.get_joints() - q_before).max() < 1e-3


@pytest.mark.timeout(120)
def test_history_refuses_a_negative_window(lockstep):
    _, arm = lockstep
    with pytest.raises(Refused, match="seconds"):
        arm.transport.query(arm.keys.history, codec.encode(state_pb2.HistoryRequest(seconds=-1.0)), 10.0)
