"""The libfranka backend, against franky-sim and against fakes of the robot libraries.

* ``test_sim_*``: the FR3 path through real libfranka (pylibfranka) against franky-sim, an FR3 simulated
  in MuJoCo that speaks libfranka's network protocol — state, torque control, a reflex and its
  recovery, a lost connection and the reconnection, the Franka Hand, and the whole server driven by
  the ordinary client. Skipped unless ``pip install pylibfranka franky-sim``. libfranka binds its UDP
  socket to 0.0.0.0, so these tests run in a private network namespace (``unshare --net``: nothing
  there but a loopback): :func:`test_franky_sim_suite_in_private_network_namespace` re-runs this file
  inside one. ``VILC_LIBFRANKA_HOST_NET=1`` runs them on the host's loopback instead.
* ``test_fake_*``: the error, recovery and callback paths with fakes of pylibfranka and panda-python
  (no robot library needed; always run).

The sim tests start franky-sim with :class:`vilc.tools.franky_launcher.FrankySim`, that is::

    python -m vilc.tools.franky_launcher 127.0.0.2

which binds every socket of the simulator to that loopback address (franky-sim binds its UDP socket to
0.0.0.0) and can fake a reflex: SIGUSR1 aborts the running motion as the robot does (MoveStatus
kReflexAborted, robot mode Reflex, error "joint_reflex") until automatic error recovery.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
import types
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from vilc.tools.franky_launcher import START_Q, FrankySim, loopback_up, missing_packages, unshare_cmd

ROOT = Path(__file__).resolve().parents[2]
HAVE_SIM = not missing_packages()
IN_NETNS = os.environ.get("VILC_LIBFRANKA_NETNS") == "1"
HOST_NET = os.environ.get("VILC_LIBFRANKA_HOST_NET") == "1"
SIM_HOST = "127.0.0.2"  # libfranka's command port is fixed (1337): one loopback address per simulator
SIM_HOST_2 = "127.0.0.3"
#: franky-sim's start posture (franky_sim.DEFAULT_INITIAL_JOINT_POS)
SIM_START_Q = np.array(START_Q)
HOLD_K = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
#: Lost libfranka cycles allowed in a hold, as a share of its ticks: a sanity bound, not a timing. On a
#: quiet machine a hold at the loop's priority loses 0-5 of 1200; a stall loses all the cycles it lasts
#: (a hand's move in the loop's thread, 800 of them; a model update over a cycle, half). franky-sim shares
#: the 2 cores: in one CI run (2026-12-25) it ran at a third of real time for some seconds, and the
#: hold lost 40 of 1200. ``vilc bench libfranka`` measures the cycle gaps.
MAX_LOST = 0.1
#: [s] wall-clock bound on a skill against franky-sim: a skill's duration is robot time, and franky-sim's
#: runs at 0.9x the wall clock on a quiet machine and at a third of it or less when starved (one CI run,
#: 2026-12-25: a 3 s move, at most 5 s of robot time with its settling, not done after 13 s). A sanity
#: limit, not a timing.
SIM_WAIT_S = 60.0

NEEDS_SIM = "needs pylibfranka and franky-sim: pip install pylibfranka franky-sim"
needs_sim = pytest.mark.skipif(not HAVE_SIM, reason=NEEDS_SIM)
if not HAVE_SIM:
    sim_test = pytest.mark.skip(reason=NEEDS_SIM)
elif not (IN_NETNS or HOST_NET):
    sim_test = pytest.mark.skip(
        reason="runs inside a private network namespace (test_franky_sim_suite_in_private_network_namespace re-runs "
               "this file there); VILC_LIBFRANKA_HOST_NET=1 runs it on the host's loopback")
else:
    sim_test = pytest.mark.realtime  # franky-sim runs on the wall clock


if IN_NETNS:
    loopback_up()


# =========================================================================== franky-sim tests
@needs_sim
@pytest.mark.realtime
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_franky_sim_suite_in_private_network_namespace():
    if IN_NETNS or HOST_NET:
        pytest.skip("the franky-sim tests run directly in this process")
    cmd = unshare_cmd()
    if cmd is None:
        pytest.skip("unshare --net is not permitted here (needs root or unprivileged user namespaces); "
                    "VILC_LIBFRANKA_HOST_NET=1 runs the franky-sim tests on the host's loopback")
    env = dict(os.environ, VILC_LIBFRANKA_NETNS="1")
    out = subprocess.run([*cmd, sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "-k", "test_sim_",
                          str(Path(__file__).relative_to(ROOT))], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=570)
    report = out.stdout[-8000:] + out.stderr[-2000:]
    print(report)
    assert out.returncode == 0, report
    n_sim = len(re.findall(r"^def test_sim_", Path(__file__).read_text(), re.M))
    assert re.search(rf"\b{n_sim} passed", out.stdout) and not re.search(r"\d+ skipped", out.stdout), report


@pytest.fixture(scope="module")
def franky_sim(tmp_path_factory):
    sim = FrankySim(SIM_HOST, tmp_path_factory.mktemp("franky-sim"))
    yield sim
    sim.stop()


def _config(ip: str):
    from vilc.server import config as config_mod

    return config_mod.load(None, [{"backend": "libfranka", "robot_model": "fr3", "libfranka": {"robot_ip": ip}}])


def _connect(ip: str, gripper: bool = False, timeout: float = 30.0):
    """The backend, once the simulator accepts us (it takes one client at a time)."""
    from vilc.server.backends.fr3_description import fr3
    from vilc.server.backends.libfranka import LibfrankaBackend
    from vilc.server.errors import ConfigError

    deadline = time.monotonic() + timeout
    while True:
        try:
            return LibfrankaBackend(fr3(), _config(ip), gripper=gripper)
        except ConfigError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)


def _hold(backend, model, q_hold, ticks: int, seq0: int = 0, on_tick=None) -> list:
    """Joint impedance at ``q_hold`` for ``ticks`` ticks: the server's idle hold without the server, in a
    thread at the server loop's priority (SCHED_FIFO where granted), as the server runs its loop — a
    cycle lost here is then the backend's, not the test thread's place in the scheduler's queue (with
    both cores busy, the same hold at the default priority lost 28-33 of 1200 cycles, at FIFO 1-5)."""
    from vilc.server.clock import raise_priority
    from vilc.server.config import ServerConfig

    D = 2 * np.sqrt(HOLD_K)
    states, failed = [], []

    def loop() -> None:
        cfg = ServerConfig()
        raise_priority(cfg.loop_nice, cfg.loop_rt_priority)
        try:
            for i in range(ticks):
                s = backend.read()
                model.update(s.q, s.dq, seq0 + i)
                backend.write(HOLD_K * (q_hold - s.q) - D * s.dq + model.coriolis)
                states.append((s.time, s.error, s.q.copy()))
                if on_tick is not None:
                    on_tick(i, s)
        except BaseException as exc:  # re-raised in the test's thread
            failed.append(exc)

    t = threading.Thread(target=loop, name="hold")
    t.start()
    t.join()
    if failed:
        raise failed[0]
    return states


@needs_sim
def test_fr3_description_matches_franky_sims_fr3():
    from vilc.server.backends import fr3_description as fd
    from vilc.server.model import RobotModel

    desc = fd.fr3()
    mjcf = ET.parse(fd.franky_sim_file("franky_sim/assets/fr3.xml"))
    ranges = {j.get("name"): [float(v) for v in j.get("range").split()] for j in mjcf.iter("joint") if j.get("range")}
    lo_hi = np.array([ranges[n] for n in desc.arm_joints])
    np.testing.assert_allclose(lo_hi[:, 0], desc.q_min, atol=1e-4)
    np.testing.assert_allclose(lo_hi[:, 1], desc.q_max, atol=1e-4)
    # not the Panda's limits
    assert desc.q_min[5] == pytest.approx(0.5445) and desc.q_max[3] == pytest.approx(-0.1518)
    np.testing.assert_allclose(desc.tau_max, [87, 87, 87, 87, 12, 12, 12])
    assert np.all((desc.q_min < desc.home) & (desc.home < desc.q_max))
    model = RobotModel(desc)  # pinocchio loads the URDF (9 joints), the fingers are locked
    assert model.model.nq == 7
    assert (desc.mesh_dir / "link0_coll.stl").exists()
    # the hand's TCP: 0.1034 m below the flange, turned -45 degrees about z (libfranka's default F_T_EE)
    model.update(np.zeros(7), np.zeros(7))
    flange = model.data.oMf[model.model.getFrameId(desc.flange_frame)].homogeneous
    F_T_EE = np.linalg.inv(flange) @ model.O_T_EE
    np.testing.assert_allclose(F_T_EE[:3, 3], [0, 0, 0.1034], atol=1e-9)
    np.testing.assert_allclose(F_T_EE[:2, 0], [np.sqrt(0.5), -np.sqrt(0.5)], atol=1e-9)


@sim_test
@pytest.mark.timeout(120)
def test_sim_backend_holds_and_its_model_is_libfrankas(franky_sim):
    from vilc.server.backends.fr3_description import fr3
    from vilc.server.model import RobotModel

    backend = _connect(franky_sim.host)
    try:
        model = backend.make_model()
        s = backend.start()
        q0 = s.q.copy()
        np.testing.assert_allclose(q0, SIM_START_Q, atol=0.05)
        ticks = _hold(backend, model, q0, 1500)
        times = np.array([t for t, _, _ in ticks])
        assert all(not e for _, e, _ in ticks)
        steps = np.round(np.diff(times) * 1000).astype(int)
        assert steps.min() >= 1  # one robot cycle per read, never the same state twice
        assert backend.missed_cycles <= MAX_LOST * 1500, f"{backend.missed_cycles} of 1500 cycles without a command"
        s = backend.state
        assert np.abs(s.q - q0).max() < 0.01  # held
        # the state: O_T_EE converted from libfranka's column-major 16 values
        pin_model = RobotModel(fr3())
        pin_model.update(s.q, s.dq)
        np.testing.assert_allclose(s.O_T_EE, pin_model.O_T_EE, atol=1e-5)
        # the model: libfranka's dynamics on this tick's robot state
        assert model.from_robot
        pin_model.dynamics()
        model.dynamics()
        np.testing.assert_allclose(model.O_T_EE, s.O_T_EE)
        np.testing.assert_allclose(model.J, pin_model.J, atol=1e-6)
        assert np.abs(model.M - pin_model.M).max() < 0.01 * np.abs(pin_model.M).max()  # end-effector masses differ
        assert np.abs(model.gravity).max() > 10  # gravity of the base, not franky-sim's zero O_ddP_O
        np.testing.assert_allclose(model.gravity, pin_model.gravity, atol=0.5)
        np.testing.assert_allclose(model.forward(s.q), s.O_T_EE, atol=1e-5)
        np.testing.assert_allclose(model.Lambda, pin_model.Lambda, rtol=0.02, atol=0.02)
    finally:
        backend.stop()


@sim_test
@pytest.mark.timeout(120)
def test_sim_backend_differentiates_the_jacobian_along_a_motion(franky_sim):
    from vilc.server.backends.fr3_description import fr3
    from vilc.server.model import RobotModel

    backend = _connect(franky_sim.host)
    pin_model = RobotModel(fr3())
    errors, sizes = [], []
    try:
        model = backend.make_model()
        q0 = backend.start().q.copy()
        D = 2 * np.sqrt(HOLD_K)
        amp = np.array([0.3, 0.2, 0.3, 0.3, 0.0, 0.3, 0.3])
        for i in range(1000):
            t = i * 1e-3
            s = backend.read()
            model.update(s.q, s.dq, i)
            w = 2 * np.pi * 0.5
            q_d = q0 + amp * np.sin(w * t) ** 2
            dq_d = amp * w * np.sin(2 * w * t)
            backend.write(HOLD_K * (q_d - s.q) + D * (dq_d - s.dq) + model.coriolis)
            if i > 50:
                model.dynamics()
                pin_model.update(s.q, s.dq)
                pin_model.dynamics()
                errors.append(np.abs(model.dJ_dq - pin_model.dJ_dq).max())
                sizes.append(np.abs(pin_model.dJ_dq).max())
    finally:
        backend.stop()
    errors, sizes = np.array(errors), np.array(sizes)
    assert sizes.max() > 0.1  # it moved
    assert np.median(errors) < 0.05 * sizes.max(), (np.median(errors), sizes.max())


@sim_test
@pytest.mark.timeout(120)
def test_sim_reflex_is_reported_once_and_recover_restarts_control(franky_sim):
    backend = _connect(franky_sim.host)
    try:
        model = backend.make_model()
        from vilc.server.backends.libfranka import Control

        q0 = backend.start().q.copy()
        assert backend.control_state is Control.STARTING  # torque control starts at the first read
        _hold(backend, model, q0, 200)
        assert backend.control_state is Control.ACTIVE
        assert backend.recover() == ""  # nothing to recover
        franky_sim.reflex()
        errors = []
        _hold(backend, model, q0, 300, 200, on_tick=lambda i, s: errors.append((i, s.error)) if s.error else None)
        assert len(errors) == 1, errors  # the message comes on one tick only
        msg = errors[0][1]
        assert "reflex" in msg and "joint_reflex" in msg and "recover()" in msg, msg
        assert backend.fault == msg and backend.control_state is Control.FAULTED
        # no control until recovered: the state still comes (the robot paces the reads)
        ticks = _hold(backend, model, q0, 100, 500)
        assert backend._ctrl is None
        assert ticks[-1][0] - ticks[0][0] == pytest.approx(0.099, abs=0.02)
        assert backend.recover() == ""
        assert backend.fault == "" and backend.control_state is Control.STARTING
        ticks = _hold(backend, model, q0, 300, 600)
        assert all(not e for _, e, _ in ticks)
        assert backend._ctrl is not None and backend.control_state is Control.ACTIVE
        assert np.abs(ticks[-1][2] - q0).max() < 0.02
    finally:
        backend.stop()


@sim_test
@pytest.mark.timeout(180)
def test_sim_lost_connection_is_reported_and_recover_reconnects(tmp_path):
    sim = FrankySim(SIM_HOST_2, tmp_path)
    backend = None
    try:
        backend = _connect(sim.host)
        model = backend.make_model()
        q0 = backend.start().q.copy()
        _hold(backend, model, q0, 200)
        sim.kill()
        errors = []
        t0 = time.monotonic()
        _hold(backend, model, q0, 50, 200, on_tick=lambda i, s: errors.append(s.error) if s.error else None)
        assert time.monotonic() - t0 < 5.0  # libfranka gives up on the UDP stream after 1 s
        assert len(errors) == 1 and "lost the connection" in errors[0] and "recover()" in errors[0], errors
        assert backend.robot is None
        t0 = time.monotonic()
        ticks = _hold(backend, model, q0, 200, 300)  # disconnected: the backend paces itself
        assert 0.15 < time.monotonic() - t0 < 2.0
        assert all(not e for _, e, _ in ticks) and not model.from_robot
        reason = backend.recover()
        assert "recovery failed" in reason and "cannot connect" in reason, reason
        sim.start()
        deadline = time.monotonic() + 30
        while (reason := backend.recover()) and time.monotonic() < deadline:
            time.sleep(0.3)
        assert reason == ""
        ticks = _hold(backend, model, backend.state.q.copy(), 300, 500)
        assert all(not e for _, e, _ in ticks) and model.from_robot
        assert backend._ctrl is not None
    finally:
        if backend is not None:
            backend.stop()
        sim.stop()


@sim_test
@pytest.mark.timeout(180)
def test_sim_gripper_works_and_does_not_stall_the_loop(franky_sim):
    backend = _connect(franky_sim.host, gripper=True)
    try:
        g = backend.gripper
        assert g is not None and g.alive
        assert g.homing().ok
        r = g.move(0.03, 0.05)
        assert r.ok and abs(r.width - 0.03) < 0.003, r
        bad = g.move(0.5, 0.05)
        assert not bad.ok and "width 0.5 m is outside [0, " in bad.reason  # the hand measured its own span
        assert not g.grasp(0.02, 0.05, -1.0, 0.005, 0.005).ok
        model = backend.make_model()
        q0 = backend.start().q.copy()
        # a move runs in the worker process while the loop ticks: no cycle may be lost to it
        mover = threading.Thread(target=lambda: g.move(0.07, 0.05))
        mover.start()
        ticks = _hold(backend, model, q0, 1200)
        mover.join(10)
        assert backend.missed_cycles <= MAX_LOST * 1200, f"{backend.missed_cycles} cycles lost while the hand moved"
        assert abs(g.width() - 0.07) < 0.005
        # one robot cycle per read, and at most the lost ones between them
        assert 1.199 - 1e-6 <= ticks[-1][0] - ticks[0][0] <= 1.199 + 0.001 * backend.missed_cycles + 1e-6
        assert backend.state.gripper_width == pytest.approx(g.width(), abs=2e-3)
    finally:
        backend.stop()
    assert not g.alive  # the worker was stopped with the backend


@sim_test
@pytest.mark.timeout(240)
def test_sim_server_runs_skills_through_the_client(franky_sim, tmp_path):
    from vilc.client import Arm, Refused
    from vilc.tools.embedded import EmbeddedServer

    extra = ["--backend", "libfranka", "--robot-model", "fr3", "--robot-ip", franky_sim.host]
    with EmbeddedServer(clock="realtime", robot="fr3", extra=extra, log_path=tmp_path / "server.log") as server:
        with Arm("fr3", connect=server.endpoint) as arm:
            assert arm.info.backend == "libfranka"
            s0 = arm.state
            np.testing.assert_allclose(s0.q, SIM_START_Q, atol=0.05)
            time.sleep(1.0)
            s1 = arm.state
            # paced by franky-sim (about 0.9x real time on a quiet machine, a third of it in a starved minute):
            # its robot time runs, and the server's loop takes its cycles (then 289 of 329; a stalled loop none)
            cycles = round((s1.time - s0.time) / arm.info.tick_s)
            assert cycles > 100 and s1.seq - s0.seq >= 0.5 * cycles, (cycles, s1.seq - s0.seq)
            q0 = arm.get_joints()
            goal = q0 + np.array([0.2, -0.2, 0.2, 0.3, 0.2, 0.3, 0.3])
            result = arm.goto_joints(goal, duration=3.0, timeout=SIM_WAIT_S)
            assert result.state == "done", result
            assert np.abs(arm.get_joints() - goal).max() < 5e-3
            cols = arm.history(since_seq=result.start_seq, until_seq=result.end_seq)
            assert np.all(np.abs(cols["tau_c"]) <= [87, 87, 87, 87, 12, 12, 12])
            # Cartesian impedance: 4 cm down in the base frame
            T0 = arm.get_pose()
            result = arm.goto_pose_delta([0.0, 0.0, -0.04], duration=2.0, timeout=SIM_WAIT_S)
            assert result.state == "done", result
            # franky-sim's own gravity model differs from its hand by a few newtons: millimetres at 1500 N/m
            assert np.linalg.norm(arm.get_pose()[:3, 3] - (T0[:3, 3] + [0, 0, -0.04])) < 0.01
            # a pose and stiffness stream: the newest target and stiffness reach the tick
            T1 = arm.get_pose()
            target = T1.copy()
            target[1, 3] += 0.03
            with arm.start_impedance_stream(stiffness=[600] * 3 + [30] * 3, timeout_s=0.5) as stream:
                t_end, give_up = arm.state.time + 1.5, time.monotonic() + SIM_WAIT_S
                while arm.state.time < t_end and time.monotonic() < give_up:  # 1.5 s of robot time at 100 Hz
                    stream.send(target, stiffness=[1200, 1200, 1200, 40, 40, 40])
                    time.sleep(0.01)
                assert arm.state.K[0, 0] == pytest.approx(1200) and arm.state.K[4, 4] == pytest.approx(40)
                assert abs(arm.get_pose()[1, 3] - target[1, 3]) < 0.01
            # guide mode: gravity only (the robot compensates it), the arm stays where it is left
            q_guide = arm.get_joints()
            result = arm.run_guide_mode(1.0, timeout=SIM_WAIT_S)
            assert result.state == "done", result
            assert np.abs(arm.get_joints() - q_guide).max() < 0.05
            # a reflex mid-move fails the skill with the robot's message; the server keeps streaming
            skill = arm.goto_joints(q0, duration=3.0, block=False)
            time.sleep(0.5)
            franky_sim.reflex()
            result = arm.wait_for_skill(SIM_WAIT_S, skill)
            assert result.state == "failed" and result.reason == "robot_error", result
            assert "reflex" in result.detail and "recover()" in result.detail
            seq = arm.state.seq
            arm.wait_for_state(seq + 200, timeout=SIM_WAIT_S)
            with pytest.raises(Refused, match="not under control: .*reflex"):
                arm.goto_joints(q0, duration=1.0)  # it would command nothing
            arm.recover()
            result = arm.goto_joints(q0, duration=3.0, timeout=SIM_WAIT_S)
            assert result.state == "done", result
            assert np.abs(arm.get_joints() - q0).max() < 5e-3
            assert arm.gripper.move(0.03) == pytest.approx(0.03, abs=0.003)
            with pytest.raises(Refused, match="width 0.5 m is outside"):
                arm.gripper.move(0.5)
            time.sleep(0.2)
            assert arm.gripper.width == pytest.approx(0.03, abs=0.003)
    assert server.proc.returncode == 0, f"vilc-server exited with {server.proc.returncode}:\n{server.log()[-3000:]}"



@sim_test
@pytest.mark.timeout(240)
def test_sim_gym_env_drives_the_libfranka_server_for_one_short_episode(franky_sim, tmp_path):
    """vilc.gym's environment, unchanged, on a libfranka server: no reset, no lockstep — the episode starts
    where the arm is and streams the policy's stiffness on the wall clock."""
    from vilc.gym.env import DuploInsertEnv
    from vilc.tools.embedded import EmbeddedServer

    extra = ["--backend", "libfranka", "--robot-model", "fr3", "--robot-ip", franky_sim.host]
    with EmbeddedServer(clock="realtime", robot="fr3", extra=extra, log_path=tmp_path / "server.log") as server:
        env = DuploInsertEnv(server.endpoint, robot="fr3", episode_seconds=1.0)
        try:
            assert not env.simulated and env.sim is None
            home = env.arm.get_pose()
            obs, _ = env.reset(seed=1)
            assert obs.shape == (19,) and env.observation_space.contains(obs)
            np.testing.assert_allclose(obs[:3], home[:3, 3], atol=0.01)
            steps, term, ks = 0, False, []
            while not term:
                obs, r, term, _, info = env.step(np.array([0.5, 0.5, -0.5], np.float32))
                steps += 1
                ks.append(np.diag(env.arm.state.K)[:3].copy())  # (6, 6)
                assert np.isfinite(r) and r <= 0.0  # force and deviation terms only: no success on a real arm
            assert 15 <= steps <= 25  # 1 s at 20 Hz
            # the streamed stiffness reached the tick: 800 * exp(±0.5 log_range)
            up, down = 800 * np.exp(0.5 * env.log_range), 800 * np.exp(-0.5 * env.log_range)
            np.testing.assert_allclose(ks[-1], [up, up, down], rtol=0.02)
            assert np.linalg.norm(env.arm.get_pose()[:3, 3] - home[:3, 3]) < 0.01  # it held where it began
        finally:
            env.close()
    assert server.proc.returncode == 0, f"vilc-server exited with {server.proc.returncode}:\n{server.log()[-3000:]}"


