"""Every compiled kernel (vilc.server.kernels) against its numpy reference, over random valid inputs
(hypothesis seeds a generator), with the edge cases: zero stiffness, far targets (clipped pose errors),
rotations near pi, Jacobians near singular postures and joint limits, NaN inputs (the same refusal or
hold as the reference). Two objects are built side by side, one per path, and fed the same inputs.

The paths agree to 1e-12 relative to each output's scale — not bit for bit: a BLAS product sums in its
own order — and, where an output comes from solving with a matrix near singular (Lambda, the observer's
wrench), to 1e-12 times that matrix's condition number, the rounding any solver's answer carries."""

from __future__ import annotations

import math
import os
from contextlib import contextmanager

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from vilc.protocol import codec, model_pb2
from vilc.protocol.codec import LAYOUT
from vilc.server import config as config_mod
from vilc.server import description, kernels
from vilc.server.backends.observer import MomentumObserver
from vilc.server.model import RobotModel
from vilc.server.safety import COUNTERS, Safety
from vilc.server.skills.base import Command, Desired, Impedance, TickContext
from vilc.server.skills.control.cartesian_law import CartesianLaw
from vilc.server.skills.control.damping import DampingRule
from vilc.server.skills.control.joint_impedance import JointImpedance
from vilc.server.skills.control.learned import MLP
from vilc.server.skills.trajectory.hold import Hold
from vilc.server.skills.trajectory.min_jerk_joints import MinJerkJoints
from vilc.server.skills.trajectory.playback import PosePlayback
from vilc.server.skills.trajectory.pose_interpolation import LinearPose, MinJerkPose

EXAMPLES = int(os.environ.get("VILC_HYPOTHESIS_EXAMPLES", "40"))
PROPS = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                              HealthCheck.function_scoped_fixture])
SEEDS = st.integers(0, 2**32 - 1)
TOL = 1e-12
PANDA = description.panda()
CFG = config_mod.load()
LAYOUT_SLOTS = LAYOUT.slots


@contextmanager
def path(mode: str):
    """Objects built inside are on the ``mode`` path; the process's choice is restored after."""
    before = kernels.mode()
    kernels.configure(mode)
    try:
        yield
    finally:
        kernels.configure(before)


def both(build):
    """(compiled object, reference object) built by ``build()``."""
    with path("compiled"):
        c = build()
    with path("reference"):
        r = build()
    assert c._fast and not r._fast  # the paths really differ
    return c, r


def assert_close(got, want, tol=TOL, what=""):
    """|got - want| <= tol · max(1, |want|_max), NaN where the reference has NaN."""
    got, want = np.asarray(got, float), np.asarray(want, float)
    assert got.shape == want.shape, what
    nan = np.isnan(want)
    assert np.array_equal(np.isnan(got), nan), f"{what}: NaN at other places: {got} vs {want}"
    scale = max(1.0, float(np.max(np.abs(want[~nan]), initial=0.0)))
    err = float(np.max(np.abs(got[~nan] - want[~nan]), initial=0.0))
    assert err <= tol * scale, f"{what}: differs by {err:.3g} (scale {scale:.3g}, tolerance {tol * scale:.3g})"


def joints(rng, near_limits=False) -> np.ndarray:
    lo, hi = PANDA.q_min, PANDA.q_max
    if near_limits:  # within 1e-3 rad of a limit, on each joint
        return np.where(rng.random(7) < 0.5, lo + 1e-3 * rng.random(7), hi - 1e-3 * rng.random(7))
    return lo + (hi - lo) * rng.random(7)


def singular_joints(rng) -> np.ndarray:
    """Postures where J loses rank: the elbow straight (q4 at its upper limit, near 0) and the wrist
    aligned (q6 near 0), plus a little noise."""
    q = joints(rng)
    q[3] = PANDA.q_max[3] - 1e-4 * rng.random()
    q[5] = 1e-4 * rng.standard_normal()
    return q


def spd(rng, n, lo, hi, diagonal) -> np.ndarray:
    w = lo + (hi - lo) * rng.random(n)
    if diagonal:
        return np.diag(w)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return (Q * w) @ Q.T


def rotation(rng, angle=None) -> np.ndarray:
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    return pin.exp3(axis * (rng.uniform(0, math.pi) if angle is None else angle))


# ---------------------------------------------------------------------------------------------------- cache
_CACHE_PROBE = """
import json, os
from vilc.server.kernels import torque
torque._warm()
d = torque.filter_torque
print(json.dumps({"dir": os.environ["NUMBA_CACHE_DIR"], "hits": sum(d.stats.cache_hits.values()),
                  "misses": sum(d.stats.cache_misses.values())}))
"""


