"""Compliant skills over loopback, in lockstep so that every run is the same: the impedance laws
against their closed-loop models, stiffness streaming, terminations, walls, guide mode, and stream
messages that must be refused. Torque and torque rate are checked on the state messages."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from vilc.client import Arm, Contact, Refused, Sim, TimeLimit, VirtualWalls
from vilc.protocol import codec, stream_pb2
from vilc.server import description
from vilc.server.model import RobotModel
from vilc.tools.embedded import EmbeddedServer

TAU_MAX = np.array([87, 87, 87, 87, 12, 12, 12.0])
DEFLECTION_RTOL = 0.05
STEP_RTOL = 0.10


@pytest.fixture(scope="module")
def rig():
    with EmbeddedServer(clock="lockstep") as server:
        with Arm(connect=server.endpoint) as arm, Sim(connect=server.endpoint) as sim:
            yield arm, sim


@pytest.fixture(autouse=True)
def home(rig):
    arm, sim = rig
    sim.reset()
    yield


def assert_torque_in_limits(cols):
    tau = cols["tau_c"]
    assert np.all(np.abs(tau) <= TAU_MAX + 1e-9), "a commanded torque beyond the joint's limit"
    assert np.abs(np.diff(tau, axis=0)).max() <= 1.0 + 1e-9, "a torque rate beyond 1000 Nm/s"


def _metrics(t, x, step):
    """Overshoot (fraction of the step) and 2 % settling time [s] of a step response x(t).

    The settling time is where the decay envelope — the peaks of |x - step|, interpolated
    log-linearly — enters the 2 % band; unlike the last band crossing, it does not jump by half a
    period when a peak grazes the band's edge."""
    overshoot = (x.max() - step) / step
    e = np.abs(x - step)
    peaks = [0] + [i for i in range(1, e.size - 1) if e[i] >= e[i - 1] and e[i] > e[i + 1]]
    band = 0.02 * abs(step)
    for a, b in zip(peaks, peaks[1:]):
        if e[b] < band <= e[a]:
            frac = np.log(e[a] / band) / np.log(e[a] / e[b])
            return overshoot, t[a] + frac * (t[b] - t[a])
    return overshoot, np.inf


def _predicted_step(q0, K, zeta, axis, step, seconds, dt=1e-4):
    """(2.15) with Lambda at the start posture: Lambda e'' + D e' + K_eff e = 0. The rotational part of
    the pose error is eps = sin(theta/2) axis, so the rotational stiffness acts on half the angle."""
    m = RobotModel(description.panda())
    m.update(q0, np.zeros(7))
    m.dynamics()
    L = m.Lambda
    D = np.diag(2 * zeta * np.sqrt(K * np.diag(L)))
    K_eff = np.diag(K * np.array([1, 1, 1, 0.5, 0.5, 0.5]))
    Li = np.linalg.inv(L)
    e, v = np.zeros(6), np.zeros(6)
    e[axis] = -step
    xs = []
    for k in range(int(seconds / dt)):
        v += -Li @ (D @ v + K_eff @ e) * dt  # semi-implicit Euler
        e += v * dt
        if k % 10 == 9:
            xs.append(e[axis] + step)
    return np.arange(1, len(xs) + 1) * dt * 10, np.array(xs)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_free_space_step_response_matches_the_mass_spring_damper(rig, axis):
    arm, sim = rig
    K = np.array([500.0] * 3 + [50.0] * 3)
    zeta, step, seconds = 0.3, 0.01, 4.0
    with sim.lockstep(arm) as clock:
        with arm.start_impedance_stream(stiffness=K, damping_ratio=zeta, timeout_s=10.0) as stream:
            clock.follow(stream)
            clock.step(300)
            T0, q0 = arm.state.O_T_EE.copy(), arm.state.q.copy()
            target = T0.copy()
            target[axis, 3] += step
            seq0 = arm.state.seq
            stream.send(target)
            clock.step(int(seconds * 1000))
            cols = arm.history(since_seq=seq0 + 1)
    assert_torque_in_limits(cols)
    t = cols["time"] - cols["time"][0]
    x = cols["O_T_EE"][:, 12 + axis] - T0[axis, 3]
    ov, ts = _metrics(t, x, step)
    tp, xp = _predicted_step(q0, K, zeta, axis, step, seconds)
    ov_p, ts_p = _metrics(tp, xp, step)
    assert ov == pytest.approx(ov_p, rel=STEP_RTOL), f"overshoot {ov:.3f}, predicted {ov_p:.3f}"
    assert ts == pytest.approx(ts_p, rel=STEP_RTOL), f"settling {ts:.3f} s, predicted {ts_p:.3f} s"


