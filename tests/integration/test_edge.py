"""The hostile-input probe of issue 11, replayed against a server process over 127.0.0.1: each finding
now gets a refusal or a clip, every query an answer, and the server keeps ticking and holding."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from vilc.client import Arm, Refused, Sim
from vilc.client.errors import Timeout
from vilc.protocol import codec, common_pb2, limits, skill_pb2, state_pb2, stream_pb2
from vilc.tools.embedded import EmbeddedServer

U64 = (1 << 64) - 1
HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
K_TRANS = 800.0


@pytest.fixture(scope="module")
def rig():
    with EmbeddedServer(clock="lockstep") as server:
        with Arm(connect=server.endpoint) as arm, Sim(connect=server.endpoint) as sim:
            yield server, arm, sim


@pytest.fixture(autouse=True)
def home(rig):
    rig[2].reset()
    yield


def _raw(arm: Arm, skill_id: int, seq: int, position, quaternion, sender: int) -> None:
    """A stream message as an attacker would send it (each test its own sender: the seq gate remembers)."""
    arm.publish_stream(codec.encode(stream_pb2.StreamTarget(
        skill_id=skill_id, sender=sender, seq=seq, sent_time=time.time(),
        pose=common_pb2.Pose(position=list(position), quaternion=list(quaternion)))))


def _stream_here(arm: Arm, sim: Sim, ticks: int):
    """Start an impedance stream (the clock held) and run ``ticks``; the stream and the arm's pose."""
    stream = arm.start_impedance_stream(stiffness=[K_TRANS] * 3 + [40] * 3, timeout_s=10.0)
    sim.step(ticks, arms=(arm,))
    return stream, arm.state.position.copy(), arm.state.quaternion


@pytest.mark.timeout(120)
def test_two_stream_messages_with_a_64_bit_seq_leave_the_server_ticking(rig):
    server, arm, sim = rig
    with sim.lockstep(arm):
        stream, p, q = _stream_here(arm, sim, 5)
        for seq in (1, U64):
            _raw(arm, stream.skill_id, seq, p, q, 98)
            sim.step(5, sync=[(98, seq)], arms=(arm,))
        seq_after = arm.state.seq
        sim.step(50, arms=(arm,))
        cols = arm.history(since_seq=seq_after - 3)
        stream.close()
    assert server.alive()
    assert int(cols["stream_seq"].max()) == U64
    assert arm.state.safety["stream_superseded"] <= limits.MAX_SUPERSEDED_PER_GAP + 10


def _assert_bounded_spring(cols, mask) -> np.ndarray:
    """|h_c| <= K x 0.1 m + D |v| on every tick (the Cartesian law's clipped error, v_d = 0); returns |h_c|."""
    force = np.linalg.norm(cols["O_F_c"][mask][:, :3], axis=1)
    speed = np.linalg.norm(cols["O_dP_EE"][mask][:, :3], axis=1)
    damping = cols["D"][mask][:, 0]
    assert np.all(force <= K_TRANS * 0.1 + damping * speed + 1e-6), "a spring force beyond the clipped error's"
    return force