def test_the_kernel_cache_is_the_users_and_survives_between_runs(tmp_path):
    """Without NUMBA_CACHE_DIR the cache is $XDG_CACHE_HOME/vilc/numba (not the package's folder, which may
    not be writable); the first run compiles into it, the next one loads from it."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    root = Path(__file__).resolve().parents[2]
    runs = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", _CACHE_PROBE], cwd=root, env=env, capture_output=True, text=True,
                             timeout=300)
        assert out.returncode == 0, out.stderr[-3000:]
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    assert runs[0]["dir"] == str(tmp_path / "vilc" / "numba")
    assert runs[0]["misses"] >= 1 and runs[0]["hits"] == 0  # compiled, into the user's cache
    assert any((tmp_path / "vilc" / "numba").rglob("*.nbi"))
    assert runs[1]["misses"] == 0 and runs[1]["hits"] >= 1  # loaded from it


# ---------------------------------------------------------------------------------------------------- model
@pytest.fixture(scope="module")
def models():
    return both(lambda: RobotModel(PANDA))


def _posture(seed):
    rng = np.random.default_rng(seed)
    kind = seed % 3
    q = joints(rng) if kind == 0 else joints(rng, near_limits=True) if kind == 1 else singular_joints(rng)
    return q, rng.standard_normal(7) * rng.choice([0.0, 0.1, 2.0])


@PROPS
@given(seed=SEEDS)
@example(seed=1)  # near the joint limits
@example(seed=2)  # near a singular posture
def test_model_outputs_and_dynamics(models, seed):
    mc, mr = models
    q, dq = _posture(seed)
    for m in models:
        m.update(q, dq, seed)
        m.dynamics()
    for name in ("M", "C", "gravity", "coriolis", "J", "O_T_EE", "twist", "dJ_dq", "Minv_Jt"):
        assert_close(getattr(mc, name), getattr(mr, name), what=name)
    cond = np.linalg.cond(mr.Lambda_inv)
    assert_close(mc.Lambda_inv, mr.Lambda_inv, what="Lambda_inv")
    assert_close(mc.Lambda, mr.Lambda, TOL * cond, what=f"Lambda (cond {cond:.3g})")


def test_libfranka_models_operational_inertia(models):
    """The real arm's model (M and J from libfranka's Model, here a stand-in that reports the URDF's): Lambda
    and M^-1 J^T on both paths, J̇ q̇ (its own finite difference) untouched by the kernel."""
    from types import SimpleNamespace

    from vilc.server.backends.base import RobotState
    from vilc.server.backends.libfranka_model import LibfrankaModel

    urdf = models[1]
    state = RobotState()

    class Dynamics:  # libfranka's flat column-major lists
        def mass(self, raw):
            return urdf.M.T.ravel().tolist()

        def zero_jacobian(self, raw):
            return urdf.J.T.ravel().tolist()

        def coriolis(self, raw):
            return urdf.coriolis.tolist()

        def gravity(self, raw):
            return urdf.gravity.tolist()

    out = []
    for mode in ("compiled", "reference"):
        with path(mode):
            src = SimpleNamespace(state=state, raw_state=None, dynamics=Dynamics())
            m = LibfrankaModel(PANDA, src)
        for k in range(3):
            q, dq = _posture(k)
            urdf.update(q, dq, k)
            state.q[:], state.dq[:] = q, dq
            src.raw_state = SimpleNamespace(O_T_EE=np.eye(4).ravel().tolist(), F_T_EE=np.eye(4).ravel().tolist(),
                                            time=SimpleNamespace(to_sec=lambda k=k: 0.001 * k))
            m.update(state.q, state.dq, k)
            m.dynamics()
            assert m.from_robot
            out.append((m.Lambda.copy(), m.Minv_Jt.copy(), m.dJ_dq.copy(), np.linalg.cond(m.Lambda_inv)))
    for (Lc, Mc, dc, _), (Lr, Mr, dr, cond) in zip(out[:3], out[3:]):
        assert_close(Mc, Mr, what="Minv_Jt")
        assert_close(Lc, Lr, TOL * cond, what="Lambda")
        assert np.array_equal(dc, dr)  # the finite difference's, the same arithmetic on both paths
    assert np.abs(out[2][2]).max() > 0  # the difference was taken


def test_model_with_nan_joints_gives_nan_as_the_reference(models):
    q = PANDA.home.copy()
    q[2] = np.nan
    for m in models:
        m.update(q, np.zeros(7), 7)
        m.dynamics()
    for name in ("M", "J", "Lambda", "Minv_Jt"):
        assert np.isnan(getattr(models[0], name)).any() == np.isnan(getattr(models[1], name)).any(), name


# ---------------------------------------------------------------------------------------------------- observer
@PROPS
@given(seed=SEEDS)
@example(seed=2)
def test_observer_steps(seed):
    rng = np.random.default_rng(seed)
    oc, orf = both(lambda: MomentumObserver(PANDA, 150.0, 0.001))
    q, dq = _posture(seed)
    for _ in range(5):
        q = q + dq * 1e-3
        tau = rng.standard_normal(7) * 10
        for o in (oc, orf):
            o.update(q, dq, tau)
        assert_close(oc.r, orf.r, what="r")
        assert_close(oc.tau_ext_hat, orf.tau_ext_hat, what="tau_ext_hat")
        J = orf.model.J
        cond = np.linalg.cond(J @ J.T + 1e-4 * np.eye(6))
        assert_close(oc.O_F_ext_hat_K, orf.O_F_ext_hat_K, TOL * cond, what=f"wrench (cond {cond:.3g})")


# ---------------------------------------------------------------------------------------------------- Cartesian law
def _law_inputs(seed, model):
    """A tick's context: the model at a random posture, a desired pose near or far, K and D."""
    rng = np.random.default_rng(seed)
    q, dq = _posture(seed)
    model.update(q, dq, seed)
    ctx = TickContext(state=_state(q, dq, rng), model=model)
    des = Desired()
    far = rng.random() < 0.3  # beyond max_error: the error is clipped
    des.position[:] = model.position + rng.standard_normal(3) * (0.5 if far else 0.02)
    angle = rng.choice([rng.uniform(0, 0.3), rng.uniform(0.5, math.pi), math.pi - 1e-6 * rng.random()])
    des.rotation[:] = model.rotation @ rotation(rng, angle)
    des.twist[:] = rng.standard_normal(6) * 0.1
    des.accel[:] = rng.standard_normal(6)
    imp = Impedance()
    zero = seed % 5 == 0  # zero stiffness
    imp.K[:] = 0.0 if zero else spd(rng, 6, 0.0, 2000.0, diagonal=rng.random() < 0.5)
    imp.D[:] = spd(rng, 6, 0.0, 80.0, diagonal=True)
    return ctx, des, imp