@pytest.mark.timeout(300)
def test_static_stiffness_and_streamed_stiffness(rig):
    """10 N against K = 500 N/m deflects 2.0 cm on each axis; streaming K = 1000 halves it."""
    arm, sim = rig
    with sim.lockstep(arm) as clock:
        for axis in range(3):
            K = [500.0] * 3 + [50.0] * 3
            with arm.start_impedance_stream(stiffness=K, damping_ratio=1.0, timeout_s=10.0) as stream:
                clock.follow(stream)
                clock.step(100)
                p0 = arm.state.position.copy()
                stream.send(arm.state.O_T_EE)
                force = np.zeros(6)
                force[axis] = 10.0
                sim.apply_wrench(force, "ee")
                clock.step(2500)
                d500 = arm.state.position[axis] - p0[axis]
                stream.send(stiffness=[1000.0] * 3 + [50.0] * 3)
                clock.step(2500)
                d1000 = arm.state.position[axis] - p0[axis]
                sim.clear_wrench()
                seq = arm.state.seq
                cols = arm.history(since_seq=seq - 5000)
            clock.step(10)
            assert_torque_in_limits(cols)
            assert d500 == pytest.approx(0.02, rel=DEFLECTION_RTOL), f"axis {axis}: {d500 * 100:.3f} cm at 500 N/m"
            assert d1000 == pytest.approx(d500 / 2, rel=DEFLECTION_RTOL), f"axis {axis}: {d1000 * 100:.3f} cm at 1000 N/m"
            assert cols["K"][-1, 7 * axis] == 1000.0  # the active stiffness in the state message


@pytest.mark.timeout(300)
def test_contact_termination_fires_within_5_ms_of_the_crossing(rig):
    arm, sim = rig
    T = arm.get_pose().copy()
    T[2, 3] = 0.08
    arm.goto_pose(T, 2.0)
    threshold = 6.0
    result = arm.goto_pose_delta([0, 0, -0.15], duration=3.0, stiffness=[800] * 3 + [50] * 3,
                                 termination=Contact(force=[0, 0, threshold, 0, 0, 0]) | TimeLimit(0, 1.0))
    assert result.reason == "contact_wrench", result
    cols = arm.history(since_seq=result.start_seq, until_seq=result.end_seq)
    over = np.flatnonzero(np.abs(cols["O_F_ext_hat_K"][:, 2]) > threshold)
    assert over.size, "the estimated contact force never crossed the threshold"
    crossing = int(cols["seq"][over[0]])
    assert 0 <= result.end_seq - crossing <= 5
    assert_torque_in_limits(cols)
    # the arm then holds where the contact was felt instead of pressing on to the goal: once the
    # impact has died out the contact force is gone
    arm.wait_for_state(result.end_seq + 600)
    after = arm.history(since_seq=result.end_seq + 400, until_seq=result.end_seq + 600)
    assert np.abs(after["O_F_ext_hat_K"][:, 2]).mean() < 1.0


