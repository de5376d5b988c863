"""The server's edge against hostile input (issue 11's probe), one test per class of finding:
integer widths, size and count limits, joint limits and absurd values, every query answered,
bounded per-client state, the pending-skill handover between threads, the stream timeout's tick,
the target gate and the Cartesian law's error clip."""

from __future__ import annotations

import math
import os
import threading
import time
import types

import numpy as np
import pinocchio as pin
import pytest

from tests.unit.harness import Harness
from vilc.protocol import codec, common_pb2, geometry, limits, model_pb2, robot_pb2, skill_pb2, stream_pb2
from vilc.server import config as config_mod
from vilc.server.errors import Refusal
from vilc.server.robot_ops import check_gripper
from vilc.server.sim_ops import guarded, refuse_if_full
from vilc.server.skills import build, validate as v
from vilc.server.skills.engine import Inbox
from vilc.server.streams import NoticeLimiter, StreamGate, notice_key, rotation_angle, to_sample
from vilc.server.telemetry import Telemetry
from vilc.server.transport import ServerTransport

HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
U64 = (1 << 64) - 1


def _pose_stream(timeout_s: float = 10.0) -> skill_pb2.SkillRequest:
    req = skill_pb2.SkillRequest(name="stream", pose_stream=skill_pb2.PoseStream(),
                                 cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[800] * 3 + [40] * 3))
    req.termination.stream_timeout.timeout_s = timeout_s
    return req


def _joint_stream() -> skill_pb2.SkillRequest:
    return skill_pb2.SkillRequest(name="jstream", joint_stream=skill_pb2.JointStream(),
                                  joint_impedance=skill_pb2.JointImpedance())


def _target(skill_id: int, seq: int, position, quaternion=(0.0, 1.0, 0.0, 0.0), sender: int = 7, **kw):
    return stream_pb2.StreamTarget(skill_id=skill_id, sender=sender, seq=seq, sent_time=1.0,
                                   pose=common_pb2.Pose(position=list(position), quaternion=list(quaternion)), **kw)


def _here(h: Harness) -> tuple[np.ndarray, np.ndarray]:
    return h.model.position.copy(), geometry.matrix_to_quat(h.model.rotation)


def _streaming(timeout_s: float = 10.0, ticks: int = 3) -> tuple[Harness, int, np.ndarray, np.ndarray]:
    """A harness running a pose stream for ``ticks``; the arm's pose (position, quaternion)."""
    h = Harness()
    sid = h.submit(_pose_stream(timeout_s))
    h.run(ticks)
    return (h, sid, *_here(h))


def _offer(h: Harness, msg: stream_pb2.StreamTarget) -> None:
    inbox = h.engine.inbox
    inbox.offer(to_sample(msg, h.engine.stream_target(msg.skill_id), h.desc, inbox))
    inbox.arrived(msg.sender, msg.seq)


# ------------------------------------------------------------------------------ 1. integer widths
def test_a_stream_seq_of_2_64_minus_1_reaches_the_state_and_counts_no_absurd_supersession():
    """The probe's crash: seq 1 then 2^64 - 1 made `superseded` 2^64 and the fixed32 record raised."""
    h, sid, p, q = _streaming()
    _offer(h, _target(sid, 1, p, q))
    h.run(2)
    _offer(h, _target(sid, U64, p, q))
    h.run(2)
    cols = h.columns()
    assert int(cols["stream_seq"][-1]) == U64
    assert cols["safety.stream_superseded"][-1] <= limits.MAX_SUPERSEDED_PER_GAP
    assert h.engine.current.id == sid  # still running, still ticking


def test_the_state_record_wraps_every_counter_to_its_field_width():
    h = Harness()
    inbox = h.engine.inbox
    inbox.refused, inbox.superseded, inbox.stale = (1 << 40) + 3, (1 << 33) + 5, (1 << 32) + 1
    h.engine.record.deadline_misses = (1 << 64) + 9
    h.engine.safety.counts[0] = (1 << 32) + 2
    h.run(1)
    cols = h.columns()
    assert cols["safety.stream_refused"][-1] == 3
    assert cols["safety.stream_superseded"][-1] == 5
    assert cols["safety.stream_stale"][-1] == 1
    assert cols["deadline_misses"][-1] == 9
    assert cols["safety.torque_clamp"][-1] == 2