def _state(q, dq, rng):
    from vilc.server.backends.base import RobotState

    s = RobotState()
    s.q[:] = q
    s.dq[:] = dq
    s.O_F_ext_hat_K[:] = rng.standard_normal(6) * 5
    return s


LAWS = [dict(), dict(coriolis=False), dict(acceleration_feedforward=True),
        dict(inertia_shaping=True, K_M=np.diag([2.0, 2, 2, 0.1, 0.1, 0.1])),
        dict(inertia_shaping=True, K_M=np.diag([2.0, 2, 2, 0.1, 0.1, 0.1]), acceleration_feedforward=True),
        dict(K_null=np.full(7, 10.0), q_null=PANDA.home)]


@PROPS
@given(seed=SEEDS, which=st.integers(0, len(LAWS) - 1))
@example(seed=5, which=0)  # zero stiffness
@example(seed=2, which=3)  # near singular, inertia shaping
def test_cartesian_law(models, seed, which):
    mc, mr = models
    lc, lr = both(lambda: CartesianLaw(**LAWS[which]))
    outs = []
    for law, model in ((lc, mc), (lr, mr)):
        ctx, des, imp = _law_inputs(seed, model)
        law.start(ctx)
        cmd = Command()
        law.torque(ctx, des, imp, cmd)
        outs.append((cmd, law, model))
    (cc, lc, _), (cr, lr, _) = outs
    cond = np.linalg.cond(mr.Lambda_inv)
    tol = TOL * cond  # Lambda enters every output but dx
    assert cc.pose_error_clipped == cr.pose_error_clipped
    assert_close(lc.dx, lr.dx, what="dx")
    assert_close(lc.dv, lr.dv, what="dv")
    assert_close(cc.wrench, cr.wrench, tol, what="wrench")
    assert_close(cc.coriolis_wrench, cr.coriolis_wrench, tol, what="coriolis wrench")
    assert_close(cc.tau, cr.tau, tol, what="tau")


def test_orientation_error_near_pi_takes_the_quaternion_branch_as_the_reference():
    from vilc.server.kernels import law as klaw
    from vilc.server.skills.control.cartesian_law import orientation_error

    rng = np.random.default_rng(3)
    R, e = np.zeros((3, 3)), np.zeros(6)
    for angle in (math.pi, math.pi - 1e-9, math.pi - 0.2, 3.0, 0.0, 1e-12, 1.0):
        for _ in range(20):
            R_e, R_d = rotation(rng), rotation(rng)
            R_d = R_e @ rotation(rng, angle)
            eta, eps = orientation_error(R_e, R_d)
            assert abs(klaw.orientation_error(R_e, R_d, R, e) - eta) <= TOL
            assert_close(e[:3], eps, what=f"eps at {angle}")


# ---------------------------------------------------------------------------------------------------- safety
def _impedance(rng, diagonal, nan=False):
    imp = Impedance()
    imp.diagonal = diagonal
    imp.K[:] = spd(rng, 6, -100.0, 5000.0 if rng.random() < 0.5 else 300.0, diagonal)
    if rng.random() < 0.2:
        imp.K[:] = 0.0  # zero stiffness
    imp.D[:] = spd(rng, 6, -10.0, 800.0, diagonal or rng.random() < 0.5)
    imp.zeta[:] = rng.uniform(0.3, 1.5, 6)
    imp.mass[:] = rng.uniform(0.5, 10.0, 6)
    if nan:
        imp.K[rng.integers(6), rng.integers(6)] = np.nan
    return imp


