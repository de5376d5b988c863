"""The RL policy: stable-baselines3's PPO on ``vilc/DuploInsert-v0``, a residual on the imitation model.

Why PPO and not SAC: the residual must *start* at the thesis's answer, and PPO's Gaussian policy does
— its mean is a network whose last layer is zeroed here, so before any update the policy is exactly
K = K_imitation (with a pose offset, ``vilc rl`` then fits the actor to §5.1's press as an offset,
:func:`fit_start`, the stiffness still exactly imitation's); SAC explores with random actions first
and maximises entropy, which moves it away from imitation at once. PPO's small clipped updates keep
it near that start, its updates are cheap on two cores, and it runs N simulator servers in N
processes as a vector environment without a replay buffer. Its price is sample efficiency, which the
lockstep simulator, stepped as fast as it runs, affords.

The policy's input standardisation is fixed (:data:`vilc.gym.models.OBS_MEAN`, ``OBS_STD``), so the
exported ``ResidualPolicy`` is the policy: standardise, two tanh layers, the action head, clip.

The residual reads the inputs that tell the task's phases apart (:data:`RESIDUAL_INPUTS`: the height,
the vertical force and the phase); the others are masked, a mask the export folds into the first
layer's weights (zero columns), so the server still evaluates the 19-input network. Measured: with all
19 inputs, 12 000 steps of PPO gave a deterministic policy that ended 3 of 8 episodes at the walls
(the y stiffness at the start 270 N/m in the traced one).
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


#: the observations the residual reads (the rest are masked): where the brick is, what it presses, when
RESIDUAL_INPUTS = ("z", "fz", "phase")


#: the residual's height scale [m]: the press's decisions lie in the last millimetres above the seat, and at
#: the shared standardisation's 5 cm a millimetre is 0.02 units (easing 0.8 mm from full depth would
#: take first-layer weights of about 50); centred 2 cm above the seat, clipped 5 cm either side
Z_STD = 0.01
Z_ABOVE_SEAT = 0.02


def residual_standardisation(seat_z: float) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) (19,) of the residual's inputs for a task whose seat is at height ``seat_z`` [m]: the
    shared ones (:data:`vilc.gym.models.OBS_MEAN`, ``OBS_STD``) with the height at :data:`Z_STD`."""
    i = models.OBS_NAMES.index("z")
    mean, std = models.OBS_MEAN.copy(), models.OBS_STD.copy()
    mean[i], std[i] = seat_z + Z_ABOVE_SEAT, Z_STD
    return mean, std


def input_mask(names=RESIDUAL_INPUTS) -> np.ndarray:
    """(19,) 1.0 for the observations in ``names``, 0.0 for the others."""
    unknown = set(names) - set(models.OBS_NAMES)
    if unknown:
        raise ValueError(f"residual inputs {sorted(unknown)}: not among {models.OBS_NAMES}")
    return np.array([1.0 if n in names else 0.0 for n in models.OBS_NAMES])