@pytest.mark.timeout(300)
def test_a_stalled_stream_is_held_within_20_ms(rig):
    arm, sim = rig
    with sim.lockstep(arm) as clock:
        stream = arm.start_impedance_stream(stiffness=[1500] * 3 + [100] * 3, timeout_s=0.01)
        clock.follow(stream)
        T = arm.get_pose()
        for k in range(300):  # 300 ms of a moving target at 1 kHz, then silence
            target = T.copy()
            target[1, 3] += 0.05 * math.sin(2 * math.pi * k / 600)
            stream.send(target)
            clock.step(1)
        last_sent = stream.seq
        clock.step(100)
        result = arm.skill_result(stream.skill_id)
        stream.close()
    assert result.reason == "stream_timeout", result
    cols = arm.history(since_seq=result.start_seq, until_seq=result.end_seq + 50)
    used = np.flatnonzero(cols["stream_seq"] == last_sent)
    last_arrival = int(cols["seq"][used[0]])
    # the timeout (10 ms) includes the tick on which it fires: the hold commands 10 ticks after the last message's
    assert result.end_seq - last_arrival == 10, f"held {result.end_seq - last_arrival} ms after the last message"
    after = cols["seq"] > result.end_seq
    assert np.all(cols["skill_id"][after] == 0)  # the idle hold took over
    assert np.ptp(cols["O_T_EE_d"][after][:, 12:15], axis=0).max() < 1e-12  # and keeps one pose
    assert_torque_in_limits(cols)


@pytest.mark.timeout(300)
def test_a_virtual_wall_stops_the_arm_before_it_is_crossed(rig):
    arm, sim = rig
    wall_y = arm.state.position[1] + 0.08
    walls = VirtualWalls(lower=[-1, -1, -0.5], upper=[1, wall_y, 1.5], lookahead_s=0.1)
    with sim.lockstep(arm) as clock:
        skill = arm.run_guide_mode(5.0, block=False, termination=walls)
        clock.step(10)
        sim.apply_wrench([0, 4.0, 0, 0, 0, 0], "ee")  # a person pushing the arm towards the wall
        for _ in range(300):
            clock.step(10)
            if arm.is_skill_done(skill):
                break
        clock.step(1500)  # keep pushing against the hold
        sim.clear_wrench()
        result = arm.skill_result(skill)
        cols = arm.history(since_seq=result.start_seq)
    assert result.reason == "virtual_wall", result
    y = cols["O_T_EE"][:, 13]
    assert y.max() < wall_y, f"crossed the wall by {(y.max() - wall_y) * 1000:.1f} mm"
    assert y[np.flatnonzero(cols["seq"] == result.end_seq)[0]] > wall_y - 0.08 + 0.02  # it did move towards it
    assert_torque_in_limits(cols)


@pytest.mark.timeout(300)
def test_guide_mode_lets_a_push_move_the_arm(rig):
    arm, sim = rig
    p0 = arm.state.position.copy()
    with sim.lockstep(arm) as clock:
        skill = arm.run_guide_mode(2.0, block=False)
        clock.step(5)
        sim.apply_wrench([0, 0, 3.0, 0, 0, 0], "ee", duration=0.5)
        clock.step(700)
        moved = arm.state.position - p0
        clock.step(1400)
        assert arm.skill_result(skill).reason == "time"
    assert moved[2] > 0.03  # free: gravity compensated, nothing holds it


@pytest.mark.timeout(300)
def test_playback_with_a_goal_offset_ends_below_the_last_sample(rig):
    arm, sim = rig
    T = arm.get_pose()
    poses = np.repeat(T[None], 50, axis=0)
    poses[:, 0, 3] += np.linspace(0, 0.05, 50)
    result = arm.execute_pose_trajectory(poses, rate_hz=100.0, stiffness=[2000] * 3 + [100] * 3,
                                         goal_offset=[0, 0, -0.03], extend_s=1.0)
    assert result.reason == "time"
    cols = arm.history(since_seq=result.start_seq, until_seq=result.end_seq)
    goal = cols["O_T_EE_d"][-1, 12:15]
    assert np.allclose(goal, poses[-1, :3, 3] + [0, 0, -0.03], atol=1e-9)
    assert np.allclose(cols["K"][-1].reshape(6, 6).diagonal(), [2000] * 3 + [100] * 3)
    assert_torque_in_limits(cols)


@pytest.mark.timeout(300)
def test_torque_pass_through(rig):
    arm, sim = rig
    with sim.lockstep(arm) as clock:
        with arm.start_torque_stream(timeout_s=1.0) as stream:
            clock.follow(stream)
            stream.send([0, 0, 0, 0, 0, 0, 0.5])
            clock.step(20)
            tau = arm.state.tau_c
    assert np.allclose(tau, [0, 0, 0, 0, 0, 0, 0.5])


# --------------------------------------------------------------------------- bad input


