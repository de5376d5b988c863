"""The pose offset (VICES's other half, issue 14): streamed into a variable-impedance skill, or given
by an RL residual inside the tick, it shifts the generator's desired position, bounded per axis;
the task measures the corridor from the planned path, so an offset cannot hide a deviation."""

from __future__ import annotations

import numpy as np
import pytest

from tests.unit.harness import Harness
from vilc.gym import models
from vilc.protocol import common_pb2, geometry, limits, model_pb2, skill_pb2, stream_pb2
from vilc.server.errors import Refusal
from vilc.server.skills.control.learned import MLP
from vilc.server.streams import to_sample

RNG = np.random.default_rng(11)
OFFSET = np.array([0.004, -0.003, -0.02])


def _hold_here(h: Harness, variable: bool) -> skill_pb2.SkillRequest:
    """A pose stream at the arm's pose under Cartesian impedance (variable: it takes streamed values)."""
    return skill_pb2.SkillRequest(name="here", pose_stream=skill_pb2.PoseStream(),
                                  cartesian_impedance=skill_pb2.CartesianImpedance(
                                      stiffness=[800] * 3 + [40] * 3, variable=variable))


def _msg(h: Harness, sid: int, seq: int, position=None, **kw) -> stream_pb2.StreamTarget:
    """A target at ``position`` (default: where the arm is), in the arm's orientation."""
    pose = common_pb2.Pose(position=(h.model.position if position is None else position).tolist(),
                           quaternion=geometry.matrix_to_quat(h.model.rotation).tolist())
    return stream_pb2.StreamTarget(skill_id=sid, sender=9, seq=seq, sent_time=1.0, pose=pose, **kw)


def _offer(h: Harness, msg: stream_pb2.StreamTarget) -> None:
    inbox = h.engine.inbox
    inbox.offer(to_sample(msg, h.engine.stream_target(msg.skill_id), h.desc, inbox))
    inbox.arrived(msg.sender, msg.seq)


def test_a_streamed_offset_shifts_the_desired_position_at_a_bounded_speed_until_the_next_one():
    h = Harness()
    speed, dt = h.cfg.safety.max_offset_speed, h.cfg.tick_s
    sid = h.submit(_hold_here(h, variable=True))
    h.run(3)
    p0 = h.model.position.copy()
    _offer(h, _msg(h, sid, 1, p0, pose_offset=OFFSET.tolist()))
    h.run(2)  # two ticks: the target has moved two steps of the ramp toward the offset
    u = OFFSET / np.linalg.norm(OFFSET)
    np.testing.assert_allclose(h.engine.desired.position, p0 + 2 * speed * dt * u, atol=1e-12)
    n = int(np.ceil(np.linalg.norm(OFFSET) / (speed * dt)))
    h.run(n)  # there, and kept while no new message comes
    np.testing.assert_allclose(h.engine.desired.position, p0 + OFFSET, atol=1e-12)
    cols = h.columns()  # the telemetry's desired pose is the one the arm was pulled to
    np.testing.assert_allclose(cols["O_T_EE_d"][-1, 12:15], p0 + OFFSET, atol=1e-9)
    ramp = np.linalg.norm(np.diff(cols["O_T_EE_d"][-n - 2:, 12:15], axis=0), axis=1)
    assert ramp.max() <= speed * dt + 1e-12  # never a step
    assert h.model.position[2] < p0[2] - 0.005  # the arm follows it
    _offer(h, _msg(h, sid, 2, p0, pose_offset=[0.0, 0.0, 0.0]))
    h.run(n + 1)
    np.testing.assert_allclose(h.engine.desired.position, p0, atol=1e-12)


