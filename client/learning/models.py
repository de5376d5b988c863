"""The stiffness networks of the thesis (Figures 4.2, 4.3) and their training variants.

An MLP maps the 18 features to (k_x, k_y, k_z) through a sigmoid scaled into [k_min, k_max]:
``k = k_min + (k_max - k_min) * sigmoid(mlp(z))``, ``z`` the features, normalised or not.
The control force it implies is (4.3) ``f = K dp + D(K) dv`` with the execution's damping rule
``d = 2 sqrt(k)``.

Variants (selectable by name):

* ``faithful`` — the thesis (Table 5.2): raw inputs, force model without the Coriolis term against
  the torque command's total task-space force, unweighted MSE + L1, Adam lr 1e-4, batch 64.
* ``improved`` — attacks the thesis's limitations (§6.3): inputs normalised with the training set's
  mean/std (with a physical floor on each spread, and clipped at 4 spreads, so one demonstration does
  not make the network extrapolate wildly elsewhere); the Coriolis compensation modelled (it is known from the state), so the target is the
  impedance force itself; each axis's error weighted by w = dp² / (dp² + eps²), so samples whose
  stiffness is unobservable (dp ≈ 0) stop dragging the estimate, and there — where the data say
  nothing — a weak prior, weighted by 1 - w, pulls the estimate to the stiffness the observable
  samples of the batch show; weight decay instead of L1; large batches (about six steps per epoch,
  512 to 2048 samples, the learning rate scaled with the square root of the batch) under a one-cycle
  schedule — the same 100 epochs in a fraction of the faithful variant's time.
"""

from __future__ import annotations

import functools
import operator
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

K_MIN, K_MAX = 0.1, 1500.0  # Table 5.2
ARCHITECTURES = {"32x16": (32, 16), "256x128x64": (256, 128, 64)}
#: the smallest spread the input normalisation assumes per feature (position [m], orientation [rad],
#: velocity [m/s], angular velocity [rad/s], force [N], moment [Nm]): a feature that barely varies in
#: the training data (one demonstration) is not blown up into huge values elsewhere
STD_FLOOR = np.array([0.05] * 3 + [0.05] * 3 + [0.05] * 3 + [0.2] * 3 + [2.0] * 3 + [0.2] * 3)
#: normalised inputs are clipped to this many spreads: beyond the data the network does not extrapolate
Z_CLIP = 4.0
THESIS_L1 = {"32x16": 5e-4, "256x128x64": 5e-5}  # Table 5.2


@dataclass(frozen=True)
class Variant:
    name: str
    normalize_inputs: bool
    coriolis_known: bool  # the force model includes the Coriolis term (target: the impedance force)
    identifiability_eps: float  # [m] weight dp²/(dp²+eps²) per axis; 0: unweighted
    batch_size: int
    lr: float  # Adam's learning rate (the peak, with the one-cycle schedule)
    one_cycle: bool
    l1_scale: float  # multiplies the thesis's L1 gain of the architecture
    prior: float = 0.0  # weight of the prior where the stiffness is unobservable (see train.py)
    weight_decay: float = 0.0  # AdamW's decoupled weight decay
    steps_per_epoch: int = 0  # > 0: the batch grows with the data to about this many steps per epoch


VARIANTS = {
    "faithful": Variant("faithful", False, False, 0.0, 64, 1e-4, False, 1.0),
    "improved": Variant("improved", True, True, 1e-3, 512, 1e-2, True, 0.0, prior=0.05, weight_decay=1e-3,
                        steps_per_epoch=6),
}


def variant(name: str) -> Variant:
    """The feature variant called ``name`` (a key of ``VARIANTS``); ValueError for another."""
    try:
        return VARIANTS[name]
    except KeyError:
        raise ValueError(f"unknown variant {name!r}; valid: {', '.join(VARIANTS)}") from None


def architecture(name: str) -> tuple[int, ...]:
    """The hidden layer widths of architecture ``name`` (e.g. ``"32x16"`` → (32, 16)); ValueError for another."""
    try:
        return ARCHITECTURES[name]
    except KeyError:
        raise ValueError(f"unknown architecture {name!r}; valid: {', '.join(ARCHITECTURES)}") from None


class StiffnessNet(nn.Module):
    """features (N, 18) → translational stiffness (N, 3) [N/m]."""

    mean: torch.Tensor  # the features' normalisation, shape (n_in,) (buffers: saved with the weights)
    std: torch.Tensor

    def __init__(self, hidden: tuple[int, ...], mean: np.ndarray | None = None, std: np.ndarray | None = None,
                 k_min: float = K_MIN, k_max: float = K_MAX, n_in: int = 18, z_clip: float = 0.0) -> None:
        super().__init__()
        self.z_clip = float(z_clip)
        layers: list[nn.Module] = []
        width = n_in
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, 3))
        self.mlp = nn.Sequential(*layers)
        self.register_buffer("mean", torch.zeros(n_in) if mean is None else torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.ones(n_in) if std is None else torch.as_tensor(std, dtype=torch.float32))
        self.k_min, self.k_max = float(k_min), float(k_max)
        self.hidden = tuple(hidden)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """Features (N, 18) → translational stiffness (N, 3) [N/m], within [k_min, k_max]."""
        z = (features - self.mean) / self.std
        if self.z_clip > 0:
            z = torch.clamp(z, -self.z_clip, self.z_clip)
        return self.k_min + (self.k_max - self.k_min) * torch.sigmoid(self.mlp(z))

    def linear_layers(self) -> list[nn.Linear]:
        """The dense layers, input first."""
        return [m for m in self.mlp if isinstance(m, nn.Linear)]


def force_model(k: torch.Tensor, dp: torch.Tensor, dv: torch.Tensor) -> torch.Tensor:
    """(4.3): f = K dp + D(K) dv with d = 2 sqrt(k), diagonal."""
    return k * dp + 2.0 * torch.sqrt(k) * dv


def l1_penalty(net: StiffnessNet) -> torch.Tensor:
    """The sum of |w| over every dense layer's weights (a scalar tensor)."""
    # in sum()'s order (the first + the second + ...), typed as a tensor: a net has at least one layer
    return functools.reduce(operator.add, [layer.weight.abs().sum() for layer in net.linear_layers()])