def test_a_history_window_of_1e308_s_is_everything_kept():
    t = Telemetry(1.0, 0.001)
    t.latest = 5000  # the ring holds 1000 records
    assert t.history_range(seconds=1e308) == t.history_range(seconds=0.0) == (4002, 5000)
    assert t.history_range(seconds=0.010) == (4991, 5000)
    assert v.non_negative("seconds", 1e308) == 1e308  # the daemon's check lets it through to here


# ------------------------------------------------------------------------------ 2. size and count limits
def _refusal(fn) -> Refusal:
    with pytest.raises(Refusal) as info:
        fn()
    return info.value


@pytest.fixture(scope="module")
def ctx(panda):
    return build.BuildContext(panda, config_mod.load())


def _goto(**term) -> skill_pb2.SkillRequest:
    req = skill_pb2.SkillRequest(min_jerk_joints=skill_pb2.MinJerkJoints(q_goal=HOME, duration=1.0),
                                 joint_impedance=skill_pb2.JointImpedance())
    if term:
        req.termination.CopyFrom(skill_pb2.Termination(**term))
    return req


def test_a_skill_with_20000_termination_items_is_refused_with_the_limit(ctx):
    items = [skill_pb2.Termination(time=skill_pb2.TimeLimit(seconds=1.0))] * 20_000
    req = _goto(any=skill_pb2.TerminationList(items=items))
    t0 = time.perf_counter()
    r = _refusal(lambda: build.build(req, ctx))
    assert time.perf_counter() - t0 < 0.5  # refused before 20 000 items are built
    assert r.field == "start.termination.any.items"
    assert f"the limit is {limits.MAX_TERMINATION_ITEMS}" in r.reason


def test_termination_items_are_counted_over_the_whole_tree_and_nesting_is_bounded(ctx):
    leaf = skill_pb2.Termination(time=skill_pb2.TimeLimit(seconds=1.0))
    wide = skill_pb2.Termination(any=skill_pb2.TerminationList(items=[leaf] * 20))
    r = _refusal(lambda: build.build(_goto(all=skill_pb2.TerminationList(items=[wide] * 4)), ctx))
    assert f"more than {limits.MAX_TERMINATION_ITEMS} termination items" in r.reason
    deep = leaf
    for _ in range(limits.MAX_TERMINATION_DEPTH):
        deep = skill_pb2.Termination(any=skill_pb2.TerminationList(items=[deep]))
    r = _refusal(lambda: build.build(_goto(any=skill_pb2.TerminationList(items=[deep])), ctx))
    assert f"nested deeper than {limits.MAX_TERMINATION_DEPTH}" in r.reason
    ok = leaf
    for _ in range(limits.MAX_TERMINATION_DEPTH - 1):
        ok = skill_pb2.Termination(any=skill_pb2.TerminationList(items=[ok]))
    assert build.build(_goto(any=ok.any), ctx).name  # exactly at the limit: accepted