@PROPS
@given(seed=SEEDS, diagonal=st.booleans(), rise=st.booleans(), floor=st.booleans(), nan=st.booleans())
@example(seed=0, diagonal=True, rise=True, floor=True, nan=False)
def test_stiffness_and_damping_limits(seed, diagonal, rise, floor, nan):
    sc, sr = both(lambda: Safety(PANDA, CFG.safety, 0.001))
    for s in (sc, sr):
        s.new_skill(rise, floor)
    for step in range(4):  # the rise limit acts from the second tick of a skill
        ic, ir = (_impedance(np.random.default_rng([seed, step]), diagonal, nan and step == 3) for _ in range(2))
        in_block = not (np.isfinite(ic.K[:3, :3]).all() and np.isfinite(ic.K[3:, 3:]).all())
        if in_block and not diagonal:
            # a full K with a NaN in a block (no stream message can carry one: they are validated): the
            # compiled path refuses to decompose it, and the engine holds (test_a_non_finite_full_stiffness_
            # holds_the_arm_on_both_paths). numpy's eigh raises, or returns NaN, or for some inputs finite
            # eigenvectors of nothing, which the reference then takes as the clipped K: not compared.
            with pytest.raises(np.linalg.LinAlgError):
                sc.limit_stiffness(ic)
            return
        sc.limit_stiffness(ic)
        sr.limit_stiffness(ir)
        assert_close(ic.K, ir.K, what=f"K, tick {step}")
        sc.limit_damping(ic)
        sr.limit_damping(ir)
        assert_close(ic.D, ir.D, what=f"D, tick {step}")
        assert np.array_equal(sc.counts, sr.counts), dict(zip(COUNTERS, zip(sc.counts, sr.counts)))


def test_a_non_finite_full_stiffness_holds_the_arm_on_both_paths():
    """A streamed full stiffness with a NaN, put past the stream's validation: on both paths the skill ends
    as non-finite and the arm holds (the idle skill, a finite command) on the next ticks."""
    from tests.unit.harness import Harness
    from vilc.protocol import common_pb2, skill_pb2
    from vilc.server.skills.base import StreamSample

    ends = []
    for mode in ("compiled", "reference"):
        h = Harness(kernels=mode)
        h.run(10)
        sid = h.submit(skill_pb2.SkillRequest(name="v", pose_stream=skill_pb2.PoseStream(),
                                              cartesian_impedance=skill_pb2.CartesianImpedance(
                                                  stiffness=[800] * 3 + [50] * 3, variable=True)))
        h.run(5)
        K = np.diag([800.0, 800, 800, 50, 50, 50])
        K[0, 1] = K[1, 0] = np.nan
        h.engine.inbox.offer(StreamSample(sid, 1, 1, 0.0, stiffness=K, stiffness_diagonal=False))
        h.run(20)
        end = h.last_status(sid)
        ends.append((end.state, end.reason))
        assert h.engine.current.id == 0 and np.isfinite(h.engine.tau).all()
    kernels.configure("compiled")
    assert ends[0] == ends[1] == (common_pb2.SKILL_FAILED, common_pb2.TERMINATION_NON_FINITE), ends


@PROPS
@given(seed=SEEDS, nan=st.booleans())
@example(seed=0, nan=False)
def test_torque_filter(seed, nan):
    rng = np.random.default_rng(seed)
    sc, sr = both(lambda: Safety(PANDA, CFG.safety, 0.001))
    prev = rng.standard_normal(7) * 20
    for s in (sc, sr):
        s.reset_torque(prev)
    for step in range(5):
        q = joints(rng, near_limits=rng.random() < 0.4)
        dq = PANDA.dq_max * rng.uniform(-1.2, 1.2, 7)
        tau = rng.standard_normal(7) * rng.choice([1.0, 30.0, 200.0])
        if nan and step == 4:
            q[rng.integers(7)] = np.nan
        tc, tr = tau.copy(), tau.copy()
        sc.filter_torque(tc, q, dq)
        sr.filter_torque(tr, q, dq)
        assert_close(tc, tr, what="tau")
        assert_close(sc.tau_prev, sr.tau_prev, what="tau_prev")
        assert np.array_equal(sc.counts, sr.counts), dict(zip(COUNTERS, zip(sc.counts, sr.counts)))


