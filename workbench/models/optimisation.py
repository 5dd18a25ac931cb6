"""The optimisation every model's training shares: its config (``Optimisation``, the fields
the detector, the keypoint network, the 3D refinement and MultiBin configs all extend), the
torch set-up, AdamW with a warm-up and cosine learning-rate schedule, and the epoch loop.

The loop is seeded: the initial weights from ``seed`` (the caller's), each epoch's order
and augmentation from (seed, epoch), so a run resumed from epoch k's checkpoint draws what
an uninterrupted run would have drawn. On CPU, with the same thread count, two runs of one
config give the same weights.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm


@dataclass(frozen=True)
class Optimisation:
    """What every training run shares (each model's config extends it, and the manifest
    saves it with the rest): the epochs, the batch, AdamW's rate and decay, the warm-up
    steps, the gradient clip, the seed, where it runs, and how often it validates and
    writes a checkpoint (the last epoch always does both)."""

    epochs: int = 30
    batch_size: int = 8
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    grad_clip: float = 10.0
    seed: int = 0
    threads: int = 2
    device: str = "cpu"
    validate_every: int = 1  # epochs between validations
    checkpoint_every: int = 1  # epochs between checkpoints

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "threads", "validate_every", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("learning_rate", "grad_clip"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {getattr(self, name)}")
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise ValueError(f"weight_decay must be a finite number >= 0, got {self.weight_decay}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.device not in ("cpu", "cuda"):
            raise ValueError(f"device must be 'cpu' or 'cuda', got {self.device!r}")


@dataclass
class EpochReport:
    """What one epoch produced: its mean losses, speed and validation AP (empty on epochs
    without validation); ``checkpoint`` says whether this epoch's state should be saved."""

    epoch: int  # 1-based, the number of epochs done
    losses: dict[str, float]
    images_per_second: float
    seconds: float
    validation: dict[str, float]  # AP, AP50, AP75 (empty without validation samples)
    per_class: pd.DataFrame | None = None
    checkpoint: bool = True


def configure_torch(threads: int, device: str) -> torch.device:
    """Thread count, deterministic kernels on CUDA; the device checked (cuda only when present)."""
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' asked for, but torch sees no CUDA device")
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'cpu' or 'cuda', got {device!r}")
    if device == "cuda":
        # CPU kernels are deterministic already; on CUDA this picks deterministic ones (and
        # costs seconds of imports, so it is not paid on CPU).
        torch.use_deterministic_algorithms(True, warn_only=True)
    return torch.device(device)


def make_optimizer(model: torch.nn.Module, config: Optimisation) -> torch.optim.Optimizer:
    """AdamW without weight decay on norms and biases."""
    decay = [p for n, p in model.named_parameters() if p.ndim > 1]
    no_decay = [p for n, p in model.named_parameters() if p.ndim <= 1]
    return torch.optim.AdamW(
        [{"params": decay, "weight_decay": config.weight_decay},
         {"params": no_decay, "weight_decay": 0.0}],
        lr=config.learning_rate,
    )  # fmt: skip


def learning_rate(step: int, total: int, config: Optimisation) -> float:
    """Linear warm-up over ``warmup_steps``, then cosine decay to 1 % at ``total``."""
    if step < config.warmup_steps:
        return config.learning_rate * (step + 1) / config.warmup_steps
    t = (step - config.warmup_steps) / max(1, total - config.warmup_steps)
    return config.learning_rate * (0.01 + 0.99 * 0.5 * (1 + np.cos(np.pi * min(t, 1.0))))


def optimizer_tensors(optimizer: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    """The optimizer's per-parameter state as flat named tensors (for safetensors)."""
    out = {}
    for index, state in optimizer.state_dict()["state"].items():
        for key, value in state.items():
            out[f"{index}.{key}"] = torch.as_tensor(value).clone()
    return out


def load_optimizer_tensors(optimizer: torch.optim.Optimizer, tensors: dict) -> None:
    """Inverse of ``optimizer_tensors`` (hyper-parameters come from the config)."""
    state_dict = optimizer.state_dict()
    state: dict[int, dict] = {}
    for name, value in tensors.items():
        index, key = name.split(".", 1)
        state.setdefault(int(index), {})[key] = value
    state_dict["state"] = state
    optimizer.load_state_dict(state_dict)


def run_epochs(
    config,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    n_train: int,
    batch_loss: Callable[[list[int], torch.Generator], dict],
    start: int = 0,
    validate: Callable[[EpochReport], None] | None = None,
    on_epoch: Callable | None = None,
    describe: Callable[[EpochReport], str] | None = None,
) -> None:
    """The training loop every model shares, epochs ``start`` to ``config.epochs``: each
    epoch's order and augmentation drawn from one generator seeded by (seed, epoch) (so a
    resumed run draws what an uninterrupted one would have), the learning rate set per step,
    ``batch_loss(indices, generator)``'s "total" minimised with clipped gradients, the mean
    losses reported; ``validate(report)`` fills the report on validation epochs and the
    last; ``describe(report)`` is printed (with a progress bar) when given; then
    ``on_epoch(report, model, optimizer)``."""
    steps_per_epoch = -(-n_train // config.batch_size)
    total = steps_per_epoch * config.epochs
    for epoch in range(start, config.epochs):
        generator = torch.Generator().manual_seed(config.seed * 1_000_003 + epoch)
        order = torch.randperm(n_train, generator=generator).tolist()
        model.train()
        sums: dict[str, float] = {}
        started = time.perf_counter()
        bar = progress_bar(n_train, f"epoch {epoch + 1}/{config.epochs}", describe is not None)
        for step in range(steps_per_epoch):
            idx = order[step * config.batch_size : (step + 1) * config.batch_size]
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(epoch * steps_per_epoch + step, total, config)
            losses = batch_loss(idx, generator)
            optimizer.zero_grad(set_to_none=True)
            losses["total"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            optimizer.step()
            for key, value in losses.items():
                sums[key] = sums.get(key, 0.0) + float(value.detach()) * len(idx)
            if bar is not None:
                bar.update(len(idx))
                bar.set_postfix(loss=f"{float(losses['total'].detach()):.3f}")
        seconds = time.perf_counter() - started
        if bar is not None:
            bar.close()
        last = epoch + 1 == config.epochs
        report = EpochReport(
            epoch + 1, {k: v / n_train for k, v in sums.items()}, n_train / seconds, seconds, {},
            checkpoint=last or (epoch + 1) % config.checkpoint_every == 0,
        )  # fmt: skip
        if validate is not None and (last or (epoch + 1) % config.validate_every == 0):
            validate(report)
        if describe is not None:
            print(describe(report), flush=True)
        if on_epoch is not None:
            on_epoch(report, model, optimizer)


def progress_bar(total: int, description: str, enabled: bool):
    """A tqdm bar over an epoch's images (None when not ``enabled``)."""
    if not enabled:
        return None
    return tqdm(total=total, desc=description, unit="img", leave=False, dynamic_ncols=True)