def test_walls_names_playback_and_model_sizes_are_limited(ctx):
    wall = skill_pb2.Termination(walls=skill_pb2.VirtualWalls(lower=[-1, -1, -1], upper=[1, 1, 1]))
    r = _refusal(lambda: build.build(_goto(any=skill_pb2.TerminationList(items=[wall] * (limits.MAX_WALLS + 1))), ctx))
    assert f"more than {limits.MAX_WALLS} virtual-wall boxes" in r.reason
    req = _goto()
    req.name = "x" * (limits.MAX_NAME_CHARS + 1)
    r = _refusal(lambda: build.build(req, ctx))
    assert r.field == "start.name" and str(limits.MAX_NAME_CHARS) in r.reason
    n = limits.MAX_PLAYBACK_SAMPLES + 1
    play = skill_pb2.SkillRequest(pose_playback=skill_pb2.PosePlayback(rate_hz=1000.0, positions=np.zeros(3 * n)),
                                  cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[500] * 6))
    r = _refusal(lambda: build.build(play, ctx))
    assert r.field == "start.pose_playback.positions" and f"limit {limits.MAX_PLAYBACK_SAMPLES}" in r.reason
    layer = model_pb2.DenseLayer(in_features=18, out_features=18, weight=[0.0] * 324, bias=[0.0] * 18,
                                 activation=model_pb2.ACTIVATION_RELU)
    model = model_pb2.ImpedanceModel(input_mean=[0] * 18, input_std=[1] * 18, orientation_reference=[1, 0, 0, 0],
                                     layers=[layer] * (limits.MAX_MODEL_LAYERS + 1), k_min=100, k_max=1000)
    learned = skill_pb2.SkillRequest(hold=skill_pb2.Hold(),
                                     learned_impedance=skill_pb2.LearnedImpedance(model=model))
    r = _refusal(lambda: build.build(learned, ctx))
    assert r.field == "start.learned_impedance.model.layers" and f"limit is {limits.MAX_MODEL_LAYERS}" in r.reason


def test_the_codec_refuses_oversize_and_over_deep_bytes_with_a_codec_error():
    big = b"\x08\x01" + b"\x00" * limits.MAX_BYTES_STREAM_TARGET
    with pytest.raises(codec.CodecError, match=f"over the {limits.MAX_BYTES_STREAM_TARGET}-byte limit"):
        codec.decode(stream_pb2.StreamTarget, big)
    # a Termination nested 300 deep (any → items → any ...): protobuf's recursion limit, reported as bytes
    body = skill_pb2.Termination(time=skill_pb2.TimeLimit(seconds=1.0)).SerializeToString()
    for _ in range(300):
        items = b"\x0a" + codec._varint(len(body)) + body  # TerminationList.items (1)
        body = b"\x0a" + codec._varint(len(items)) + items  # Termination.any (1)
    request = b"\x92\x03" + codec._varint(len(body)) + body  # SkillRequest.termination (50)
    data = b"\x08\x01\x12" + codec._varint(len(request)) + request  # SkillCommand.start (2)
    with pytest.raises(codec.CodecError, match="not a valid vilc.SkillCommand"):
        codec.decode(skill_pb2.SkillCommand, data)


def test_absurd_impedance_and_rates_are_refused_and_skill_ids_stay_uint32(ctx):
    req = skill_pb2.SkillRequest(hold=skill_pb2.Hold(), cartesian_impedance=skill_pb2.CartesianImpedance(
        stiffness=[500, 500, 1e308, 30, 30, 30]))
    r = _refusal(lambda: build.build(req, ctx))
    assert r.field == "start.cartesian_impedance.stiffness[2]" and "above the maximum" in r.reason
    play = skill_pb2.SkillRequest(pose_playback=skill_pb2.PosePlayback(rate_hz=1e308, positions=[0.4, 0, 0.4],
                                                                      quaternions=[0, 1, 0, 0]),
                                  cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[500] * 6))
    r = _refusal(lambda: build.build(play, ctx))
    assert r.field == "start.pose_playback.rate_hz" and f"{limits.MAX_RATE_HZ:g}" in r.reason
    h = Harness()
    h.engine._next_id = limits.UINT32_MAX
    spec = build.build(_goto(), h.ctx)
    assert [h.engine.submit(spec) for _ in range(2)] == [limits.UINT32_MAX, 1]  # wraps past 0, the idle hold