@pytest.mark.parametrize("offset, field, reason", [
    ([0.0, 0.0, -0.051], "pose_offset[2]", "below the minimum -0.05"),
    ([0.06, 0.0, 0.0], "pose_offset[0]", "above the maximum 0.05"),
    ([0.0, float("nan"), 0.0], "pose_offset[1]", "not a finite number"),
    ([0.0, 0.01], "pose_offset", "has 2 values; expected 3"),
])
def test_a_bad_offset_is_refused_naming_the_axis(offset, field, reason):
    h = Harness()
    sid = h.submit(_hold_here(h, variable=True))
    h.run(2)
    with pytest.raises(Refusal) as exc:
        to_sample(_msg(h, sid, 1, pose_offset=offset), h.engine.stream_target(sid), h.desc)
    assert exc.value.field == field and reason in exc.value.reason


def test_a_skill_with_constant_impedance_does_not_take_an_offset():
    h = Harness()
    sid = h.submit(_hold_here(h, variable=False))
    h.run(2)
    with pytest.raises(Refusal) as exc:
        to_sample(_msg(h, sid, 1, pose_offset=OFFSET.tolist()), h.engine.stream_target(sid), h.desc)
    assert exc.value.field == "pose_offset" and "does not take pose_offset" in exc.value.reason


# ------------------------------------------------------------------------------ the residual's offset
def _residual(width: int = 6, offset_range=(0.01, 0.02, 0.03), offset_max=()) -> model_pb2.ResidualPolicy:
    layers, n = [], 19
    for i, out in enumerate((8, width)):
        act = model_pb2.ACTIVATION_TANH if i == 0 else model_pb2.ACTIVATION_IDENTITY
        layers.append(model_pb2.DenseLayer(in_features=n, out_features=out, weight=(RNG.normal(size=out * n) * 0.5).tolist(),
                                           bias=(RNG.normal(size=out) * 0.5).tolist(), activation=act))
        n = out
    return model_pb2.ResidualPolicy(input_mean=models.OBS_MEAN.tolist(), input_std=models.OBS_STD.tolist(),
                                    input_clip=models.OBS_CLIP, layers=layers, action_clip=1.0,
                                    log_range=np.log(3.0), phase_duration_s=6.5, offset_range=list(offset_range),
                                    offset_max=list(offset_max))


@pytest.mark.parametrize("mode", ["compiled", "reference"])
@pytest.mark.parametrize("offset_max", [(), (0.05, 0.0, -0.005)])
def test_the_tick_evaluates_the_residuals_offset_as_the_reference_does(mode, offset_max):
    """The tick's offset (the compiled kernel, or numpy's reference path) is the client's numpy
    reference's; with ``offset_max`` it never rises above the bound, and the bound binds."""
    from tests.unit.test_kernels import path

    full = models.with_residual(models.constant_model(), _residual(offset_max=offset_max))
    with path(mode):
        mlp = MLP(full, (0.0, 5000.0))
    obs = models.OBS_MEAN + models.OBS_STD * RNG.normal(size=(100, 19))
    obs[:, 18] = RNG.uniform(0, 1, 100)
    got_k, got_off = [], []
    for o in obs:
        got_k.append(mlp.residual.scale(mlp(o[:18]), o[:18], o[18] * 6.5).copy())
        got_off.append(mlp.residual.offset.copy())
    np.testing.assert_allclose(got_k, models.stiffness(full, obs), rtol=1e-12)
    np.testing.assert_allclose(got_off, models.pose_offset(full, obs), rtol=1e-12, atol=1e-15)
    off = np.array(got_off)
    assert np.all(np.abs(off) <= np.array([0.01, 0.02, 0.03]) + 1e-15) and np.ptp(off[:, 2]) > 0.01
    if offset_max:
        assert np.all(off <= np.array(offset_max)) and np.all(off[:, 0] < 0.05)
        assert np.mean(off[:, 1] == 0.0) > 0.05 and np.mean(off[:, 2] == -0.005) > 0.05  # held at the bound
        assert off[:, 1].min() < -0.005 and off[:, 2].min() < -0.015  # and free below it
    else:
        assert off[:, 1].max() > 0.005
    # without offset_range, the same network's first three outputs alone, and no offset
    assert np.all(models.pose_offset(models.constant_model(), obs) == 0.0)


