"""The RL residual on the learned stiffness (model.proto's ResidualPolicy): the server's evaluation in
the tick against the client's reference and the library's own policy, and its checks."""

from __future__ import annotations

import numpy as np
import pytest
from vilc.gym import models
from vilc.protocol import codec, model_pb2
from vilc.server.errors import Refusal
from vilc.server.skills.control.learned import MLP

RNG = np.random.default_rng(3)


def _residual(hidden=(8, 8), scale=0.5, log_range=np.log(3.0), phase_s=6.5) -> model_pb2.ResidualPolicy:
    layers, width = [], 19
    for i, h in enumerate((*hidden, 3)):
        act = model_pb2.ACTIVATION_TANH if i < len(hidden) else model_pb2.ACTIVATION_IDENTITY
        layers.append(model_pb2.DenseLayer(in_features=width, out_features=h,
                                           weight=(RNG.normal(size=h * width) * scale).tolist(),
                                           bias=(RNG.normal(size=h) * scale).tolist(), activation=act))
        width = h
    return model_pb2.ResidualPolicy(input_mean=models.OBS_MEAN.tolist(), input_std=models.OBS_STD.tolist(),
                                    input_clip=models.OBS_CLIP, layers=layers, action_clip=1.0,
                                    log_range=log_range, phase_duration_s=phase_s)


def _obs(n: int) -> np.ndarray:
    return models.OBS_MEAN + models.OBS_STD * RNG.normal(size=(n, 19)) * 1.5


def _imitation() -> model_pb2.ImpedanceModel:
    m = models.constant_model(700.0)
    m.layers[0].weight[:] = (RNG.normal(size=54) * 0.3).tolist()  # a stiffness that varies with the state
    m.content_hash = codec.model_hash(m)
    return m


def test_server_tick_equals_client_reference_with_and_without_residual():
    base = _imitation()
    full = models.with_residual(base, _residual())
    obs = _obs(200)
    obs[:, 18] = np.clip(np.abs(obs[:, 18]), 0, 1)
    phase_s = full.residual.phase_duration_s
    for msg in (base, full):
        mlp = MLP(msg, (0.0, 5000.0))
        ref = models.stiffness(msg, obs)
        for o, k_ref in zip(obs, ref):
            k = mlp(o[:18]).copy() if mlp.residual is None else mlp.residual.scale(mlp(o[:18]), o[:18], o[18] * phase_s).copy()
            np.testing.assert_allclose(k, k_ref, rtol=1e-12)
    # the residual changes the stiffness (else the comparison above proves nothing about it)
    assert np.max(np.abs(np.log(models.stiffness(full, obs) / models.stiffness(base, obs)))) > 0.3
    # bounded: at most exp(log_range) either way
    assert np.all(np.abs(np.log(models.stiffness(full, obs) / models.stiffness(base, obs))) <= np.log(3.0) + 1e-12)


def test_phase_saturates_at_one():
    full = models.with_residual(_imitation(), _residual())
    mlp = MLP(full, (0.0, 5000.0))
    f = _obs(1)[0, :18]
    a1 = mlp.residual.action(f, full.residual.phase_duration_s).copy()
    a2 = mlp.residual.action(f, 10 * full.residual.phase_duration_s).copy()
    np.testing.assert_array_equal(a1, a2)
    assert not np.array_equal(a1, mlp.residual.action(f, 0.0))


@pytest.mark.parametrize("edit, field", [
    (lambda r: r.input_std.__setitem__(4, 0.0), "model.residual.input_std[4]"),
    (lambda r: r.layers[1].__setattr__("in_features", 7), "model.residual.layers[1].in_features"),
    (lambda r: r.layers[-1].__setattr__("activation", model_pb2.ACTIVATION_SIGMOID), "model.residual.layers[2].activation"),
    (lambda r: r.layers[0].__setattr__("activation", model_pb2.ACTIVATION_SIGMOID), "model.residual.layers[0].activation"),
    (lambda r: r.__setattr__("log_range", 0.0), "model.residual.log_range"),
    (lambda r: r.__setattr__("phase_duration_s", -1.0), "model.residual.phase_duration_s"),
    (lambda r: r.layers[0].weight.__setitem__(3, float("nan")), "model.residual.layers[0].weight[3]"),
    (lambda r: r.__setattr__("log_range", 50.0), "model.residual.log_range"),
])
def test_bad_residual_is_refused_naming_the_field(edit, field):
    res = _residual()
    edit(res)
    msg = models.with_residual(_imitation(), res)
    with pytest.raises(Refusal) as exc:
        MLP(msg, (0.0, 5000.0))
    assert exc.value.field == field


def test_residual_changed_after_export_fails_the_hash():
    msg = models.with_residual(_imitation(), _residual())
    msg.residual.log_range = 0.9
    with pytest.raises(Refusal) as exc:
        MLP(msg, (0.0, 5000.0))
    assert exc.value.field == "model.content_hash"