@PROPS
@given(seed=SEEDS, kind=st.sampled_from(["sqrt", "ratio", "explicit"]), diagonal=st.booleans())
def test_damping_rules(models, seed, kind, diagonal):
    rng = np.random.default_rng(seed)
    zeta, D = rng.uniform(0.5, 1.5), spd(rng, 6, 0.0, 100.0, diagonal)
    rc, rr = both(lambda: DampingRule(kind, zeta=zeta, D=D if kind == "explicit" else None))
    K = spd(rng, 6, 0.0, 3000.0, diagonal)
    if seed % 4 == 0:
        K[:] = 0.0
    out = []
    for rule, model in zip((rc, rr), models):
        model.update(*_posture(seed), seed)
        imp = Impedance()
        imp.K[:] = K
        imp.diagonal = diagonal
        rule.prepare(TickContext(state=_state(*_posture(seed), rng), model=model), imp)
        assert imp.derive_damping == (kind != "explicit")
        rule.derive(imp)
        out.append(imp)
    cond = np.linalg.cond(models[1].Lambda_inv)  # the ratio rule's masses are Lambda's diagonal
    assert_close(out[0].D, out[1].D, cond * TOL if kind == "ratio" else TOL, what="D")
    assert_close(out[0].zeta, out[1].zeta, what="zeta")
    assert_close(out[0].mass, out[1].mass, cond * TOL, what="mass")


# ---------------------------------------------------------------------------------------------------- joints
@PROPS
@given(seed=SEEDS, derive=st.booleans(), coriolis=st.booleans(), ff=st.booleans())
def test_joint_impedance(models, seed, derive, coriolis, ff):
    rng = np.random.default_rng(seed)
    K = rng.uniform(0.0, 800.0, 7) * (seed % 4 != 0)  # zero stiffness on a quarter
    D = None if derive else rng.uniform(0.0, 50.0, 7)
    cc, cr = both(lambda: JointImpedance(K, D, coriolis=coriolis, acceleration_feedforward=ff))
    q, dq = _posture(seed)
    des = Desired()
    des.q[:], des.dq[:], des.ddq[:] = joints(rng), rng.standard_normal(7), rng.standard_normal(7)
    out = []
    for ctrl, model in zip((cc, cr), models):
        model.update(q, dq, seed)
        ctx = TickContext(state=_state(q, dq, rng), model=model)
        imp, cmd = Impedance(), Command()
        imp.K[:] = 1.0
        ctrl.impedance(ctx, des, imp)
        ctrl.torque(ctx, des, imp, cmd)
        out.append((imp, cmd))
    for name in ("K_q", "D_q", "K", "D"):
        assert_close(getattr(out[0][0], name), getattr(out[1][0], name), what=name)
    for name in ("tau", "wrench", "coriolis_wrench"):
        assert_close(getattr(out[0][1], name), getattr(out[1][1], name), what=name)


# ---------------------------------------------------------------------------------------------------- generators
def _run_generator(make, models, seed, times):
    rng = np.random.default_rng(seed)
    gc, gr = both(make)
    q, dq = _posture(seed)
    outs = ([], [])
    for gen, model, out in zip((gc, gr), models, outs):
        model.update(q, dq, seed)
        ctx = TickContext(state=_state(q, dq, rng), model=model)
        gen.start(ctx)
        for t in times:
            ctx.t = t
            d = Desired()
            gen.step(ctx, d)
            out.append(d)
    for dc, dr in zip(*outs):
        assert dc.space == dr.space and dc.finished == dr.finished
        for name in ("q", "dq", "ddq", "position", "rotation", "twist", "accel"):
            assert_close(getattr(dc, name), getattr(dr, name), what=name)


TIMES = [-0.1, 0.0, 1e-9, 0.001, 0.37, 0.999, 1.0, 1.5]


@PROPS
@given(seed=SEEDS, angle=st.sampled_from([0.0, 1e-7, 0.3, 2.0, math.pi - 1e-3]), linear=st.booleans())
def test_pose_interpolation(models, seed, angle, linear):
    rng = np.random.default_rng(seed)
    p, R = rng.standard_normal(3) * 0.3, rotation(rng)

    def make():
        m = models[0]
        m.update(*_posture(seed), seed)
        R1 = m.rotation @ rotation(np.random.default_rng(seed), angle)
        return (LinearPose if linear else MinJerkPose)(p, R1 if angle else R, 1.0)

    _run_generator(make, models, seed, TIMES)


@PROPS
@given(seed=SEEDS)
def test_joint_interpolation_and_hold(models, seed):
    rng = np.random.default_rng(seed)
    goal = joints(rng)
    _run_generator(lambda: MinJerkJoints(goal, 1.0), models, seed, TIMES)
    _run_generator(lambda: Hold(), models, seed, TIMES[:2])
    p, R = rng.standard_normal(3), rotation(rng)
    _run_generator(lambda: Hold(position=p, rotation=R, q=goal), models, seed, TIMES[:2])


@PROPS
@given(seed=SEEDS)
def test_playback(models, seed):
    rng = np.random.default_rng(seed)
    n = 5
    P = rng.standard_normal((n, 3)) * 0.1
    Rs = np.array([rotation(rng, rng.choice([0.0, 0.1, 1.0])) for _ in range(n)])
    k = rng.uniform(100, 1000, (n, 3))
    _run_generator(lambda: PosePlayback(P, Rs, 10.0, np.array([0, 0, -0.03]), 0.5, k), models, seed,
                   [0.0, 0.01, 0.15, 0.3999, 0.4, 0.6, 1.0])