def test_absurd_durations_positions_and_enums_in_a_skill_are_refused(ctx):
    r = _refusal(lambda: build.build(_goto(time=skill_pb2.TimeLimit(seconds=1e308)), ctx))
    assert r.field == "start.termination.time.seconds" and "limit 3600 s" in r.reason
    far = skill_pb2.SkillRequest(min_jerk_pose=skill_pb2.MinJerkPose(
        goal=common_pb2.Pose(position=[1e308, 0, 0], quaternion=[1, 0, 0, 0]), duration=1.0),
        cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[500] * 6))
    r = _refusal(lambda: build.build(far, ctx))
    assert r.field == "start.min_jerk_pose.goal.position" and f"limit {limits.MAX_POSITION_M:g} m" in r.reason
    rel = skill_pb2.SkillRequest(relative_pose=skill_pb2.RelativePose(
        delta=common_pb2.Pose(position=[0, 0, 0.01]), duration=1.0, frame=7),
        cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[500] * 6))
    r = _refusal(lambda: build.build(rel, ctx))
    assert r.field == "start.relative_pose.frame" and "not a PoseFrame" in r.reason


# ------------------------------------------------------------------------------ 3. joint stream targets
def test_a_streamed_joint_target_beyond_a_hard_limit_is_refused_naming_the_joint():
    h = Harness()
    sid = h.submit(_joint_stream())
    h.run(2)
    q = np.array(HOME)
    q[3] = h.desc.q_max[3] + 0.2  # the probe: 0.2 rad past joint 4's limit
    msg = stream_pb2.StreamTarget(skill_id=sid, sender=1, seq=1, sent_time=1.0, q=q)
    r = _refusal(lambda: to_sample(msg, h.engine.stream_target(sid), h.desc, h.engine.inbox))
    assert r.field == "q[3]" and "joint 4's limit" in r.reason
    dq = np.zeros(7)
    dq[6] = 1e308
    msg = stream_pb2.StreamTarget(skill_id=sid, sender=1, seq=2, sent_time=1.0, q=HOME, dq=dq)
    r = _refusal(lambda: to_sample(msg, h.engine.stream_target(sid), h.desc, h.engine.inbox))
    assert r.field == "dq[6]" and "velocity limit" in r.reason


# ------------------------------------------------------------------------------ 4. NaN and absurd values
@pytest.mark.parametrize("field, kw, reason", [
    ("gripper_move.speed", dict(gripper_move=robot_pb2.GripperMove(width=0.04, speed=math.nan)), "not a finite"),
    ("gripper_move.speed", dict(gripper_move=robot_pb2.GripperMove(width=0.04, speed=0.0)), "outside (0, 0.2]"),
    ("gripper_move.width", dict(gripper_move=robot_pb2.GripperMove(width=1e308, speed=0.05)), "outside [0, 0.08]"),
    ("gripper_grasp.force", dict(gripper_grasp=robot_pb2.GripperGrasp(width=0.02, speed=0.05, force=1e9)), "outside (0, 140]"),
    ("gripper_grasp.epsilon_inner", dict(gripper_grasp=robot_pb2.GripperGrasp(
        width=0.02, speed=0.05, force=20, epsilon_inner=math.inf)), "not a finite"),
])
def test_gripper_numbers_are_refused_before_any_hand_sees_them(panda, field, kw, reason):
    req = robot_pb2.RobotRequest(**kw)
    r = _refusal(lambda: check_gripper(req.WhichOneof("op"), req, panda))
    assert r.field == field and reason in r.reason


def test_a_simulated_wrench_and_a_streamed_twist_are_bounded():
    r = _refusal(lambda: v.wrench("wrench", [0, 0, 1e308, 0, 0, 0]))
    assert "above the limit 1000 N (force)" in r.reason
    r = _refusal(lambda: v.wrench("wrench", [0, 0, 0, 0, 101.0, 0]))
    assert "above the limit 100 Nm (torque)" in r.reason
    assert np.allclose(v.wrench("wrench", [0, 0, -999, 0, 0, 99]), [0, 0, -999, 0, 0, 99])
    r = _refusal(lambda: v.twist("twist", [5.0, 0, 0, 0, 0, 0]))
    assert "linear velocity" in r.reason
    r = _refusal(lambda: v.duration("duration", 1e308))
    assert "limit 3600 s" in r.reason


