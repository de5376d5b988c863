"""Training (thesis Algorithm 1, step 3) with the loss (4.3), a NaN guard and timing."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from vilc.client.learning.dataset import ImpedanceDataset
from vilc.client.learning.models import (STD_FLOOR, THESIS_L1, Z_CLIP, StiffnessNet, Variant, architecture, force_model,
                                         l1_penalty)

EPOCHS = 100  # Table 5.2
PRIOR_SCALE = 100.0  # [N/m]: a deviation of this much from the observable stiffness costs `prior` (in N²)


class TrainingError(RuntimeError):
    """Training produced NaN/inf (weights or loss); no model is returned."""


@dataclass
class TrainResult:
    net: StiffnessNet
    arch: str
    variant: Variant
    history: list[dict] = field(default_factory=list)  # per epoch: train/val force MSE
    train_time_s: float = 0.0


def _target(ds: ImpedanceDataset, v: Variant) -> np.ndarray:
    # faithful: the torque command's total task-space force, modelled without its Coriolis part
    return ds.f_c if v.coriolis_known else ds.f_c + ds.f_coriolis


def _tensors(ds: ImpedanceDataset, v: Variant):
    a = ds.arrays()
    t = {k: torch.from_numpy(x) for k, x in a.items()}
    t["target"] = torch.from_numpy(np.ascontiguousarray(_target(ds, v), dtype=np.float32))
    if v.identifiability_eps > 0:
        dp2 = t["dp"] ** 2
        t["weight"] = dp2 / (dp2 + v.identifiability_eps**2)
    else:
        t["weight"] = torch.ones_like(t["dp"])
    return t


def force_mse(net: StiffnessNet, ds: ImpedanceDataset, v: Variant, tensors: dict | None = None) -> float:
    """Mean squared force error [N²] (Table 5.3) against the variant's own target."""
    t = tensors if tensors is not None else _tensors(ds, v)
    with torch.no_grad():
        f = force_model(net(t["features"]), t["dp"], t["dv"])
        return float(((t["target"] - f) ** 2).sum(dim=1).mean())


def predict(net: StiffnessNet, features: np.ndarray) -> np.ndarray:
    """Stiffness [N/m], shape (N, 3), of ``net`` for features (N, 18), without gradients."""
    with torch.no_grad():
        return net(torch.from_numpy(np.ascontiguousarray(features, dtype=np.float32))).double().numpy()


MAX_BATCH = 2048
MAX_LR = 2e-2


def batch_and_lr(v: Variant, n: int) -> tuple[int, float]:
    """The batch size and learning rate for ``n`` samples: fixed, or growing with the data."""
    if v.steps_per_epoch <= 0:
        return v.batch_size, v.lr
    batch = int(min(MAX_BATCH, max(v.batch_size, math.ceil(n / v.steps_per_epoch))))
    return batch, min(MAX_LR, v.lr * math.sqrt(batch / v.batch_size))


def train(train_ds: ImpedanceDataset, val_ds: ImpedanceDataset | None, arch: str, v: Variant, *,
          epochs: int = EPOCHS, seed: int = 0, threads: int | None = None, progress=None) -> TrainResult:
    """Train one network; raise TrainingError as soon as a weight or the loss is not finite."""
    torch.manual_seed(seed)
    if threads:
        torch.set_num_threads(threads)
    hidden = architecture(arch)
    mean = std = None
    if v.normalize_inputs:
        mean = train_ds.features.mean(axis=0)
        std = np.maximum(train_ds.features.std(axis=0), STD_FLOOR)
    net = StiffnessNet(hidden, mean, std, z_clip=Z_CLIP if v.normalize_inputs else 0.0)
    l1 = THESIS_L1[arch] * v.l1_scale
    t = _tensors(train_ds, v)
    n = t["features"].shape[0]
    batch, lr = batch_and_lr(v, n)
    steps_per_epoch = max(1, math.ceil(n / batch))
    # fused: one kernel per parameter instead of about ten; for these small networks the optimiser's
    # per-tensor ops were a fifth to a third of a step (256x128x64, one demonstration: 0.78 -> 0.46 s)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=v.weight_decay, fused=True) if v.weight_decay > 0 else \
        torch.optim.Adam(net.parameters(), lr=lr, fused=True)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, epochs=epochs, steps_per_epoch=steps_per_epoch) \
        if v.one_cycle else None
    gen = torch.Generator().manual_seed(seed)
    val_t = _tensors(val_ds, v) if val_ds is not None else None
    result = TrainResult(net, arch, v)
    t0 = time.perf_counter()
    eval_s = 0.0  # the per-epoch validation is not training time
    for epoch in range(epochs):
        net.train()
        order = torch.randperm(n, generator=gen)
        total = 0.0
        for s in range(steps_per_epoch):
            idx = order[s * batch:(s + 1) * batch]
            k = net(t["features"][idx])
            err = t["target"][idx] - force_model(k, t["dp"][idx], t["dv"][idx])
            w = t["weight"][idx]
            mse = (w * err**2).sum(dim=1).mean()
            loss = mse + l1 * l1_penalty(net) if l1 > 0 else mse
            if v.prior > 0:  # where unobservable (w ≈ 0): towards what the observable samples show
                k_obs = ((k * w).sum(dim=0) / w.sum(dim=0).clamp_min(1e-6)).detach()
                loss = loss + (v.prior * (1 - w) * ((k - k_obs) / PRIOR_SCALE) ** 2).sum(dim=1).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if sched is not None:
                sched.step()
            total += mse.detach().item() * idx.numel()
        if not math.isfinite(total) or any(not torch.isfinite(p).all() for p in net.parameters()):
            raise TrainingError(f"{arch}/{v.name}: a weight or the loss became NaN/inf in epoch {epoch + 1}; "
                                "lower the learning rate or check the dataset for extreme values")
        entry = {"epoch": epoch + 1, "train_loss": total / n}
        if val_ds is not None and val_t is not None:
            te = time.perf_counter()
            entry["val_force_mse"] = force_mse(net, val_ds, v, val_t)
            eval_s += time.perf_counter() - te
        result.history.append(entry)
        if progress is not None:
            progress(epoch + 1, epochs)
    result.train_time_s = time.perf_counter() - t0 - eval_s
    net.eval()
    result.history[-1]["train_force_mse"] = force_mse(net, train_ds, v, t)
    return result


def stiffness_mse(net: StiffnessNet, ds: ImpedanceDataset, identifiable_only: bool = False,
                  threshold_m: float = 1e-3) -> float:
    """Mean squared stiffness error [(N/m)²] against the true stiffness (Table 5.4), over all
    samples or over identifiable axes only (|dp| > threshold)."""
    k_hat = predict(net, ds.features)
    err2 = (k_hat - ds.k_true) ** 2
    if identifiable_only:
        mask = ds.identifiable(threshold_m)
        return float(err2[mask].mean()) if mask.any() else float("nan")
    return float(err2.mean())