@pytest.mark.timeout(120)
def test_the_target_gate_clips_a_far_target_refuses_an_old_seq_and_clips_a_1_m_jump(rig):
    server, arm, sim = rig
    with sim.lockstep(arm):
        stream, p0, q0 = _stream_here(arm, sim, 20)
        s0 = dict(arm.state.safety)
        seq0 = arm.state.seq
        _raw(arm, stream.skill_id, 10, p0 + [0, 0.5, 0], q0, 99)  # 50 cm from the arm: led by 10 cm at most
        sim.step(1500, sync=[(99, 10)], arms=(arm,))
        _raw(arm, stream.skill_id, 9, p0, q0, 99)  # an old seq
        sim.step(5, sync=[(99, 9)], arms=(arm,))
        _raw(arm, stream.skill_id, 11, p0 + [1.0, 0.1, 0], q0, 99)  # a 1 m jump from the previous target
        sim.step(1500, sync=[(99, 11)], arms=(arm,))
        cols = arm.history(since_seq=seq0 + 1)
        s1 = dict(arm.state.safety)
        stream.close()
    assert server.alive()
    assert s1["stream_lead"] == s0["stream_lead"] + 1
    assert s1["stream_stale"] == s0["stream_stale"] + 1
    assert s1["stream_jump"] == s0["stream_jump"] + 1
    notices = [n for n in arm.notices if n.sender == 99 and n.field == "seq"]
    assert notices and "not above 10" in notices[-1].reason
    targets = cols["O_T_EE_d"][:, 12:15]
    first = cols["stream_seq"] == 10
    np.testing.assert_allclose(targets[first][-1], p0 + [0, 0.1, 0], atol=1e-9)  # the lead limit
    np.testing.assert_allclose(targets[-1], p0 + [0.05, 0.1, 0], atol=1e-9)  # the jump limit: 5 cm of the 1 m
    assert np.linalg.norm(cols["O_T_EE"][-1][12:15] - targets[-1]) < 0.01  # and the arm went there
    force = _assert_bounded_spring(cols, cols["skill_id"] == stream.skill_id)
    assert force.max() < K_TRANS * 0.1 + 30.0


@pytest.mark.timeout(120)
def test_a_skill_target_far_from_the_arm_pulls_with_the_clipped_error_force(rig):
    _, arm, sim = rig
    with sim.lockstep(arm):
        p0, q0 = arm.state.position.copy(), arm.state.quaternion
        far = p0 + [0.0, 0.0, 0.4]  # a one-sample playback: the desired pose is 40 cm away at once
        req = skill_pb2.SkillRequest(pose_playback=skill_pb2.PosePlayback(rate_hz=100.0, positions=far,
                                                                          quaternions=q0),
                                     cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[K_TRANS] * 3 + [40] * 3))
        clipped0, seq0 = arm.state.safety["pose_error"], arm.state.seq
        sid = arm.submit(req)
        sim.step(400, arms=(arm,))
        cols = arm.history(since_seq=seq0 + 1)
        clipped = arm.state.safety["pose_error"] - clipped0
    mask = cols["skill_id"] == sid
    error = np.linalg.norm(cols["O_T_EE_d"][mask][:, 12:15] - cols["O_T_EE"][mask][:, 12:15], axis=1)
    assert error[0] > 0.39
    force = _assert_bounded_spring(cols, mask)
    assert force[0] == pytest.approx(K_TRANS * 0.1, abs=1.0)  # unclipped: 320 N on the first tick
    # one count per clipped tick (the law's pose and the simulator's differ by far less than 1 mm)
    assert np.count_nonzero(error > 0.101) <= clipped <= np.count_nonzero(error > 0.099)


@pytest.mark.timeout(120)
def test_a_joint_target_past_a_hard_limit_is_refused_and_not_followed(rig):
    _, arm, sim = rig
    with sim.lockstep(arm) as clock:
        stream = arm.start_joint_stream(timeout_s=10.0)
        clock.follow(stream)
        clock.step(5)
        q = np.array(arm.get_joints())
        bad = q.copy()
        bad[3] = 0.2  # joint 4's upper limit is -0.07 rad: 0.27 rad past it
        stream.send(bad)
        clock.step(300)
        notices = stream.refusals
        q_after = arm.get_joints()
        stream.close()
    assert notices and notices[-1].field == "q[3]" and "joint 4's limit" in notices[-1].reason
    assert abs(q_after[3] - q[3]) < 1e-3