# ------------------------------------------------------------------------------ 5. every query answered
def test_a_handler_that_raises_still_answers_its_query_with_a_refusal():
    sent: list = []
    query = types.SimpleNamespace(reply_err=lambda data: sent.append(data), drop=lambda: None)
    stub = types.SimpleNamespace(_reply_error=ServerTransport._reply_error)

    def broken() -> None:
        raise OverflowError("cannot convert float infinity to integer")

    ServerTransport._guard(stub, "history", broken, query)
    refusal = codec.decode(common_pb2.Refusal, sent[0])
    assert refusal.field == "history" and "OverflowError" in refusal.reason
    # a deferred query that was answered before the handler raised is not answered twice
    ServerTransport._guard(stub, "sim", broken, query, lambda: True)
    assert len(sent) == 1


def test_loop_work_is_queued_up_to_a_limit_and_cannot_raise_into_the_loop():
    refuse_if_full(limits.MAX_PENDING_STEPS - 1, limits.MAX_PENDING_STEPS, "steps")
    r = _refusal(lambda: refuse_if_full(limits.MAX_PENDING_STEPS, limits.MAX_PENDING_STEPS, "steps"))
    assert r.field == "op" and f"the limit is {limits.MAX_PENDING_STEPS}" in r.reason
    ran = []
    guarded(lambda: (ran.append(1), 1 / 0), "a reply")()  # logged, not raised
    assert ran == [1]


# ------------------------------------------------------------------------------ 6. nothing slow on the loop thread
@pytest.mark.timeout(120)
def test_pictures_are_drawn_in_another_process_and_the_loop_only_copies_joints(monkeypatch):
    import mujoco

    h = Harness()

    def no_gl_here(*a, **kw):  # creating a GL context held the GIL (and so the loop) for up to 0.6 s
        raise AssertionError("a renderer was created in the server's process")

    monkeypatch.setattr(mujoco, "Renderer", no_gl_here)
    times = []
    for _ in range(200):
        t0 = time.perf_counter_ns()
        snap = h.backend.snapshot_for_render()  # the only part on the loop thread
        times.append(time.perf_counter_ns() - t0)
    assert min(times) < 50_000  # [ns]: a copy of three small arrays, not of MjData
    try:
        png = h.backend.render(32, 24, "front", snap)
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        with pytest.raises(Refusal, match="no camera 'nope'"):
            h.backend.render(32, 24, "nope", snap)
        worker = h.backend._renderer
        assert worker._proc.pid != os.getpid() and worker._proc.poll() is None
    finally:
        h.backend.stop()
    assert worker._proc is None  # stopped with the backend


# ------------------------------------------------------------------------------ 7. bounded memory
def test_per_sender_and_per_reason_state_stays_under_its_cap():
    inbox = Inbox()
    limiter = NoticeLimiter()
    for sender in range(1, 20_001):
        inbox.arrived(sender, 1)
        assert limiter.allow(f"pose.position{sender}") is True
    assert len(inbox.last_seq) == limits.MAX_STREAM_SENDERS
    assert len(limiter) == limits.MAX_NOTICE_KEYS
    assert inbox.seen(20_000, 1) and not inbox.seen(1, 1)  # the least recently heard went first
    assert not limiter.allow("pose.position20000")  # the newest reasons are still rate-limited


def test_refusals_that_differ_only_in_their_numbers_share_one_notice_budget():
    limiter = NoticeLimiter()
    keys = {notice_key("seq", f"{seq} is not above {seq + 7}, the last one accepted from sender 1f")
            for seq in range(1, 5000)}
    assert len(keys) == 1
    assert [limiter.allow(k) for k in sorted(keys) * 3] == [True, False, False]
    assert notice_key("pose.position", "[0.1, -2e-3, nan] is outside the skill's virtual walls") == \
        notice_key("pose.position", "[0.4, 5, 1e+308] is outside the skill's virtual walls")
    assert notice_key("q[3]", "x") != notice_key("q[4]", "x")  # the field is part of the key