@pytest.mark.parametrize("offset_range, offset_max, field, reason", [
    ((), (0.0, 0.0, 0.0), "model.residual.offset_max", "set offset_range too"),
    ((0.0, 0.0, 0.03), (0.0, 0.0), "model.residual.offset_max", "expected 3"),
    ((0.0, 0.0, 0.03), (0.0, 0.0, -0.031), "model.residual.offset_max[2]", "would be a constant"),
    ((0.0, 0.0, 0.03), (-0.001, 0.0, 0.0), "model.residual.offset_max[0]", "would be a constant"),
    ((0.0, 0.0, 0.03), (0.0, 0.06, 0.0), "model.residual.offset_max[1]", "above the maximum"),
    ((0.0, 0.0, 0.03), (0.0, 0.0, float("nan")), "model.residual.offset_max[2]", "not a finite number"),
])
def test_a_bad_offset_bound_is_refused_naming_the_field(offset_range, offset_max, field, reason):
    res = _residual(6 if offset_range else 3, offset_range, offset_max)
    with pytest.raises(Refusal) as exc:
        MLP(models.with_residual(models.constant_model(), res), (0.0, 5000.0))
    assert exc.value.field == field and reason in exc.value.reason


@pytest.mark.parametrize("width, offset_range, field", [
    (6, (0.0, 0.0, 0.06), "model.residual.offset_range[2]"),
    (6, (-0.01, 0.0, 0.0), "model.residual.offset_range[0]"),
    (6, (0.01, 0.01), "model.residual.offset_range"),
    (3, (0.0, 0.0, 0.03), "model.residual.layers[1].out_features"),
    (6, (), "model.residual.layers[1].out_features"),
])
def test_a_bad_offset_head_is_refused_naming_the_field(width, offset_range, field):
    with pytest.raises(Refusal) as exc:
        MLP(models.with_residual(models.constant_model(), _residual(width, offset_range)), (0.0, 5000.0))
    assert exc.value.field == field


def test_the_learned_controller_moves_the_target_by_the_offset_and_holds_it_on_a_bad_tick():
    """In a running skill: the desired position is the generator's plus the residual's offset (reached
    at the ramp's speed)."""
    h = Harness()
    res = _residual(offset_range=(0.0, 0.0, 0.03))
    res.layers[-1].weight[:] = [0.0] * len(res.layers[-1].weight)  # a constant action: the bias
    res.layers[-1].bias[:] = [0.0, 0.0, 0.0, 0.0, 0.0, -0.5]
    model = models.with_residual(models.constant_model(), res)
    req = skill_pb2.SkillRequest(name="learned", pose_stream=skill_pb2.PoseStream(),
                                 learned_impedance=skill_pb2.LearnedImpedance(model=model))
    h.run(2)
    p0 = h.model.position.copy()
    h.submit(req)
    h.run(200)  # 15 mm at 0.1 m/s: 150 ticks of the ramp
    np.testing.assert_allclose(h.engine.desired.position, p0 + [0.0, 0.0, -0.015], atol=1e-9)
    ctrl = h.engine.current.controller
    assert ctrl.offset is not None and ctrl.non_finite == 0
    assert limits.MAX_POSE_OFFSET_M == 0.05


def test_a_controller_that_presses_with_its_offset_plays_the_path_to_the_seat():
    """The thesis's playback ends 3 cm below the seat, so that a constant stiffness presses the brick;
    a controller with a vertical offset of its own presses with that, and its playback ends at the seat
    (with both, the press climbed after the brick was home)."""
    from vilc.gym import task as T
    from vilc.tools.duplo import pipeline as P

    seat = (0.0, 0.0, 0.0)
    assert P.GOAL_OFFSET == (0.0, 0.0, -0.03)
    pressing = models.with_residual(models.constant_model(), _residual(offset_range=(0.0, 0.0, 0.05)))
    lateral = models.with_residual(models.constant_model(), _residual(offset_range=(0.01, 0.0, 0.0)))
    stiffness_only = models.with_residual(models.constant_model(), _residual(width=3, offset_range=()))
    assert T.playback_goal_offset(T.presses_with_offset(("model", pressing))) == seat
    for ctrl in (("model", lateral), ("model", stiffness_only), ("model", models.constant_model()),
                 ("constant", 800.0), ("schedule", T.HandSchedule()), ("stream", 800.0)):
        assert T.playback_goal_offset(T.presses_with_offset(ctrl)) == P.GOAL_OFFSET, ctrl[0]
    assert T.playback_goal_offset(T.presses_with_offset(("schedule", T.HAND_PRESS))) == seat
    assert T.playback_goal_offset(True) == seat  # the environment's policy with a vertical offset