def box_env(actions: int = 3):
    """A one-step environment with the task's observation and an action of ``actions`` (for PPO's shapes)."""
    import gymnasium as gym

    class Box(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (19,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (actions,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(19, np.float32), {}

        def step(self, a):
            return np.zeros(19, np.float32), 0.0, True, False, {}

    return Box()


@pytest.mark.parametrize("squash", [False, True])
def test_exported_ppo_policy_equals_the_library_on_recorded_inputs(squash):
    """SB3's own deterministic policy and the exported ResidualPolicy evaluated as the tick does, on inputs
    spread around the task's states (some beyond the standardisation's clip), clipped or tanh-squashed;
    the integration test compares the server's in-loop stiffness with the reference on an episode's
    recorded states."""
    import torch
    from vilc.tools.rl import policy as RLP

    model = RLP.make_ppo(box_env(), seed=1, squash=squash)
    with torch.no_grad():  # away from the zero start, so the comparison sees every layer
        for p in model.policy.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    imitation = _imitation()
    res = RLP.to_residual(model, np.log(3.0), 6.5)
    full = models.with_residual(imitation, res)
    obs = _obs(300).astype(np.float32)
    obs[:, 18] = RNG.uniform(0, 1, 300)
    lib = RLP.library_stiffness(model, imitation, obs, np.log(3.0))
    mlp = MLP(full, (0.0, 5000.0))
    tick = np.array([mlp.residual.scale(mlp(o[:18].astype(float)), o[:18].astype(float), o[18] * 6.5).copy()
                     for o in obs.astype(float)])
    np.testing.assert_allclose(tick, lib, rtol=2e-5)  # float32 in torch, float64 in the tick
    np.testing.assert_allclose(models.stiffness(full, obs.astype(float)), tick, rtol=1e-12)
    assert np.mean(np.abs(np.log(lib / models.imitation_stiffness(imitation, obs[:, :18].astype(float))))) > 0.05
    want = model_pb2.ACTIVATION_TANH if squash else model_pb2.ACTIVATION_IDENTITY
    assert res.layers[-1].activation == want
    # a squashed policy's factor is inside exp(±log_range) and never at it; a clipped one's reaches it
    at_bound = np.isclose(np.abs(np.log(tick / models.imitation_stiffness(imitation, obs[:, :18].astype(float)))),
                          np.log(3.0), rtol=1e-9)
    assert (not at_bound.any()) if squash else at_bound.mean() > 0.05


def test_the_residuals_masked_inputs_reach_neither_the_library_nor_the_export():
    """The residual reads only RESIDUAL_INPUTS: changing any other observation changes neither SB3's
    action nor the exported policy's; changing one it reads changes both, equally."""
    import torch
    from vilc.tools.rl import policy as RLP

    model = RLP.make_ppo(box_env(), seed=2)
    with torch.no_grad():
        for p in model.policy.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    full = models.with_residual(_imitation(), RLP.to_residual(model, np.log(3.0), 6.5))
    read = RLP.input_mask().astype(bool)
    assert [models.OBS_NAMES[i] for i in np.flatnonzero(read)] == list(RLP.RESIDUAL_INPUTS)
    obs = _obs(50)
    obs[:, 18] = RNG.uniform(0, 1, 50)
    other = obs + models.OBS_STD * RNG.normal(size=obs.shape) * ~read  # only the masked inputs moved
    moved = obs + models.OBS_STD * RNG.normal(size=obs.shape) * read  # only the read ones moved
    a = lambda o: model.predict(o.astype(np.float32), deterministic=True)[0]  # noqa: E731
    np.testing.assert_array_equal(a(other), a(obs))
    np.testing.assert_allclose(models.residual_action(full.residual, other), models.residual_action(full.residual, obs),
                               rtol=0, atol=0)
    assert np.max(np.abs(a(moved) - a(obs))) > 0.05
    np.testing.assert_allclose(models.residual_action(full.residual, moved), a(moved), atol=2e-5)
    with pytest.raises(ValueError, match="bogus"):
        RLP.input_mask(("z", "bogus"))


def test_a_squashed_policy_needs_gsde_and_exports_only_from_the_unit_box():
    import gymnasium as gym
    from vilc.tools.rl import policy as RLP

    with pytest.raises(ValueError, match="use_sde"):
        RLP.make_ppo(box_env(), squash=True, use_sde=False)
    assert RLP.make_ppo(box_env(), squash=True).policy.squash_output
    wide = box_env()
    wide.action_space = gym.spaces.Box(-2.0, 2.0, (3,), np.float32)
    with pytest.raises(ValueError, match=r"\[-1, 1\] only"):  # SB3 would rescale tanh to ±2; the export cannot
        RLP.to_residual(RLP.make_ppo(wide, squash=True), np.log(3.0), 6.5)