class Standardize(BaseFeaturesExtractor):
    """(obs - mean) / std, clipped, masked: fixed, so that the export carries it as numbers."""

    def __init__(self, observation_space: spaces.Box, mean=models.OBS_MEAN, std=models.OBS_STD,
                 clip: float = models.OBS_CLIP, inputs=RESIDUAL_INPUTS) -> None:
        super().__init__(observation_space, features_dim=int(np.prod(observation_space.shape)))
        self.register_buffer("mean", torch.as_tensor(np.asarray(mean), dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(np.asarray(std), dtype=torch.float32))
        self.register_buffer("mask", torch.as_tensor(input_mask(inputs), dtype=torch.float32))
        self.clip = float(clip)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.clamp((obs - self.mean) / self.std, -self.clip, self.clip) * self.mask


def make_ppo(env, seed: int = 0, n_steps: int = 256, batch_size: int = 64, learning_rate: float = 1e-3,
             n_epochs: int = 10, log_std_init: float = -1.5, hidden: tuple[int, ...] = (64, 64), use_sde: bool = True,
             inputs=RESIDUAL_INPUTS, gamma: float = 0.995, lr_decay: bool = True, target_kl: float | None = 0.03,
             offset_log_std_init: float | None = -2.5, standardisation: tuple | None = None, squash: bool = False,
             offset_init=None, **kw) -> PPO:
    """PPO with the residual's architecture; the action head zeroed so that it starts at imitation.
    ``standardisation``: the inputs' (mean, std) (19,) (:func:`residual_standardisation`; default the
    shared :data:`vilc.gym.models.OBS_MEAN`, ``OBS_STD``).

    ``offset_log_std_init``: the exploration of the pose-offset actions (entries 3 on), below the
    stiffness's: with gSDE the action's spread is the 64 hidden features times exp(log_std), 0.56 at
    -1.5 — on an offset of 5 cm per unit, 2.8 cm of noise, about 17 N at 600 N/m, on a press that seats
    at 18 N; at -2.5 it is 0.21 (1 cm).

    ``offset_init``: the pose-offset actions' starting value, one per offset entry (in action units, in
    (-1, 1); default 0): the head's bias, its weights still zero, so the policy starts at imitation's
    stiffness with a constant offset (a start at no press learned none: the README's "The press on top
    of the extension"). ``vilc rl`` starts with a press that depends on the phase instead, which a bias
    cannot give: :func:`fit_start` after this.

    ``lr_decay``: the learning rate falls linearly to zero over the run, and ``target_kl`` ends an
    update's epochs early when the policy has moved that far: at a constant 1e-3 without either, a
    run of 81 920 steps climbed to a median return of +10 by 70 % of its steps and then collapsed
    (-88, then -209, a policy that threw the brick onto the studs at 168 N).

    Exploration is state-dependent (gSDE, Raffin et al. 2022): the push acts over several steps, and
    noise drawn afresh every step averages out there; measured on this task, 1536 steps raised the
    deterministic return on three seeds by 0.5 with independent noise and by 11.2 with gSDE. ``gamma``
    0.995: the seating bonus comes at the end, 110 steps after the transport's decisions (0.99 would
    discount it to a third there).

    ``squash``: the action is tanh of the Gaussian's sample (stable-baselines3's ``squash_output``, with
    gSDE only) rather than the sample clipped to [-1, 1]. A clipped policy whose mean lies past the
    bound explores nothing (every sample clips to the bound); a squashed one's samples still differ
    there, if by little. The export's last layer is then tanh. Measured on the Duplo press, the squashed
    mean ran further past the bound than the clipped one (the README's squash try): not the default."""
    extractor = {"inputs": tuple(inputs)}
    if standardisation is not None:
        extractor.update(mean=standardisation[0], std=standardisation[1])
    policy_kwargs = {"features_extractor_class": Standardize, "features_extractor_kwargs": extractor,
                     "net_arch": {"pi": list(hidden), "vf": list(hidden)},
                     "activation_fn": nn.Tanh, "log_std_init": log_std_init}
    if squash:
        if not use_sde:
            raise ValueError("squash=True needs use_sde=True (stable-baselines3 squashes gSDE's actions only)")
        policy_kwargs["squash_output"] = True
    lr = (lambda remaining: learning_rate * remaining) if lr_decay else learning_rate
    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=batch_size, learning_rate=lr,
                n_epochs=n_epochs, gamma=gamma, gae_lambda=0.95, seed=seed, policy_kwargs=policy_kwargs,
                use_sde=use_sde, target_kl=target_kl, device="cpu", verbose=0, **kw)
    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.zero_()
        if offset_log_std_init is not None and model.action_space.shape[0] > 3:
            model.policy.log_std[..., 3:] = offset_log_std_init  # (features, actions) with gSDE, (actions,) without
        if offset_init is not None:
            init = np.asarray(offset_init, float)
            if init.shape != (model.action_space.shape[0] - 3,) or not np.all(np.abs(init) < 1.0):
                raise ValueError(f"offset_init {offset_init!r}: one starting action in (-1, 1) per offset entry "
                                 f"({model.action_space.shape[0] - 3} here)")
            model.policy.action_net.bias[3:] = torch.as_tensor(np.arctanh(init) if squash else init)
    return model


def fit_start(model: PPO, obs: np.ndarray, actions: np.ndarray, steps: int = 600, lr: float = 3e-3) -> float:
    """Fit the policy's deterministic action to ``actions`` (N, A) on observations ``obs`` (N, 19): a start
    that a constant bias cannot give (a press that waits for a phase of the task). The actor's layers
    (hidden and head) move; the value network, the exploration's log std and the fixed standardisation
    do not (with gSDE the spread scales with the hidden features, so it moves a little: 0.34 to 0.40 of
    the offset's action for ``vilc rl``'s start). An action whose target is 0 on every observation,
    with its head row at 0, stays exactly 0 (its gradient is 0). Returns the largest error left on
    ``obs`` (action units)."""
    pol = model.policy
    obs_t = torch.as_tensor(np.asarray(obs, np.float32))
    target = torch.as_tensor(np.asarray(actions, np.float32))
    if obs_t.ndim != 2 or target.shape != (obs_t.shape[0], model.action_space.shape[0]):
        raise ValueError(f"fit_start: actions {tuple(target.shape)} must be one row of "
                         f"{model.action_space.shape[0]} per observation ({obs_t.shape[0]} here)")
    params = [*pol.mlp_extractor.policy_net.parameters(), *pol.action_net.parameters()]
    opt = torch.optim.Adam(params, lr=lr)

    def mean() -> torch.Tensor:
        a = pol.action_net(pol.mlp_extractor.forward_actor(pol.extract_features(obs_t, pol.pi_features_extractor)))
        return torch.tanh(a) if pol.squash_output else a

    for _ in range(steps):
        opt.zero_grad()
        loss = torch.mean((mean() - target) ** 2)
        loss.backward()
        opt.step()
    with torch.no_grad():
        return float(torch.max(torch.abs(mean() - target)))