@pytest.mark.parametrize("squash", [False, True])
def test_an_exported_ppo_policy_with_an_offset_equals_the_library(squash):
    """A PPO policy over stiffness and a vertical offset (a 4-wide action), clipped or tanh-squashed: the
    export's 6-wide head gives the library's stiffness and offset, with zero offset on the axes the
    environment has none."""
    import torch
    from tests.unit.test_residual import box_env
    from vilc.tools.rl import policy as RLP

    model = RLP.make_ppo(box_env(4), seed=3, standardisation=RLP.residual_standardisation(0.031), squash=squash)
    with torch.no_grad():
        for p in model.policy.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    offset_m = (0.0, 0.0, 0.04)
    imitation = models.constant_model()
    res = RLP.to_residual(model, np.log(3.0), 6.5, offset_m)
    z = models.OBS_NAMES.index("z")
    assert res.input_mean[z] == pytest.approx(0.051) and res.input_std[z] == pytest.approx(0.01)  # the export carries it
    full = models.with_residual(imitation, res)
    obs = (models.OBS_MEAN + models.OBS_STD * RNG.normal(size=(200, 19))).astype(np.float32)
    obs[:, z] = RNG.uniform(0.025, 0.08, 200)  # the press's heights, where the finer scale matters
    obs[:, 18] = RNG.uniform(0, 1, 200)
    lib_off = RLP.library_offset(model, obs, offset_m)
    np.testing.assert_allclose(models.pose_offset(full, obs.astype(float)), lib_off, atol=2e-6)  # float32 in torch
    np.testing.assert_allclose(models.stiffness(full, obs.astype(float)), RLP.library_stiffness(model, imitation, obs, np.log(3.0)),
                               rtol=2e-5)
    assert np.all(lib_off[:, :2] == 0.0) and np.ptp(lib_off[:, 2]) > 0.01
    with pytest.raises(ValueError, match="offset_m"):
        RLP.to_residual(model, np.log(3.0), 6.5)  # a 4-wide policy exported as if it had no offset
    # an offset that only presses (vilc rl's default): the export carries the bound, and agrees
    bound = (0.05, 0.05, 0.0)
    pressed = models.with_residual(imitation, RLP.to_residual(model, np.log(3.0), 6.5, offset_m, bound))
    lib_press = RLP.library_offset(model, obs, offset_m, bound)
    np.testing.assert_allclose(models.pose_offset(pressed, obs.astype(float)), lib_press, atol=2e-6)
    np.testing.assert_array_equal(lib_press[:, 2], np.minimum(lib_off[:, 2], 0.0))
    assert 0.1 < np.mean(lib_press[:, 2] == 0.0) < 0.9