# ---------------------------------------------------------------------------------------------------- learned
ACTS = [model_pb2.ACTIVATION_IDENTITY, model_pb2.ACTIVATION_RELU, model_pb2.ACTIVATION_TANH,
        model_pb2.ACTIVATION_SIGMOID, model_pb2.ACTIVATION_ELU, model_pb2.ACTIVATION_SOFTPLUS]


def random_model(rng, widths, acts=None) -> model_pb2.ImpedanceModel:
    """A valid exported model (model.proto) with random weights."""
    m = model_pb2.ImpedanceModel(name="random", k_min=100.0, k_max=1500.0, input_clip=float(rng.choice([0.0, 4.0])))
    m.input_mean[:] = rng.standard_normal(18)
    m.input_std[:] = rng.uniform(0.2, 2.0, 18)
    m.orientation_reference[:] = [0.0, 1.0, 0.0, 0.0]
    w = 18
    for i, n in enumerate([*widths, 3]):
        layer = m.layers.add(in_features=w, out_features=n)
        layer.weight[:] = rng.standard_normal(n * w) / math.sqrt(w)
        layer.bias[:] = rng.standard_normal(n) * 0.1
        layer.activation = model_pb2.ACTIVATION_SIGMOID if n == 3 and i == len(widths) else (
            acts[i] if acts else model_pb2.ACTIVATION_RELU)
        w = n
    m.content_hash = codec.model_hash(m)
    return m


@PROPS
@given(seed=SEEDS, acts=st.lists(st.sampled_from(ACTS), min_size=1, max_size=3), nan=st.booleans())
@example(seed=0, acts=[model_pb2.ACTIVATION_RELU, model_pb2.ACTIVATION_RELU], nan=False)
def test_mlp_forward_and_features(seed, acts, nan):
    rng = np.random.default_rng(seed)
    widths = [int(rng.integers(1, 40)) for _ in acts]
    proto = random_model(rng, widths, acts)
    mc, mr = both(lambda: MLP(proto))
    for _ in range(5):
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1, -1]) @ rotation(rng, rng.choice([0.0, 1e-9, 0.5, 3.0, math.pi - 1e-4]))
        T[:3, 3] = rng.standard_normal(3)
        twist, wrench = rng.standard_normal(6), rng.standard_normal(6) * rng.choice([1.0, 1e3])
        if nan:
            wrench[rng.integers(6)] = np.nan
        fc, fr = mc.features_of(T, twist, wrench).copy(), mr.features_of(T, twist, wrench).copy()
        assert_close(fc, fr, what="features")
        assert_close(mc(fc), mr(fr), what="stiffness")


def test_log3_of_rotations_near_pi_and_zero_is_pinocchios():
    from vilc.server.kernels import mlp as kmlp

    rng = np.random.default_rng(5)
    f = np.zeros(18)
    for angle in (0.0, 1e-12, 1e-7, 0.5, 3.0, math.pi - 1e-6, math.pi - 1e-3):
        for _ in range(20):
            R = rotation(rng, angle)
            T = np.eye(4)
            T[:3, :3] = R
            kmlp.features(T, np.eye(3), np.zeros(6), np.zeros(6), np.zeros((3, 3)), np.zeros(4), f)
            assert_close(f[3:6], pin.log3(R), 1e-9 if angle > 3.1 else TOL, what=f"log3 at {angle}")


# ---------------------------------------------------------------------------------------------------- measurement
@pytest.mark.parametrize("noise", [{}, {"q_std": 1e-4, "dq_std": 1e-3}, {"tau_J_std": 0.0}])
def test_measurement_is_the_reference_bit_for_bit(noise):
    """Copies, a sum and the seeded noise added in the same order: the same bits on both paths."""
    from tests.unit.harness import Harness

    runs = []
    for mode in ("compiled", "reference"):
        h = Harness(kernels=mode, mujoco={"noise": noise})
        h.backend.write(np.full(7, 0.5))
        states = []
        for _ in range(3):
            s = h.backend.read()
            states.append(np.concatenate([s.q, s.dq, s.tau_J, s.O_T_EE.ravel()]))
        runs.append(np.array(states))
    kernels.configure("compiled")
    assert np.array_equal(runs[0], runs[1])


