"""Training and inference of the box detector on in-memory samples (``models.data``).

``train_detector`` runs epochs of AdamW with a warm-up and cosine learning-rate schedule,
evaluates COCO AP on the validation samples after each epoch and hands each epoch's state to
a callback (the pipeline writes checkpoints and the recording from it). It is seeded: the
initial weights from ``seed``, each epoch's order and augmentation from (seed, epoch), so a
run resumed from epoch k's checkpoint draws what an uninterrupted run would have drawn.
On CPU, with the same thread count, two runs of one config give the same weights.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from workbench.evaluate.boxes2d import evaluate_boxes
from workbench.models.augment import AugmentConfig, augment_batch
from workbench.models.centernet import (
    CenterNet,
    DetectorConfig,
    build_targets,
    decode_predictions,
    detection_loss,
)
from workbench.models.data import DetectionSamples, padded_size, scale_of, to_batch, to_frame_boxes


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (saved in the model's manifest)."""

    detector: DetectorConfig = field(default_factory=DetectorConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    input_scale: float = 0.5  # network pixels per frame pixel
    epochs: int = 30
    batch_size: int = 8
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    grad_clip: float = 10.0
    seed: int = 0
    threads: int = 2
    device: str = "cpu"
    min_box_pixels: int = 50  # truth boxes of objects with fewer mask pixels are left out
    validate_every: int = 1  # epochs between validations (the last epoch always validates)
    checkpoint_every: int = 1  # epochs between checkpoints (the last epoch always writes one)

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "threads", "validate_every", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.input_scale <= 4:
            raise ValueError(f"input_scale must be in (0, 4], got {self.input_scale}")
        if self.learning_rate <= 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")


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


def build_model(config: TrainConfig, n_classes: int, state: dict | None = None) -> CenterNet:
    """The network for ``n_classes`` with weights seeded from ``config.seed`` (or ``state``)."""
    torch.manual_seed(config.seed)
    model = CenterNet(replace(config.detector, n_classes=n_classes))
    if state is not None:
        model.load_state_dict(state)
    return model


def make_optimizer(model: torch.nn.Module, config: TrainConfig) -> torch.optim.Optimizer:
    """AdamW without weight decay on norms and biases."""
    decay = [p for n, p in model.named_parameters() if p.ndim > 1]
    no_decay = [p for n, p in model.named_parameters() if p.ndim <= 1]
    return torch.optim.AdamW(
        [{"params": decay, "weight_decay": config.weight_decay},
         {"params": no_decay, "weight_decay": 0.0}],
        lr=config.learning_rate,
    )  # fmt: skip


def learning_rate(step: int, total: int, config: TrainConfig) -> float:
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


def _targets(boxes, classes, n_classes, size, config: TrainConfig):
    grid = (size[0] // 4, size[1] // 4)
    return [
        build_targets(b.float(), c.long(), n_classes, grid, config.detector.min_overlap)
        for b, c in zip(boxes, classes, strict=True)
    ]


def train_detector(
    config: TrainConfig,
    train: DetectionSamples,
    validation: DetectionSamples | None = None,
    resume: dict | None = None,
    on_epoch: Callable[[EpochReport, CenterNet, torch.optim.Optimizer], None] | None = None,
    progress: bool = True,
) -> CenterNet:
    """Train a detector on ``train``; evaluate on ``validation`` after every epoch.

    Args:
        resume: {"model": state, "optimizer": tensors, "epoch": epochs done} to go on from.
        on_epoch: called after every epoch with its report, the model and the optimizer.
    Returns:
        The trained model (eval mode, on the config's device).
    """
    if len(train) == 0:
        raise ValueError("no training images")
    device = configure_torch(config.threads, config.device)
    n_classes = len(train.class_names)
    model = build_model(config, n_classes, resume["model"] if resume else None)
    model = model.to(device, memory_format=torch.channels_last)
    optimizer = make_optimizer(model, config)
    if resume and resume.get("optimizer"):
        load_optimizer_tensors(optimizer, resume["optimizer"])
    start = int(resume["epoch"]) if resume else 0
    size = padded_size(max(i.shape[0] for i in train.images), max(i.shape[1] for i in train.images))

    def batch_loss(idx: list[int], generator: torch.Generator) -> dict:
        images = to_batch([train.images[i] for i in idx])
        boxes = [torch.tensor(train.boxes[i], dtype=torch.float64) for i in idx]
        classes = [torch.tensor(train.classes[i], dtype=torch.long) for i in idx]
        if config.augment.enabled:
            images, boxes, classes = augment_batch(
                images, boxes, classes, size, config.augment, generator
            )
        targets = _targets(boxes, classes, n_classes, size, config)
        return detection_loss(model(images.to(device)), targets)

    def validate(report: EpochReport) -> None:
        result = evaluate_samples(model, validation, config)
        report.validation = {
            "AP": result.stats["AP"], "AP50": result.stats["AP50"], "AP75": result.stats["AP75"]
        }  # fmt: skip
        report.per_class = result.per_class()

    run_epochs(
        config, model, optimizer, len(train), batch_loss, start,
        validate if validation is not None and len(validation) else None,
        on_epoch, _describe if progress else None,
    )  # fmt: skip
    return model.eval()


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


def predict_samples(
    model: CenterNet, images: list[np.ndarray], frame_sizes, batch_size: int = 8
) -> list[dict]:
    """Detections per image, boxes in frame pixels: dicts of numpy boxes, scores, classes."""
    model.eval()
    device = next(model.parameters()).device
    out = []
    with torch.no_grad():
        for start in range(0, len(images), batch_size):
            chunk = images[start : start + batch_size]
            decoded = decode_predictions(model(to_batch(chunk).to(device)), model.config)
            for image, size, det in zip(
                chunk, frame_sizes[start : start + batch_size], decoded, strict=True
            ):
                out.append(
                    {
                        "boxes": to_frame_boxes(
                            det["boxes"].cpu().double().numpy(), scale_of(image.shape, size)
                        ),
                        "scores": det["scores"].cpu().double().numpy(),
                        "classes": det["classes"].cpu().numpy(),
                    }
                )
    return out


def detections_table(predictions: list[dict], frame_ids, class_names) -> pd.DataFrame:
    """Per-image predictions -> the detections table (DETECTION_COLUMNS), boxes clipped to
    nothing (the frame edge is the caller's business) and ids numbered in order."""
    rows = []
    for frame_id, p in zip(frame_ids, predictions, strict=True):
        for box, score, c in zip(p["boxes"], p["scores"], p["classes"], strict=True):
            rows.append((int(frame_id), class_names[int(c)], float(score), *box.tolist()))
    table = pd.DataFrame(rows, columns=["frame_id", "class", "score", "x1", "y1", "x2", "y2"])
    table.insert(0, "det_id", np.arange(len(table), dtype=np.int64))
    return table


def evaluate_samples(model: CenterNet, samples: DetectionSamples, config: TrainConfig):
    """COCO AP (``evaluate.boxes2d``) of the model on the samples, in frame pixels."""
    predictions = predict_samples(model, samples.images, samples.frame_sizes, config.batch_size)
    detections = detections_table(predictions, samples.frame_ids, samples.class_names)
    sizes = dict(zip(samples.frame_ids.tolist(), samples.frame_sizes, strict=True))
    return evaluate_boxes(
        samples.truth_table(), detections, samples.class_names, samples.frame_ids, sizes
    )


def progress_bar(total: int, description: str, enabled: bool):
    """A tqdm bar over an epoch's images (None when not ``enabled``)."""
    if not enabled:
        return None
    return tqdm(total=total, desc=description, unit="img", leave=False, dynamic_ncols=True)


def _describe(report: EpochReport) -> str:
    v = report.validation
    val = f"  val AP {v['AP']:.3f} AP50 {v['AP50']:.3f}" if v else ""
    return (
        f"epoch {report.epoch}: loss {report.losses['total']:.3f} "
        f"(heatmap {report.losses['heatmap']:.3f}, size {report.losses['size']:.3f}) "
        f"{report.images_per_second:.1f} img/s{val}"
    )