@pytest.mark.parametrize("squash", [False, True])
def test_the_policy_can_start_with_a_press(squash):
    """``offset_init``: the deterministic policy starts at imitation's stiffness with that constant
    offset, and the export carries it; vilc rl's press ends at §5.1's 3 cm below the path."""
    from tests.unit.test_residual import box_env
    from vilc.tools.rl import policy as RLP
    from vilc.tools.rl import run as R

    assert R.initial_offset(R.RLConfig()) == [pytest.approx(-0.6)]  # -3 cm on the 5 cm range
    assert R.initial_offset(R.RLConfig(offset_m=(0.0, 0.0, 0.0), offset_max=None)) is None
    assert R.initial_offset(R.RLConfig(offset_m=(0.01, 0.0, 0.02))) == [0.0, pytest.approx(-0.9)]  # clipped
    model = RLP.make_ppo(box_env(4), seed=3, squash=squash, offset_init=[-0.6])
    obs = (models.OBS_MEAN + models.OBS_STD * RNG.normal(size=(50, 19))).astype(np.float32)
    a = model.predict(obs, deterministic=True)[0]
    np.testing.assert_allclose(a[:, :3], 0.0, atol=1e-6)
    np.testing.assert_allclose(a[:, 3], -0.6, atol=1e-6)
    full = models.with_residual(models.constant_model(), RLP.to_residual(model, np.log(3.0), 6.5, (0.0, 0.0, 0.05),
                                                                         (0.05, 0.05, 0.0)))
    np.testing.assert_allclose(models.pose_offset(full, obs.astype(float))[:, 2], -0.03, atol=1e-7)
    np.testing.assert_allclose(models.stiffness(full, obs.astype(float)), models.THESIS_K, rtol=1e-9)
    with pytest.raises(ValueError, match="offset_init"):
        RLP.make_ppo(box_env(4), offset_init=[-1.0])


@pytest.mark.parametrize("squash", [False, True])
def test_the_policy_starts_with_the_extensions_press(squash):
    """vilc rl's start (``press_start`` fitted by ``fit_start``): imitation's stiffness, no offset during
    the path, then §5.1's press as an offset, min-jerk to 3 cm below the path over the extension's
    1.5 s — whatever the height and the force — and the export carries it."""
    from tests.unit.test_residual import box_env
    from vilc.tools.rl import policy as RLP
    from vilc.tools.rl import run as R

    cfg, seat = R.RLConfig(squash=squash), 0.05
    assert R.press_start(R.RLConfig(offset_m=(0.0, 0.0, 0.0), offset_max=None), seat) is None
    model = RLP.make_ppo(box_env(4), seed=3, squash=squash, standardisation=RLP.residual_standardisation(seat))
    obs, actions = R.press_start(cfg, seat)
    assert RLP.fit_start(model, obs, actions) < 0.05
    full = models.with_residual(models.constant_model(), RLP.to_residual(model, np.log(3.0), cfg.task.duration_s,
                                                                         cfg.offset_m, cfg.offset_max))
    d, extend = cfg.task.duration_s, cfg.task.extend_s
    t = np.array([0.0, 1.0, 2.5, 3.5, 4.5, d - extend, d - extend / 2, d, d + 1.0])
    want = np.array([0, 0, 0, 0, 0, 0, -0.015, -0.03, -0.03])  # [m]: min-jerk is half-way at half its time
    for z, fz in ((seat + 0.1, 0.0), (seat + 0.02, -2.0), (seat + 0.003, -20.0), (seat, 15.0)):
        o = np.tile(models.OBS_MEAN, (t.size, 1))
        o[:, models.OBS_NAMES.index("z")], o[:, models.OBS_NAMES.index("fz")] = z, fz
        o[:, -1] = np.minimum(t / d, 1.0)
        np.testing.assert_allclose(models.pose_offset(full, o)[:, 2], want, atol=0.0015, err_msg=f"z {z}, fz {fz}")
        np.testing.assert_allclose(models.stiffness(full, o), models.THESIS_K, rtol=1e-9)
    with pytest.raises(ValueError, match="fit_start"):
        RLP.fit_start(model, obs, actions[:, :3])


def test_the_offset_explores_less_than_the_stiffness():
    """PPO's initial spread of the offset actions is the offset's own (about 1 cm on a 5 cm range), the
    stiffness's stays wider; a policy without an offset has only the stiffness's."""
    import torch
    from tests.unit.test_residual import box_env
    from vilc.tools.rl import policy as RLP

    obs = torch.as_tensor((models.OBS_MEAN + models.OBS_STD * RNG.normal(size=(256, 19))).astype(np.float32))

    def spread(model):
        model.policy.reset_noise(1)
        return model.policy.get_distribution(obs).distribution.stddev.mean(0).detach().numpy()

    s4 = spread(RLP.make_ppo(box_env(4), seed=3))
    assert np.all(s4[:3] > 0.4) and 0.12 < s4[3] < 0.3, s4
    s3 = spread(RLP.make_ppo(box_env(3), seed=3))
    np.testing.assert_allclose(s3, s4[:3], rtol=0.2)