# ---------------------------------------------------------------------------------------------------- telemetry
@pytest.mark.parametrize("cartesian", [True, False])
def test_state_record_is_the_reference_bit_for_bit(models, cartesian):
    """The same bytes on both paths (the wall time aside), counters past 2^32 wrapping as numpy's do."""
    from vilc.server.skills.base import Space
    from vilc.server.telemetry import Telemetry, TickRecord

    rng = np.random.default_rng(4)
    q, dq = _posture(3)
    state = _state(q, dq, rng)
    state.tau_J[:], state.tau_ext_hat[:], state.time, state.gripper_width = rng.standard_normal(7), 1.0, 12.345, 0.07
    des, imp, cmd = Desired(), Impedance(), Command()
    des.space = Space.CARTESIAN if cartesian else Space.JOINT
    des.q[:], des.position[:], des.rotation[:] = joints(rng), rng.standard_normal(3), rotation(rng)
    imp.K[:], imp.D[:], imp.K_q[:], imp.D_q[:] = rng.standard_normal((6, 6)), rng.random((6, 6)), 3.0, 4.0
    cmd.wrench[:], cmd.coriolis_wrench[:] = rng.standard_normal(6), rng.standard_normal(6)
    counts = np.array([0, 1, 2**32 + 5, 7, 0, 9, 10, 11, 2**40 + 3, 13], dtype=np.uint64)
    records = []
    model = models[1]  # one model for both records: this is the record's test, not the model's
    model.update(q, dq, 3)
    if cartesian:
        model.dynamics()
    for mode in ("compiled", "reference"):
        with path(mode):
            t = Telemetry(1.0, 0.001)
        tick = TickRecord(seq=5, skill_id=3, skill_state=2, compute_ns=100, period_ns=2**33, backend_ns=50,
                          deadline_misses=1, publish_ns=7, model_ns=8, stream_seq=2**64 - 1, stream_sent_time=0.5,
                          stream_refused=4, stream_superseded=2**32 + 6, stream_stale=1, stream_jump=2, stream_lead=3)
        t.record(tick, state, model, des, imp, cmd, np.full(7, 1.5), counts)
        rec = t.ring[5].copy()
        wall = LAYOUT_SLOTS["wall_time"].offset
        rec[wall:wall + 8] = 0
        records.append(rec)
    assert np.array_equal(records[0], records[1])


