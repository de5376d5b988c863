"""The RL policy: stable-baselines3's PPO on ``vilc/DuploInsert-v0``, a residual on the imitation model.

Why PPO and not SAC: the residual must *start* at the thesis's answer, and PPO's Gaussian policy does
— its mean is a network whose last layer is zeroed here, so before any update the policy is exactly
K = K_imitation; SAC explores with random actions first and maximises entropy, which moves it away
from imitation at once. PPO's small clipped updates keep it near that start, its updates are cheap on
two cores, and it runs N simulator servers in N processes as a vector environment without a replay
buffer. Its price is sample efficiency, which the lockstep simulator, stepped as fast as it runs,
affords.

The policy's input standardisation is fixed (:data:`vilc.gym.models.OBS_MEAN`, ``OBS_STD``), so the
exported ``ResidualPolicy`` is the policy: standardise, two tanh layers, the action head, clip.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn
from vilc.gym import models
from vilc.protocol import model_pb2


class Standardize(BaseFeaturesExtractor):
    """(obs - mean) / std, clipped: fixed, so that the export carries it as numbers."""

    def __init__(self, observation_space: spaces.Box, mean=models.OBS_MEAN, std=models.OBS_STD,
                 clip: float = models.OBS_CLIP) -> None:
        super().__init__(observation_space, features_dim=int(np.prod(observation_space.shape)))
        self.register_buffer("mean", torch.as_tensor(np.asarray(mean), dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(np.asarray(std), dtype=torch.float32))
        self.clip = float(clip)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.clamp((obs - self.mean) / self.std, -self.clip, self.clip)


def make_ppo(env, seed: int = 0, n_steps: int = 256, batch_size: int = 64, learning_rate: float = 1e-3,
             n_epochs: int = 10, log_std_init: float = -2.0, hidden: tuple[int, ...] = (64, 64), use_sde: bool = True,
             **kw) -> PPO:
    """PPO with the residual's architecture; the action head zeroed so that it starts at imitation.

    Exploration is state-dependent (gSDE, Raffin et al. 2022): the push acts over several steps, and
    noise drawn afresh every step averages out there; measured on this task, 1536 steps raised the
    deterministic return on three seeds by 0.5 with independent noise and by 11.2 with gSDE."""
    policy_kwargs = {"features_extractor_class": Standardize, "net_arch": {"pi": list(hidden), "vf": list(hidden)},
                     "activation_fn": nn.Tanh, "log_std_init": log_std_init}
    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=batch_size, learning_rate=learning_rate,
                n_epochs=n_epochs, gamma=0.99, gae_lambda=0.95, seed=seed, policy_kwargs=policy_kwargs,
                use_sde=use_sde, device="cpu", verbose=0, **kw)
    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.zero_()
    return model


def _dense(linear: nn.Linear, activation: int) -> model_pb2.DenseLayer:
    return model_pb2.DenseLayer(in_features=linear.in_features, out_features=linear.out_features,
                                weight=linear.weight.detach().double().numpy().ravel().tolist(),
                                bias=linear.bias.detach().double().numpy().tolist(), activation=activation)


def to_residual(model: PPO, log_range: float, phase_duration_s: float) -> model_pb2.ResidualPolicy:
    """The deterministic policy (the Gaussian's mean, clipped to the action space) as a ResidualPolicy."""
    pol = model.policy
    ext = pol.features_extractor
    layers = []
    mods = list(pol.mlp_extractor.policy_net)
    for i, m in enumerate(mods):
        if isinstance(m, nn.Linear):
            nxt = mods[i + 1] if i + 1 < len(mods) else None
            act = model_pb2.ACTIVATION_TANH if isinstance(nxt, nn.Tanh) else (
                model_pb2.ACTIVATION_RELU if isinstance(nxt, nn.ReLU) else model_pb2.ACTIVATION_IDENTITY)
            layers.append(_dense(m, act))
    layers.append(_dense(pol.action_net, model_pb2.ACTIVATION_IDENTITY))
    high = float(np.max(model.action_space.high))
    return model_pb2.ResidualPolicy(input_mean=ext.mean.double().numpy().tolist(),
                                    input_std=ext.std.double().numpy().tolist(), input_clip=ext.clip,
                                    layers=layers, action_clip=high, log_range=log_range,
                                    phase_duration_s=phase_duration_s)


def library_stiffness(model: PPO, imitation: model_pb2.ImpedanceModel, obs: np.ndarray, log_range: float) -> np.ndarray:
    """The stiffness (N, 3) the library's own deterministic policy gives for observations (N, 19)."""
    a, _ = model.predict(np.asarray(obs, np.float32), deterministic=True)
    return models.imitation_stiffness(imitation, np.asarray(obs, float)[:, :18]) * np.exp(log_range * np.asarray(a, float))