@pytest.mark.parametrize("width, hidden, last", [(3, (8,), "identity"), (6, (16, 16), "identity"),
                                                (6, (64, 64), "identity"), (3, (8,), "tanh"), (6, (64, 64), "tanh")])
def test_the_compiled_residual_is_the_reference(width, hidden, last):
    """The residual's kernel against its numpy reference, stiffness and offset, to 1e-12 — inputs beyond
    the standardisation's clip, a saturated phase, and a NaN feature (which reaches k, as there); the
    last layer the identity (clipped) or tanh (a squashed policy)."""
    from tests.unit.test_kernels import both

    layers, n = [], 19
    head = model_pb2.ACTIVATION_TANH if last == "tanh" else model_pb2.ACTIVATION_IDENTITY
    for i, out in enumerate((*hidden, width)):
        act = model_pb2.ACTIVATION_TANH if i < len(hidden) else head
        layers.append(model_pb2.DenseLayer(in_features=n, out_features=out, weight=(RNG.normal(size=out * n) * 0.4).tolist(),
                                           bias=(RNG.normal(size=out) * 0.4).tolist(), activation=act))
        n = out
    res = model_pb2.ResidualPolicy(input_mean=models.OBS_MEAN.tolist(), input_std=models.OBS_STD.tolist(),
                                   input_clip=models.OBS_CLIP, layers=layers, action_clip=1.0, log_range=np.log(3.0),
                                   phase_duration_s=6.5, offset_range=[0.01, 0.0, 0.05] if width == 6 else [])
    full = models.with_residual(models.constant_model(), res)
    mc, mr = both(lambda: MLP(full, (0.0, 5000.0)))
    assert mc.residual._fast and not mr.residual._fast
    obs = models.OBS_MEAN + models.OBS_STD * RNG.normal(size=(60, 19)) * 3.0
    obs[5, 4] = np.nan
    for i, o in enumerate(obs):
        t = (i / 40) * 6.5  # the phase saturates at 1 from i = 40
        kc = mc.residual.scale(np.full(3, 700.0), o[:18], t).copy()
        kr = mr.residual.scale(np.full(3, 700.0), o[:18], t).copy()
        np.testing.assert_allclose(kc, kr, rtol=1e-12, equal_nan=True)
        if width == 6:
            np.testing.assert_allclose(mc.residual.offset, mr.residual.offset, rtol=1e-12, atol=1e-17, equal_nan=True)
    assert np.isnan(kc).sum() == 0 and np.isnan(mc.residual.scale(np.ones(3), obs[5, :18], 1.0)).all()
    # the last layer's activation is applied: a tanh head's action is its identity twin's tanh
    twin = model_pb2.ResidualPolicy()
    twin.CopyFrom(res)
    twin.layers[-1].activation = model_pb2.ACTIVATION_IDENTITY
    a, a_lin = models.residual_action(res, obs[:40]), models.residual_action(twin, obs[:40])
    if last == "tanh":
        pre = models.dense(res.layers[:-1], np.clip((obs[:40] - models.OBS_MEAN) / models.OBS_STD, -5, 5))
        W = np.asarray(res.layers[-1].weight).reshape(width, -1)
        np.testing.assert_allclose(a, np.tanh(pre @ W.T + np.asarray(res.layers[-1].bias)), rtol=1e-12)
        finite = np.isfinite(a).all(axis=1)  # all but the NaN feature's row
        assert finite.sum() == 39 and np.all(np.abs(a[finite]) < 1.0)
        assert np.mean(np.abs(a_lin[finite]) == 1.0) > 0.1  # the clip binds on the twin alone
    else:
        np.testing.assert_array_equal(a, a_lin)