# ------------------------------------------------------------------------------ 8. the pending handover
def test_network_threads_and_the_loop_share_the_pending_skills_safely():
    h = Harness()
    spec = lambda: build.build(_goto(), h.ctx)  # noqa: E731
    errors: list[BaseException] = []
    stop = threading.Event()
    ids: list[int] = []

    def network() -> None:
        try:
            while not stop.is_set():
                ids.append(h.engine.submit(spec()))
                for _ in range(20):
                    h.engine.request_stop(ids[-1] + 1)
                    h.engine.stream_target(ids[-1])
        except BaseException as exc:  # noqa: BLE001 - any failure fails the test
            errors.append(exc)

    threads = [threading.Thread(target=network) for _ in range(3)]
    for t in threads:
        t.start()
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and not errors:
        h.run(10)
    stop.set()
    for t in threads:
        t.join()
    h.run(3)
    assert not errors, errors
    assert len(ids) > 50
    told = {s.skill_id for s in h.statuses}
    assert set(ids) <= told  # every skill submitted was started or preempted, none lost


# ------------------------------------------------------------------------------ 10. the stream timeout's tick
def test_a_stalled_stream_holds_on_the_tick_its_timeout_is_reached():
    h, sid, p, q = _streaming(timeout_s=0.02, ticks=5)
    _offer(h, _target(sid, 1, p, q))
    h.run(60)
    st = h.last_status(sid)
    assert st.reason == common_pb2.TERMINATION_STREAM_TIMEOUT
    cols = h.columns()
    used = int(cols["seq"][np.flatnonzero(cols["stream_seq"] == 1)[0]])
    assert st.end_seq - used == 20  # 20 ms after the tick that used the last message, not 21


# ------------------------------------------------------------------------------ B. the target gate
def _gate(mode: str, p_arm=np.zeros(3), R_arm=np.eye(3)) -> StreamGate:
    cfg = config_mod.StreamGateConfig(mode=mode)
    return StreamGate(cfg, lambda: (p_arm.copy(), R_arm.copy()))


def test_the_gate_clips_a_1_m_jump_and_a_far_lead_and_counts_each():
    gate, inbox = _gate("clip"), Inbox()
    p, R = gate.check(1, np.array([1.0, 0, 0]), np.eye(3), inbox)  # 1 m from the arm, no previous target
    assert np.allclose(p, [0.10, 0, 0]) and inbox.lead == 1 and inbox.jump == 0
    gate.accepted(1, np.array([0.04, 0, 0]), np.eye(3))
    p, R = gate.check(1, np.array([0.04, 1.0, 0]), np.eye(3), inbox)  # a 1 m jump from the previous target
    assert np.allclose(p, [0.04, 0.05, 0]) and inbox.jump == 1 and inbox.lead == 1
    R_far = pin.exp3(np.array([0.0, 0.0, 1.0]))
    p, R = gate.check(2, np.zeros(3), R_far, inbox)  # a 1 rad lead: turned 0.5 rad, about the same axis
    assert rotation_angle(np.eye(3), R) == pytest.approx(0.5) and inbox.lead == 2
    assert np.allclose(pin.log3(R), [0, 0, 0.5])


def test_the_gate_in_refuse_mode_names_the_field_and_the_limit():
    gate, inbox = _gate("refuse"), Inbox()
    r = _refusal(lambda: gate.check(1, np.array([0.5, 0, 0]), np.eye(3), inbox))
    assert r.field == "pose.position" and "stream_gate.max_lead_m) is 0.1 m" in r.reason and inbox.lead == 1
    gate.accepted(1, np.array([0.05, 0, 0]), np.eye(3))
    r = _refusal(lambda: gate.check(1, np.array([0.05, 0.09, 0]), np.eye(3), inbox))
    assert r.field == "pose.position" and "stream_gate.max_jump_m) is 0.05 m" in r.reason and inbox.jump == 1