def _dense(linear: nn.Linear, activation: int, mask: np.ndarray | None = None) -> model_pb2.DenseLayer:
    W = linear.weight.detach().double().numpy()
    if mask is not None:  # the input mask folded into the weights: W (z * mask) = (W * mask) z
        W = W * mask[None, :]
    return model_pb2.DenseLayer(in_features=linear.in_features, out_features=linear.out_features,
                                weight=W.ravel().tolist(),
                                bias=linear.bias.detach().double().numpy().tolist(), activation=activation)


def to_residual(model: PPO, log_range: float, phase_duration_s: float,
                offset_m=(0.0, 0.0, 0.0), offset_max=None) -> model_pb2.ResidualPolicy:
    """The deterministic policy (the Gaussian's mean, clipped to the action space, or its tanh for a
    squashed policy) as a ResidualPolicy;
    ``offset_m``: the environment's pose-offset ranges [m] (3,), its action's entries after the first
    three going to the axes where it is not zero (the export's offset head has rows for all three);
    ``offset_max``: the environment's upper bounds on the offset [m] (3,), or None."""
    pol = model.policy
    ext = pol.features_extractor
    layers = []
    mods = list(pol.mlp_extractor.policy_net)
    for i, m in enumerate(mods):
        if isinstance(m, nn.Linear):
            nxt = mods[i + 1] if i + 1 < len(mods) else None
            act = model_pb2.ACTIVATION_TANH if isinstance(nxt, nn.Tanh) else (
                model_pb2.ACTIVATION_RELU if isinstance(nxt, nn.ReLU) else model_pb2.ACTIVATION_IDENTITY)
            layers.append(_dense(m, act, ext.mask.double().numpy() if not layers else None))
    if pol.squash_output and not (np.all(model.action_space.low == -1.0) and np.all(model.action_space.high == 1.0)):
        raise ValueError(f"a squashed policy's actions are tanh in [-1, 1], rescaled to the action space; "
                         f"the residual exports [-1, 1] only, not [{model.action_space.low}, {model.action_space.high}]")
    last = model_pb2.ACTIVATION_TANH if pol.squash_output else model_pb2.ACTIVATION_IDENTITY
    head = _dense(pol.action_net, last)
    offset_m = np.asarray(offset_m, float)
    axes = np.flatnonzero(offset_m > 0)
    if pol.action_net.out_features != 3 + axes.size:
        raise ValueError(f"the policy gives {pol.action_net.out_features} actions; offset_m {offset_m.tolist()} "
                         f"means {3 + axes.size}")
    if axes.size:  # rows for every axis: zero (an offset of nothing) where the environment has none
        W = np.zeros((6, head.in_features))
        b = np.zeros(6)
        rows = np.r_[0, 1, 2, 3 + axes]
        W[rows] = np.asarray(head.weight).reshape(-1, head.in_features)
        b[rows] = head.bias
        head = model_pb2.DenseLayer(in_features=head.in_features, out_features=6, weight=W.ravel().tolist(),
                                    bias=b.tolist(), activation=last)
    layers.append(head)
    high = float(np.max(model.action_space.high))
    return model_pb2.ResidualPolicy(input_mean=ext.mean.double().numpy().tolist(),
                                    input_std=ext.std.double().numpy().tolist(), input_clip=ext.clip,
                                    layers=layers, action_clip=high, log_range=log_range,
                                    phase_duration_s=phase_duration_s,
                                    offset_range=offset_m.tolist() if axes.size else [],
                                    offset_max=[] if offset_max is None else [float(x) for x in offset_max])


def library_stiffness(model: PPO, imitation: model_pb2.ImpedanceModel, obs: np.ndarray, log_range: float) -> np.ndarray:
    """The stiffness (N, 3) the library's own deterministic policy gives for observations (N, 19)."""
    a, _ = model.predict(np.asarray(obs, np.float32), deterministic=True)
    return models.imitation_stiffness(imitation, np.asarray(obs, float)[:, :18]) * np.exp(log_range * np.asarray(a, float)[:, :3])


def library_offset(model: PPO, obs: np.ndarray, offset_m, offset_max=None) -> np.ndarray:
    """The pose offset (N, 3) [m] the library's own deterministic policy gives for observations (N, 19)."""
    a, _ = model.predict(np.asarray(obs, np.float32), deterministic=True)
    return models.action_offset(offset_m, a, offset_max)