@pytest.mark.timeout(120)
@pytest.mark.parametrize("kw, field, reason", [
    ({"stiffness": [500, 500, math.nan, 30, 30, 30]}, "start.cartesian_impedance.stiffness[2]", "not a finite number"),
    ({"stiffness": [500, -500, 500, 30, 30, 30]}, "start.cartesian_impedance.stiffness[1]", "negative"),
    ({"stiffness": (np.eye(6) * 500 + np.eye(6, k=1) * 10).ravel()}, "start.cartesian_impedance.stiffness",
     "not symmetric"),
    ({"stiffness": np.diag([500, 500, -1, 30, 30, 30.0]).ravel()}, "start.cartesian_impedance.stiffness",
     "not positive (semi-)definite"),
    ({"damping_ratio": 0.0}, "start.cartesian_impedance.damping_ratio", "not a positive damping ratio"),
])
def test_bad_impedance_is_refused(rig, kw, field, reason):
    arm, _ = rig
    with pytest.raises(Refused) as err:
        arm.goto_pose(arm.get_pose(), 1.0, **kw)
    assert err.value.field == field and reason in err.value.reason


@pytest.mark.timeout(120)
def test_bad_poses_are_refused(rig):
    arm, _ = rig
    T = arm.get_pose()
    with pytest.raises(Refused) as err:
        arm.goto_pose((T[:3, 3], [1.0, 0.2, 0.0, 0.0]), 1.0)
    assert err.value.field == "start.min_jerk_pose.goal.quaternion" and "not a unit quaternion" in err.value.reason
    walls = VirtualWalls(lower=[0, -0.5, 0], upper=[0.6, 0.5, 0.6])
    outside = T.copy()
    outside[0, 3] = 0.7
    with pytest.raises(Refused) as err:
        arm.goto_pose(outside, 1.0, walls=walls)
    assert "outside the skill's virtual walls" in err.value.reason


