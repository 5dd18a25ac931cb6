"""Training and inference of the box detector on in-memory samples (``models.data``).

``train_detector`` runs the shared epoch loop (``models.optimisation``: AdamW, warm-up and
cosine schedule, seeded so that a resumed run draws what an uninterrupted one would have),
evaluates COCO AP on the validation samples after each epoch and hands each epoch's state to
a callback (the pipeline writes checkpoints and the recording from it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd
import torch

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
from workbench.models.optimisation import (
    EpochReport,
    Optimisation,
    configure_torch,
    load_optimizer_tensors,
    make_optimizer,
    run_epochs,
)


@dataclass(frozen=True)
class TrainConfig(Optimisation):
    """Everything a detector's training run depends on (saved in the model's manifest): the
    network, the augmentation, the input scale and the smallest box trained on, with the
    optimisation every model shares (``Optimisation``: epochs 30, batch 8)."""

    detector: DetectorConfig = field(default_factory=DetectorConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    input_scale: float = 0.5  # network pixels per frame pixel
    min_box_pixels: int = 50  # truth boxes of objects with fewer mask pixels are left out

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 < self.input_scale <= 4:
            raise ValueError(f"input_scale must be in (0, 4], got {self.input_scale}")


def build_model(config: TrainConfig, n_classes: int, state: dict | None = None) -> CenterNet:
    """The network for ``n_classes`` with weights seeded from ``config.seed`` (or ``state``)."""
    torch.manual_seed(config.seed)
    model = CenterNet(replace(config.detector, n_classes=n_classes))
    if state is not None:
        model.load_state_dict(state)
    return model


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


def _describe(report: EpochReport) -> str:
    v = report.validation
    val = f"  val AP {v['AP']:.3f} AP50 {v['AP50']:.3f}" if v else ""
    return (
        f"epoch {report.epoch}: loss {report.losses['total']:.3f} "
        f"(heatmap {report.losses['heatmap']:.3f}, size {report.losses['size']:.3f}) "
        f"{report.images_per_second:.1f} img/s{val}"
    )