@pytest.mark.timeout(120)
def test_nan_and_absurd_values_are_refused_on_the_robot_and_sim_keys(rig):
    _, arm, sim = rig
    with pytest.raises(Refused, match="speed") as info:
        arm.gripper.move(0.04, speed=math.nan)
    assert info.value.field == "gripper_move.speed"
    with pytest.raises(Refused, match="above the limit 1000 N"):
        sim.apply_wrench([0, 0, 1e308, 0, 0, 0])
    with pytest.raises(Refused, match="limit 3600 s"):
        sim.apply_wrench([0, 0, 5, 0, 0, 0], duration=1e308)
    with pytest.raises(Refused, match="joint 4's limit"):
        sim.reset([0, -0.785, 0, 1.0, 0, 1.571, 0.785])
    with pytest.raises(Refused, match="limit 3 m"):
        sim.set_body_pose("no_such_body", (np.array([1e308, 0, 0]), [1, 0, 0, 0]))
    # and the arm still reaches its goals afterwards (the NaN speed once broke goto_joints)
    result = arm.goto_joints([0.3, -0.5, 0.2, -2.2, 0.1, 1.8, 0.6], duration=1.0)
    assert result.state == "done" and np.abs(arm.get_joints() - [0.3, -0.5, 0.2, -2.2, 0.1, 1.8, 0.6]).max() < 1e-3


@pytest.mark.timeout(120)
def test_a_history_request_for_1e308_seconds_is_answered_with_all_that_is_kept(rig):
    _, arm, _ = rig
    arm.wait_for_state(arm.state.seq + 20)
    cols = arm.history(seconds=1e308)
    assert cols["seq"].size > 20 and np.all(np.diff(cols["seq"]) == 1)
    with pytest.raises(Refused, match="not a finite number"):
        arm.transport.query(arm.keys.history, codec.encode(state_pb2.HistoryRequest(seconds=math.inf)), 10.0)


@pytest.mark.timeout(180)
def test_every_skill_query_from_racing_clients_is_answered(rig):
    """The probe's 0.2 % unanswered skill queries: starts and stops from three threads at once."""
    _, arm, _ = rig
    goto = skill_pb2.SkillCommand(start=skill_pb2.SkillRequest(
        min_jerk_joints=skill_pb2.MinJerkJoints(q_goal=HOME, duration=1.0), joint_impedance=skill_pb2.JointImpedance()))
    failures: list[BaseException] = []
    answered: list[int] = []  # appended to (atomic); `answered[0] += 1` from three threads loses counts

    def client(k: int) -> None:
        for i in range(60):
            cmd = goto if i % 3 == 0 else skill_pb2.SkillCommand(stop=skill_pb2.StopSkill(skill_id=i + k))
            try:
                codec.decode(skill_pb2.SkillReply, arm.transport.query(arm.keys.skill, codec.encode(cmd), 10.0))
                answered.append(i)
            except Refused:  # a stop of a skill that is not running: answered with its refusal
                answered.append(i)
            except Timeout as exc:
                failures.append(exc)

    threads = [threading.Thread(target=client, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    arm.stop_skill()
    assert not failures and len(answered) == 180


@pytest.mark.timeout(180)
@pytest.mark.realtime
def test_a_render_does_not_stall_the_loop():
    """A picture is drawn in the render worker process; the realtime loop keeps its period. (Before:
    every 16x16 picture stalled it 0.55–0.64 s.) The first picture starts the worker; three more are
    timed, each by the longest tick period while it was drawn."""
    worst = []
    with EmbeddedServer(clock="realtime") as server, Arm(connect=server.endpoint) as arm, \
            Sim(connect=server.endpoint) as sim:
        assert sim.render(16, 16)[:8] == b"\x89PNG\r\n\x1a\n"
        for size in ((16, 16), (320, 240), (16, 16)):
            seq0 = arm.state.seq
            png = sim.render(*size, "front")
            arm.wait_for_state(arm.state.seq + 20)
            assert png[:8] == b"\x89PNG\r\n\x1a\n"
            worst.append(arm.history(since_seq=seq0)["period_ns"].max() / 1e6)
        assert server.alive()
    print("longest tick period during each render [ms]:", [round(float(w), 1) for w in worst])
    # the median: a sanity bound far below the old stall that one pause of this shared VM (50-250 ms
    # at times, whatever runs) cannot fail on its own
    assert sorted(worst)[1] < 200, f"tick periods of {worst} ms during renders"