def _refusal_notice(arm, sender, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = [n for n in arm.notices if n.sender == sender]
        if found:
            return found[-1]
        time.sleep(0.01)
    raise AssertionError("no refusal notice")


@pytest.mark.timeout(120)
def test_bad_stream_messages_are_refused_and_counted(rig):
    arm, sim = rig
    walls = VirtualWalls(lower=[-1, -1, 0.0], upper=[1, 1, 1.2])
    T = arm.get_pose()
    cases = [
        (dict(stiffness=[500, 500, math.nan, 30, 30, 30]), "stiffness[2]", "not a finite number"),
        (dict(stiffness=[-1, 500, 500, 30, 30, 30]), "stiffness[0]", "negative"),
        (dict(stiffness=(np.eye(6) + np.eye(6, k=2)).ravel()), "stiffness", "not symmetric"),
        (dict(pose=(T[:3, 3], [0.5, 0.5, 0.0, 0.0])), "pose.quaternion", "not a unit quaternion"),
        (dict(pose=(T[:3, 3] + [0, 0, -1.0], [0.0, 1.0, 0.0, 0.0])), "pose.position", "outside the skill's virtual walls"),
    ]
    with sim.lockstep(arm) as clock:
        stream = arm.start_impedance_stream(timeout_s=10.0, walls=walls)
        clock.step(5)
        for kw, field, reason in cases:
            before = arm.state.safety["stream_refused"]
            stream.send(**kw)
            clock.step(5)
            notice = _refusal_notice(arm, stream.sender)
            assert notice.field == field and reason in notice.reason
            assert arm.state.safety["stream_refused"] == before + 1
            arm.notices.clear()
        q_before = arm.get_joints()
        clock.step(200)
        assert np.abs(arm.get_joints() - q_before).max() < 1e-3  # nothing refused moved the arm
        stream.close()
        clock.step(5)
    # a message for a skill that is not running
    before = arm.state.safety["stream_refused"]
    msg = stream_pb2.StreamTarget(skill_id=stream.skill_id, sender=99, seq=1, stiffness=[500] * 6)
    arm.publish_stream(codec.encode(msg))
    notice = _refusal_notice(arm, 99)
    assert notice.field == "skill_id" and "is running" in notice.reason
    arm.wait_for_state(arm.state.seq + 2)  # the notice is sent at once, the count with the next tick's state
    assert arm.state.safety["stream_refused"] == before + 1


FLOODER = """
import json, sys, time, zenoh
from vilc.protocol import codec, common_pb2, keys, stream_pb2
endpoint, skill_id, seconds, rate = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
client_id = sys.argv[7].encode()  # the commanding Arm's id: the flood comes from the lease holder
s = zenoh.open(zenoh.Config.from_json5(json.dumps(keys.session_config(connect=[endpoint]))))
pub = s.declare_publisher(keys.Keys("panda").stream, congestion_control=zenoh.CongestionControl.DROP)
msg = stream_pb2.StreamTarget(skill_id=skill_id, sender=77, pose=common_pb2.Pose(
    position=json.loads(sys.argv[5]), quaternion=json.loads(sys.argv[6])))
time.sleep(0.3)
# bursts every millisecond, sleeping in between: a flood, not a busy-waiting process (on two cores
# a spinning sender would compete with the server for the CPU rather than test the server)
n, t0 = 0, time.perf_counter()
while time.perf_counter() - t0 < seconds:
    while n < (time.perf_counter() - t0) * rate:
        n += 1
        msg.seq = n
        pub.put(codec.encode(msg), attachment=client_id)
    time.sleep(0.0005)
print(n / (time.perf_counter() - t0), flush=True)
s.close()
"""


@pytest.mark.timeout(120)
@pytest.mark.realtime
def test_a_10_khz_stream_flood_neither_stops_nor_stalls_the_loop():
    import json
    import subprocess
    import sys

    with EmbeddedServer(clock="realtime") as server, Arm(connect=server.endpoint) as arm:
        stream = arm.start_impedance_stream(stiffness=[800] * 3 + [50] * 3, timeout_s=30.0)
        p, q = arm.state.position, arm.state.quaternion
        time.sleep(0.3)
        s0 = arm.state
        flood = subprocess.run([sys.executable, "-c", FLOODER, server.endpoint, str(stream.skill_id), "2.0", "10000",
                                json.dumps(p.tolist()), json.dumps(q.tolist()), arm.transport.client_id],
                               capture_output=True, text=True,
                               timeout=60)
        s1 = arm.state
        rate = float(flood.stdout.strip())
        ticks = s1.seq - s0.seq
        assert server.alive() and arm.skill_result(stream.skill_id).state == "running"
        assert rate > 9000, f"the flood reached only {rate:.0f} Hz"
        # newest wins: messages replaced before a tick used them are dropped and counted
        superseded = s1.safety["stream_superseded"] - s0.safety["stream_superseded"]
        assert superseded > 0.5 * rate * 2.0 - ticks
        assert s1.safety["stream_refused"] == s0.safety["stream_refused"]
        # a sanity bound only: on two shared cores the flooding process itself takes CPU from the loop
        # (typically 4-6 % of the ticks miss here, once 26 % in a noisy minute); a loop that stalled on
        # the messages would miss nearly all. `vilc bench skills` measures beside a run without the flood.
        misses = s1.deadline_misses - s0.deadline_misses
        assert misses < 0.5 * ticks, f"{misses} deadline misses in {ticks} ticks during the flood"
        assert ticks / (s1.wall_time - s0.wall_time) > 900
        stream.close()


@pytest.mark.timeout(120)
def test_the_simulated_hand_moves_grasps_and_homes(rig):
    arm, sim = rig
    assert arm.gripper.move(0.04, speed=0.1) == pytest.approx(0.04, abs=0.002)
    with pytest.raises(Refused, match="grasp failed: the fingers closed to"):
        arm.gripper.grasp(0.03, force=20.0)  # nothing between the fingers: they close fully
    assert arm.gripper.width < 0.005
    with pytest.raises(Refused, match="outside"):
        arm.gripper.move(0.5)
    assert arm.gripper.homing() == pytest.approx(0.08, abs=0.002)
    with sim.lockstep(arm):  # in a held clock the call steps the simulation itself
        t0 = arm.state.time
        assert arm.gripper.move(0.02, speed=0.05) == pytest.approx(0.02, abs=0.002)
        assert arm.state.time - t0 >= 0.06 / 0.05 * 0.9