def test_the_gate_and_the_error_clip_are_configured_and_checked():
    cfg = config_mod.load(overrides=[{"stream_gate": {"mode": "refuse", "max_jump_m": 0.02},
                                      "safety": {"max_position_error": 0.05}}])
    assert (cfg.stream_gate.mode, cfg.stream_gate.max_jump_m, cfg.safety.max_position_error) == ("refuse", 0.02, 0.05)
    assert build.max_pose_error(build.BuildContext(None, cfg)) == (0.05, 0.5)
    for bad, match in (({"stream_gate": {"mode": "ignore"}}, "clip, refuse"),
                       ({"stream_gate": {"max_lead_rad": 0.0}}, "must be > 0"),
                       ({"safety": {"max_rotation_error": 4.0}}, "must be <= pi")):
        with pytest.raises(config_mod.ConfigError, match=match):
            config_mod.load(overrides=[bad])


def test_an_old_seq_is_refused_per_sender_and_counted():
    h, sid, p, q = _streaming()
    _offer(h, _target(sid, 5, p, q))
    for seq in (5, 4):
        r = _refusal(lambda: _offer(h, _target(sid, seq, p, q)))
        assert r.field == "seq" and "not above 5" in r.reason
    _offer(h, _target(sid, 1, p, q, sender=8))  # another sender has its own sequence
    _offer(h, _target(sid, 6, p, q))
    h.run(1)
    assert h.columns()["safety.stream_stale"][-1] == 2


# ------------------------------------------------------------------------------ B. the Cartesian law's clip
def test_the_cartesian_law_pulls_a_1_m_error_with_a_bounded_force_and_is_unchanged_near(panda):
    from vilc.server.model import RobotModel
    from vilc.server.backends.base import RobotState
    from vilc.server.skills.base import Command, Desired, Impedance, Space, TickContext
    from vilc.server.skills.control.cartesian_law import CartesianLaw

    model = RobotModel(panda)
    st = RobotState()
    st.q[:] = HOME
    model.update(st.q, st.dq, 1)
    ctx = TickContext(state=st, model=model)
    K = np.diag([800.0] * 3 + [40.0] * 3)
    imp = Impedance()
    imp.K[:] = K
    imp.D[:] = 2 * np.sqrt(K)

    def wrench(law: CartesianLaw, dp, rotvec) -> tuple[np.ndarray, bool]:
        law.start(ctx)
        des = Desired(space=Space.CARTESIAN)
        des.position[:] = model.position + dp
        des.rotation[:] = model.rotation @ pin.exp3(np.asarray(rotvec, float))
        cmd = Command()
        law.torque(ctx, des, imp, cmd)
        return cmd.wrench.copy(), cmd.pose_error_clipped

    for geometric in (False, True):
        clipped = CartesianLaw(geometric=geometric, max_error=(0.1, 0.5))
        free = CartesianLaw(geometric=geometric, max_error=(1e9, math.pi))
        h, hit = wrench(clipped, [1.0, 0, 0], [0, 0, 2.0])  # 1 m and 2 rad away, arm at rest
        assert hit and np.linalg.norm(h[:3]) == pytest.approx(800 * 0.1, rel=1e-9)
        bound = 40 * 0.5 * (1 if geometric else 0.5)  # k theta geometric, k sin(theta/2) ~ k theta / 2 plain
        assert np.linalg.norm(h[3:]) <= bound * 1.05 + 1e-9
        h_free, _ = wrench(free, [1.0, 0, 0], [0, 0, 2.0])
        assert np.linalg.norm(h_free[:3]) == pytest.approx(800.0, rel=1e-9)  # what the clip prevents
        near = ([0.02, -0.01, 0.03], [0.05, 0.0, -0.1])
        h1, hit1 = wrench(clipped, *near)
        h2, _ = wrench(free, *near)
        assert not hit1 and np.allclose(h1, h2, rtol=0, atol=1e-12)