# =========================================================================== fakes
class _Duration:
    def __init__(self, s: float) -> None:
        self.s = s

    def to_sec(self) -> float:
        return self.s


class _RawState:
    """What libfranka's RobotState offers the backend (lists, column-major poses)."""

    def __init__(self, q, t: float) -> None:
        self.q = list(q)
        self.dq = [0.0] * 7
        self.tau_J = [float(i) for i in range(7)]
        self.tau_ext_hat_filtered = [0.1 * i for i in range(7)]
        T = np.eye(4)
        T[:3, 3] = (0.1, 0.2, 0.3)
        T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
        self.O_T_EE = T.flatten(order="F").tolist()
        self.F_T_EE = np.eye(4).flatten(order="F").tolist()
        self.O_F_ext_hat_K = [1.0, 2.0, 3.0, 0.0, 0.0, 0.0]
        self.O_ddP_O = [0.0, 0.0, 0.0]
        self.time = _Duration(t)


def _fake_pylibfranka(fail_connect: list[str] | None = None):
    """A pylibfranka with a robot that holds still and raises what ``robot.inject`` says on the next readOnce."""
    m = types.SimpleNamespace()

    class ControlException(RuntimeError): ...
    class CommandException(RuntimeError): ...
    class NetworkException(RuntimeError): ...
    class RealtimeException(RuntimeError): ...

    m.ControlException, m.CommandException = ControlException, CommandException
    m.NetworkException, m.RealtimeException = NetworkException, RealtimeException
    m.RealtimeConfig = types.SimpleNamespace(kEnforce=0, kIgnore=1)
    m.robots = []

    class Torques:
        def __init__(self, tau) -> None:
            self.tau_J = list(tau)
            self.motion_finished = False

    class Control:
        def __init__(self, robot) -> None:
            self.robot = robot
            self.dead = False

        def readOnce(self):
            assert not self.dead, "readOnce on a control that raised blocks for good"
            r = self.robot
            if r.inject is not None:
                exc, r.inject = r.inject, None
                self.dead = True
                raise exc
            r.t += 0.001
            return _RawState(r.q, r.t), _Duration(0.001)

        def writeOnce(self, cmd) -> None:
            assert not self.dead
            self.robot.written.append(cmd.tau_J)
            self.robot.finished = cmd.motion_finished

    class Robot:
        def __init__(self, ip, rt) -> None:
            if fail_connect:
                raise NetworkException(fail_connect.pop(0))
            self.ip, self.rt = ip, rt
            self.q = [0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.8]
            self.t = 10.0
            self.inject = None
            self.written = []
            self.calls = []
            self.finished = False
            m.robots.append(self)

        def set_collision_behavior(self, *args) -> None:
            self.calls.append(("set_collision_behavior", args))

        def set_load(self, *args) -> None:
            self.calls.append(("set_load", args))

        def load_model(self):
            return types.SimpleNamespace(mass=lambda raw: np.eye(7).flatten().tolist(),
                                         coriolis=lambda raw: [0.0] * 7, gravity=lambda raw: [0.0] * 7,
                                         zero_jacobian=lambda raw: [0.0] * 42)

        def read_once(self):
            self.t += 0.001
            return _RawState(self.q, self.t)

        def start_torque_control(self):
            self.calls.append(("start_torque_control", ()))
            return Control(self)

        def automatic_error_recovery(self) -> None:
            self.calls.append(("automatic_error_recovery", ()))

    m.Robot, m.Torques = Robot, Torques
    return m