# ---------------------------------------------------------------------------------------------------- episodes
def episode(mode: str, freeze: bool = False) -> tuple[dict, list]:
    """Every kind of skill one after the other on an in-process server (seeded noise), on the ``mode`` path:
    the telemetry columns and the statuses. ``freeze``: the kernels may not compile after the warm-up
    (the server's setting), so a call with argument types the warm-up did not foresee raises."""
    from tests.unit.harness import Harness
    from vilc.protocol import geometry, skill_pb2
    from vilc.server.skills.base import StreamSample

    if freeze:
        kernels.warm_up(freeze=True)
    h = Harness(kernels=mode, mujoco={"seed": 3})
    h.backend.reset(seed=7)
    h.engine.reset(h.backend.state)
    rng = np.random.default_rng(11)
    h.run(20)
    T = h.model.O_T_EE.copy()
    quat = geometry.matrix_to_quat(T[:3, :3])

    def pose(msg, dp=(0.0, 0.01, -0.005)):
        msg.position[:] = T[:3, 3] + np.asarray(dp)
        msg.quaternion[:] = quat

    def req(**kw):
        r = skill_pb2.SkillRequest(name="k", **{k: v for k, v in kw.items() if k != "term"})
        if "term" in kw:
            r.termination.CopyFrom(kw["term"])
        return r

    time_limit = skill_pb2.Termination(time=skill_pb2.TimeLimit(seconds=0.25))
    q_goal = PANDA.home + np.array([0.02, -0.02, 0.01, -0.02, 0.01, 0.02, -0.02])
    runs = []
    runs.append(req(min_jerk_joints=skill_pb2.MinJerkJoints(q_goal=q_goal, duration=0.25),
                    joint_impedance=skill_pb2.JointImpedance()))
    r = req(min_jerk_pose=skill_pb2.MinJerkPose(duration=0.25),
            cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[600] * 3 + [40] * 3, damping_ratio=1.0))
    pose(r.min_jerk_pose.goal)
    runs.append(r)
    r = req(linear_pose=skill_pb2.LinearPose(duration=0.25), cartesian_impedance=skill_pb2.CartesianImpedance(
        stiffness=[800] * 3 + [50] * 3, damping_ratio=0.8, nullspace=skill_pb2.NullSpace(stiffness=[5.0])))
    pose(r.linear_pose.goal, (0.0, -0.01, 0.0))
    runs.append(r)
    K = spd(rng, 6, 50.0, 300.0, diagonal=False)
    K[:3, :3] *= 5
    r = req(relative_pose=skill_pb2.RelativePose(duration=0.25, linear=True),
            cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=K.ravel(), acceleration_feedforward=True,
                                                             no_coriolis=True, damping_ratio=1.0))
    r.relative_pose.delta.position[:] = [0.005, 0.0, 0.005]
    r.relative_pose.delta.quaternion[:] = geometry.matrix_to_quat(pin.exp3(np.array([0.0, 0.0, 0.05])))
    runs.append(r)
    r = req(relative_pose=skill_pb2.RelativePose(duration=0.25, frame=skill_pb2.POSE_FRAME_EE),
            cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[600] * 3 + [40] * 3, inertia_shaping=True,
                                                             inertia=[4.0] * 3 + [0.2] * 3))
    r.relative_pose.delta.position[:] = [0.0, 0.01, 0.0]
    r.relative_pose.delta.quaternion[:] = [1.0, 0.0, 0.0, 0.0]
    runs.append(r)
    r = req(relative_pose=skill_pb2.RelativePose(duration=0.25),
            cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[600] * 3 + [40] * 3, geometric_stiffness=True))
    r.relative_pose.delta.position[:] = [0.0, -0.01, 0.0]
    r.relative_pose.delta.quaternion[:] = [1.0, 0.0, 0.0, 0.0]
    runs.append(r)
    n = 4
    playback = skill_pb2.PosePlayback(rate_hz=20.0, extend_s=0.1, goal_offset=[0.0, 0.0, -0.01])
    playback.positions[:] = (T[:3, 3] + np.outer(np.arange(n), [0.0, 0.002, 0.0])).ravel()
    playback.quaternions[:] = np.tile(quat, n)
    playback.stiffness[:] = np.tile([700.0, 700.0, 400.0], n)
    runs.append(req(pose_playback=playback, cartesian_impedance=skill_pb2.CartesianImpedance(
        stiffness=[800] * 3 + [50] * 3, damping_ratio=1.0)))
    runs.append(req(hold=skill_pb2.Hold(), term=time_limit, learned_impedance=skill_pb2.LearnedImpedance(
        model=random_model(rng, [32, 16]), damping_ratio=1.0)))
    runs.append(req(hold=skill_pb2.Hold(), term=time_limit, guide_mode=skill_pb2.GuideMode(damping=[1.0] * 7)))
    streams = [req(pose_stream=skill_pb2.PoseStream(), term=time_limit,
                   cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[800] * 3 + [50] * 3, variable=True,
                                                                    damping_ratio=1.0)),
               req(joint_stream=skill_pb2.JointStream(), term=time_limit, joint_impedance=skill_pb2.JointImpedance())]
    for r in runs:
        h.submit(r)
        h.run(300)
    seq = 0
    for i, r in enumerate(streams):
        sid = h.submit(r)
        h.run(1)
        for k in range(250):
            seq += 1
            s = StreamSample(sid, 1, seq, 0.0)
            if i == 0:
                s.position = T[:3, 3] + [0.0, 0.01 * math.sin(k * 0.02), 0.0]
                s.rotation = T[:3, :3].copy()
                Kk = np.diag([800.0, 800.0, 600.0 + 300.0 * math.sin(k * 0.01), 50.0, 50.0, 50.0])
                full = k % 50 >= 25  # diagonal, then full stiffness messages
                if full:
                    Kk[0, 1] = Kk[1, 0] = 60.0
                s.stiffness, s.stiffness_diagonal = Kk, not full
            else:
                s.q = h.state.q + 0.01 * math.sin(k * 0.02)
            if k % 2 == 0:
                h.engine.inbox.offer(s)
            h.run(1)
        h.run(100)
    statuses = [(s.skill_id, s.state, s.reason, s.start_seq, s.end_seq, s.detail) for s in h.statuses]
    return h.columns(), statuses


def test_an_episode_of_every_skill_is_the_same_on_both_paths():
    """The same seeded episode: the same skill statuses (states, reasons, the ticks they ended at, the
    details) and the same states, to rounding that stays at 1e-9 over the 3 500 closed-loop ticks."""
    cols_c, st_c = episode("compiled")
    cols_r, st_r = episode("reference")
    kernels.configure("compiled")
    assert st_c == st_r
    assert len(st_c) >= 2 * 11  # every skill started and ended
    assert not any("error" in s[5] for s in st_c), [s for s in st_c if "error" in s[5]]
    for name in ("q", "dq", "tau_J", "tau_ext_hat", "O_T_EE", "O_F_ext_hat_K", "tau_c", "O_F_c", "K", "D",
                 "K_q", "D_q", "safety"):
        if name in cols_c:
            assert_close(cols_c[name], cols_r[name], 1e-9, what=name)


def test_frozen_kernels_run_every_skill():
    """As the server runs them: warmed up, then not allowed to compile. A kernel called with argument types
    the warm-up did not foresee would raise (the skill would end as a controller error): none does, so no
    compile can land in a tick. In a fresh process, since freezing is for the whole process."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-m", "tests.unit.test_kernels"], cwd=root, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    statuses = json.loads(out.stdout.strip().splitlines()[-1])["statuses"]
    assert len(statuses) >= 2 * 11
    assert not [s for s in statuses if "error" in s[5]], statuses


if __name__ == "__main__":  # the frozen run, in its own process (test_frozen_kernels_run_every_skill)
    import json
    import sys

    _, statuses = episode("compiled", freeze=True)
    print(json.dumps({"statuses": [list(s) for s in statuses]}))
    sys.exit(0)