def _fake_config(**libfranka):
    from vilc.server import config as config_mod

    lf = {"robot_ip": "127.0.0.9", **libfranka}
    return config_mod.load(None, [{"backend": "libfranka", "robot_model": "fr3", "libfranka": lf}])


@pytest.fixture(scope="module")
def panda_desc():
    from vilc.server import description

    return description.panda()


def test_fake_fr3_configures_reads_and_writes(panda_desc):
    from vilc.server.backends.libfranka import LibfrankaBackend

    pf = _fake_pylibfranka()
    b = LibfrankaBackend(panda_desc, _fake_config(collision_torque=[11.0, 22.0], collision_force=[33.0, 44.0],
                                                  load_mass=0.5), pf, gripper=False)
    robot = pf.robots[0]
    assert robot.ip == "127.0.0.9" and robot.rt == pf.RealtimeConfig.kIgnore
    assert robot.calls[0] == ("set_collision_behavior", ([11.0] * 7, [22.0] * 7, [33.0] * 6, [44.0] * 6))
    assert robot.calls[1] == ("set_load", (0.5, [0.0] * 3, [0.0] * 9))
    s = b.start()
    assert ("start_torque_control", ()) not in robot.calls  # control starts at the first read, not before
    np.testing.assert_allclose(s.O_T_EE[:3, 3], [0.1, 0.2, 0.3])  # column-major → 4x4
    np.testing.assert_allclose(s.O_T_EE[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(s.tau_ext_hat, [0.1 * i for i in range(7)])
    np.testing.assert_allclose(s.O_F_ext_hat_K, [1, 2, 3, 0, 0, 0])
    s = b.read()
    assert ("start_torque_control", ()) in robot.calls
    assert s.time == pytest.approx(10.002) and s.error == ""
    b.write(np.arange(7.0))
    assert robot.written[-1] == list(np.arange(7.0))
    b.stop()
    assert robot.finished  # the motion was finished with motion_finished, not dropped


def test_fake_fr3_reflex_then_recover(panda_desc):
    from vilc.server.backends.libfranka import LibfrankaBackend

    pf = _fake_pylibfranka()
    b = LibfrankaBackend(panda_desc, _fake_config(), pf, gripper=False)
    robot = pf.robots[0]
    b.start()
    b.read()
    b.write(np.zeros(7))
    robot.inject = pf.ControlException('libfranka: Move command aborted: motion aborted by reflex! ["cartesian_reflex"]')
    s = b.read()
    assert s.error.startswith('libfranka: Move command aborted: motion aborted by reflex! ["cartesian_reflex"]')
    assert "recover()" in s.error
    n = len(robot.written)
    b.write(np.ones(7))
    assert len(robot.written) == n  # not under control: nothing is sent
    s = b.read()
    assert s.error == "" and b.fault  # reported once, remembered
    assert b.robot is robot  # a reflex keeps the connection
    assert b.recover() == ""
    assert robot.calls.count(("automatic_error_recovery", ())) == 1
    s = b.read()
    assert s.error == "" and robot.calls.count(("start_torque_control", ())) == 2
    b.write(np.ones(7))
    assert robot.written[-1] == [1.0] * 7


def test_fake_fr3_lost_connection_then_reconnect(panda_desc):
    from vilc.server.backends.libfranka import LibfrankaBackend

    fail = []
    pf = _fake_pylibfranka(fail)
    b = LibfrankaBackend(panda_desc, _fake_config(), pf, gripper=False)
    b.start()
    b.read()
    pf.robots[0].inject = pf.NetworkException("libfranka: UDP receive: Timeout")
    s = b.read()
    assert "lost the connection to the robot at 127.0.0.9" in s.error and "UDP receive: Timeout" in s.error
    assert b.robot is None and b.raw_state is None
    t0 = time.perf_counter()
    for _ in range(20):
        s = b.read()
        b.write(np.zeros(7))
    assert time.perf_counter() - t0 > 0.015  # disconnected, read sleeps a tick
    assert s.error == ""
    fail.append("libfranka: Connection to FCI refused.")
    reason = b.recover()
    assert "cannot connect" in reason and "FCI refused" in reason
    assert b.recover() == ""
    assert len(pf.robots) == 2
    new = pf.robots[1]
    assert new.calls[0][0] == "set_collision_behavior"  # configured again
    b.read()
    assert ("start_torque_control", ()) in new.calls


def test_fake_fr3_nan_torque_is_not_sent(panda_desc):
    from vilc.server.backends.libfranka import LibfrankaBackend

    pf = _fake_pylibfranka()

    class Picky(pf.Torques):
        def __init__(self, tau) -> None:
            if not np.isfinite(tau).all():
                raise ValueError("Commanding value is infinite or NaN.")
            super().__init__(tau)

    pf.Torques = Picky
    b = LibfrankaBackend(panda_desc, _fake_config(), pf, gripper=False)
    b.start()
    b.read()
    b.write(np.full(7, np.nan))
    assert pf.robots[0].written[-1] == [0.0] * 7
    s = b.read()
    assert "infinite or NaN" in s.error


def test_fake_errors_fail_the_running_skill_and_the_server_holds(panda_desc):
    """The engine with the libfranka backend and its model: a robot error ends the skill as ROBOT_ERROR."""
    from vilc.protocol import common_pb2, skill_pb2
    from vilc.server.backends.libfranka import LibfrankaBackend
    from vilc.server.skills import build
    from vilc.server.skills.engine import Engine
    from vilc.server.telemetry import Telemetry

    pf = _fake_pylibfranka()
    cfg = _fake_config()
    b = LibfrankaBackend(panda_desc, cfg, pf, gripper=False)
    model = b.make_model()
    statuses = []
    engine = Engine(panda_desc, model, cfg, Telemetry(2.0, cfg.tick_s), statuses.append)
    state = b.start()
    engine.start(state)
    q = np.array(pf.robots[0].q)
    req = skill_pb2.SkillRequest(name="move", min_jerk_joints=skill_pb2.MinJerkJoints(q_goal=(q + 0.1).tolist(), duration=2.0),
                                 joint_impedance=skill_pb2.JointImpedance())
    sid = engine.submit(build.build(req, build.BuildContext(panda_desc, cfg)))
    for _ in range(20):
        b.write(engine.tick(b.read()))
    assert model.from_robot
    pf.robots[0].inject = pf.ControlException("libfranka: Move command aborted: motion aborted by reflex! [\"joint_reflex\"]")
    for _ in range(20):
        b.write(engine.tick(b.read()))
    ended = [st for st in statuses if st.skill_id == sid and st.state == common_pb2.SKILL_FAILED]
    assert len(ended) == 1
    assert ended[0].reason == common_pb2.TERMINATION_ROBOT_ERROR and "joint_reflex" in ended[0].detail


def _fake_panda(raise_after: int | None = None, message: str = ""):
    """panda-python's libfranka 0.9: Robot.control(callback) calls back until motion_finished (or raises)."""
    m = _fake_pylibfranka()
    for name in ("ControlException", "CommandException", "NetworkException", "RealtimeException"):
        delattr(m, name)  # panda-python exports no exception classes: every error is a RuntimeError
    m.Frame = types.SimpleNamespace(kEndEffector="EE")

    def motion_finished(cmd):
        cmd.motion_finished = True
        return cmd

    m.motion_finished = motion_finished
    base = m.Robot

    class Robot(base):
        def load_model(self):
            inner = super().load_model()
            return types.SimpleNamespace(mass=inner.mass, coriolis=inner.coriolis,
                                         gravity=lambda raw, g: [0.0] * 6 + [g[2]],
                                         zero_jacobian=lambda frame, raw: [0.0] * 42)

        def control(self, callback, limit_rate=True, cutoff_frequency=100.0):
            self.calls.append(("control", (limit_rate, cutoff_frequency)))
            n = 0
            while True:
                if raise_after is not None and n == raise_after and len(self.calls) < 4:
                    raise RuntimeError(message)
                self.t += 0.001
                cmd = callback(_RawState(self.q, self.t), _Duration(0.001))
                self.written.append(cmd.tau_J)
                n += 1
                if cmd.motion_finished:
                    return

    m.Robot = Robot
    return m


def test_fake_panda_runs_the_tick_in_libfrankas_callback(panda_desc):
    from vilc.server.backends.libfranka import PandaBackend

    lf = _fake_panda()
    b = PandaBackend(panda_desc, _fake_config(), lf, gripper=False)
    model = b.make_model()
    b.start()
    ticks, waits = [], []

    def tick(state):
        model.update(state.q, state.dq, len(ticks))
        ticks.append(state.time)
        return np.full(7, 0.5)

    b.control(tick, lambda: len(ticks) < 50, lambda: waits.append(1))
    robot = lf.robots[0]
    assert ("control", (False, 1000.0)) in robot.calls  # no libfranka rate limit or filter on top of ours
    assert len(ticks) == 50 and len(waits) == 50
    assert robot.written[-1] == [0.5] * 7
    np.testing.assert_allclose(np.diff(ticks), 0.001)
    assert model.gravity[6] == pytest.approx(-9.81)  # panda-python's gravity(state, gravity_earth)


def test_fake_panda_reflex_reported_then_recovered(panda_desc):
    from vilc.server.backends.libfranka import PandaBackend

    lf = _fake_panda(raise_after=5, message='libfranka: Move command aborted: motion aborted by reflex! ["joint_reflex"]')
    b = PandaBackend(panda_desc, _fake_config(), lf, gripper=False)
    b.start()
    errors, n = [], [0]
    recovered = []

    def tick(state):
        n[0] += 1
        if state.error:
            errors.append(state.error)
        return np.zeros(7)

    def wait():
        if b.fault and n[0] > 12 and not recovered:
            recovered.append(b.recover())  # what the daemon's recover request does, on the loop thread

    b.control(tick, lambda: n[0] < 40, wait)
    robot = lf.robots[0]
    assert len(errors) == 1 and "joint_reflex" in errors[0] and "recover()" in errors[0]
    assert b.robot is robot  # recognised as a robot error (no reconnection)
    assert recovered == [""]
    assert [c[0] for c in robot.calls].count("control") == 2  # torque control restarted after recovery
    assert ("automatic_error_recovery", ()) in robot.calls


def test_fake_model_is_libfrankas_and_differentiates_J(panda_desc):
    """LibfrankaModel with dynamics computed by pinocchio: the same numbers as RobotModel, J̇q̇ by differences."""
    from vilc.server.backends.libfranka_model import LibfrankaModel
    from vilc.server.backends.base import RobotState
    from vilc.server.model import RobotModel

    ref = RobotModel(panda_desc)
    probe = RobotModel(panda_desc)

    def at(raw):
        probe.update(np.array(raw.q), np.array(raw.dq))
        return probe

    dyn = types.SimpleNamespace(mass=lambda raw: at(raw).M.flatten(order="F").tolist(),
                                coriolis=lambda raw: at(raw).coriolis.tolist(),
                                gravity=lambda raw: at(raw).gravity.tolist(),
                                zero_jacobian=lambda raw: at(raw).J.flatten(order="F").tolist())
    src = types.SimpleNamespace(state=RobotState(), raw_state=None, dynamics=dyn)
    model = LibfrankaModel(panda_desc, src)
    q0 = panda_desc.home.copy()
    model.update(q0, np.zeros(7), 0)
    assert not model.from_robot  # no robot state yet: the URDF model
    errs, sizes = [], []
    for k in range(200):
        t = k * 1e-3
        q = q0 + 0.3 * np.sin(2 * np.pi * t) * np.array([1, 1, 1, 1, 1, 1, 1.0])
        dq = 0.3 * 2 * np.pi * np.cos(2 * np.pi * t) * np.ones(7)
        raw = _RawState(q, t)
        raw.dq = dq.tolist()
        ref.update(q, dq, k + 1)
        raw.O_T_EE = ref.O_T_EE.flatten(order="F").tolist()
        flange = ref.data.oMf[ref.model.getFrameId(panda_desc.flange_frame)].homogeneous
        raw.F_T_EE = (np.linalg.inv(flange) @ ref.O_T_EE).flatten(order="F").tolist()
        src.raw_state = raw
        src.state.q[:] = q
        src.state.dq[:] = dq
        model.update(src.state.q, src.state.dq, k + 1)
        assert model.from_robot
        model.dynamics()
        ref.dynamics()
        np.testing.assert_allclose(model.M, ref.M, atol=1e-12)
        np.testing.assert_allclose(model.J, ref.J, atol=1e-12)
        np.testing.assert_allclose(model.coriolis, ref.coriolis, atol=1e-12)
        np.testing.assert_allclose(model.Lambda, ref.Lambda, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(model.twist, ref.twist, atol=1e-12)
        np.testing.assert_allclose(model.link_positions(), ref.link_positions(), atol=1e-12)
        if k == 0:
            assert not model.dJ_dq.any()  # no previous J to difference against
        else:
            errs.append(np.abs(model.dJ_dq - ref.dJ_dq).max())
            sizes.append(np.abs(ref.dJ_dq).max())
    assert max(sizes) > 0.5
    assert max(errs) < 0.02 * max(sizes), (max(errs), max(sizes))
    np.testing.assert_allclose(model.forward(q0), ref.forward(q0), atol=1e-12)
    # q other than the backend's state of this tick: the URDF model answers
    model.update(q0, np.zeros(7), 500)
    assert not model.from_robot
    np.testing.assert_allclose(model.O_T_EE, ref.forward(q0), atol=1e-12)


def test_fake_make_backend_refuses_what_it_cannot_drive(panda_desc):
    from vilc.server.backends.libfranka import LibfrankaBackend, import_panda_py, import_pylibfranka
    from vilc.server.errors import ConfigError

    with pytest.raises(ConfigError, match="libfranka.realtime: 'sometimes'"):
        LibfrankaBackend(panda_desc, _fake_config(realtime="sometimes"), _fake_pylibfranka(), gripper=False)
    with pytest.raises(ConfigError, match="cannot connect to the FR3 at 127.0.0.9: .*Incompatible library version.*panda"):
        LibfrankaBackend(panda_desc, _fake_config(), _fake_pylibfranka(["libfranka: Incompatible library version"]),
                         gripper=False)
    for importer, package in ((import_pylibfranka, "pylibfranka"), (import_panda_py, "panda-python")):
        try:
            importer()
        except ConfigError as exc:
            assert f"pip install {package}" in str(exc)

