"""Training and inference of the 9-keypoint network (``models.keypoints``) on in-memory
samples: frames at network scale with the 9 control points of every labelled object.

``train_keypoints`` is the shared loop (``models.optimisation``: AdamW, warm-up and cosine
schedule, seeded per epoch, a callback per epoch for checkpoints and recordings) with the
thesis' loss. Augmentation is the detector's zoom / crop and colour jitter with the points
moved by the same affine matrix; there is no flip, since a mirrored box has its corners in
the other handedness. Validation matches predicted objects to labelled ones per image and
class (Hungarian on centre distance, scipy) and reports the thesis' 5-pixel accuracy on
the 9 points (the mean distance under 5 frame pixels), the mean pixel error and the share
of labelled objects found. For symmetric objects the error is the smallest over the
equivalent corner orders, with or without the symmetry-aware loss, so that both are
measured alike.

Shapes: points (N, 9, 2) pixels, pixel centres at integers (the workbench convention).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from workbench.models.augment import AugmentConfig, augment_images
from workbench.models.data import padded_size, to_batch, to_frame_points
from workbench.models.keypoint_heatmaps import (
    KeypointHeatmapNet,
    decode_keypoint_heatmaps,
    keypoint_heatmap_loss,
)
from workbench.models.keypoints import (
    CENTRE,
    KeypointConfig,
    KeypointNet,
    decode_keypoint_peaks,
    keypoint_loss,
    symmetric_orders,
)
from workbench.models.optimisation import (
    EpochReport,
    Optimisation,
    configure_torch,
    load_optimizer_tensors,
    make_optimizer,
    run_epochs,
)


@dataclass(frozen=True)
class KeypointTrainConfig(Optimisation):
    """Everything a keypoint training run depends on (saved in the model's manifest): the
    network, the augmentation (no flip), the input scale, the decoding's score and the
    validation's match distance, with the shared optimisation (32 epochs, batch 8: four
    rooms' 600 frames train in under 30 minutes on 2 CPU cores, past the epoch where their
    validation error levels off). ``input_scale`` 0.65 brings 640 x 480 frames to 416 x
    312, the thesis' 416 wide."""

    epochs: int = 32
    keypoints: KeypointConfig = field(default_factory=KeypointConfig)
    augment: AugmentConfig = field(default_factory=lambda: AugmentConfig(flip=0.0))
    input_scale: float = 0.65
    min_score: float = 0.1  # confidence x class probability of a decoded object
    match_px: float = 64.0  # a prediction's centre within this of a label's (frame pixels)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 < self.input_scale <= 4:
            raise ValueError(f"input_scale must be in (0, 4], got {self.input_scale}")
        if self.augment.flip != 0:
            raise ValueError("augment.flip must be 0 for keypoints (a flip mirrors the corners)")
        if not 0 <= self.min_score < 1 or not self.match_px > 0:
            raise ValueError("min_score must be in [0, 1) and match_px > 0")


@dataclass
class KeypointSamples:
    """Frames with their labelled objects, at network scale. ``origin`` (scene, frame_id)
    and ``object_ids`` say where each came from; ``symmetry`` per object is one of
    ``models.keypoints.SYMMETRIES``."""

    images: list[np.ndarray]  # (h, w, 3) uint8
    points: list[np.ndarray]  # (N_i, 9, 2) float64 network pixels
    classes: list[np.ndarray]  # (N_i,) int64
    symmetry: list[list[str]]
    object_ids: list[np.ndarray]  # (N_i,) int64
    frame_sizes: list[tuple[int, int]]  # original (width, height)
    origin: list[tuple[str, int]]
    class_names: tuple[str, ...]
    # A first stage's predictions per frame (dicts of class index, score, points (9, 2)
    # frame pixels), when a crop stage is validated after it; None otherwise.
    first_stage: list[list[dict]] | None = None

    def __len__(self) -> int:
        return len(self.images)


def warp_points(points: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
    """(N, 9, 2) pixel points under a (2, 3) pixel-centre affine matrix."""
    m = matrix.to(points.dtype)
    return points @ m[:, :2].T + m[:, 2]


def augment_keypoint_batch(images, targets, out_size, config: AugmentConfig, generator):
    """(B, 3, H, W) images and their targets -> warped images and targets; objects whose
    centre leaves the output are dropped (their corners may lie outside)."""
    warped, matrices = augment_images(images, out_size, config, generator)
    h, w = out_size
    out = []
    for target, matrix in zip(targets, matrices, strict=True):
        points = warp_points(target["points"], matrix)
        centre = points[:, CENTRE]
        keep = (centre[:, 0] >= -0.5) & (centre[:, 0] < w - 0.5)
        keep &= (centre[:, 1] >= -0.5) & (centre[:, 1] < h - 0.5)
        index = torch.nonzero(keep).flatten().tolist()
        out.append(
            {
                "points": points[keep],
                "classes": target["classes"][keep],
                "symmetry": [target["symmetry"][k] for k in index],
            }
        )
    return warped, out


def build_keypoint_model(
    config: KeypointTrainConfig, class_names, state: dict | None = None
) -> KeypointHeatmapNet | KeypointNet:
    """The network of ``config.keypoints.head`` for ``class_names``, with weights seeded
    from ``config.seed`` (or ``state``)."""
    torch.manual_seed(config.seed)
    network = replace(config.keypoints, classes=tuple(class_names))
    model = KeypointHeatmapNet(network) if network.head == "centernet" else KeypointNet(network)
    if state is not None:
        model.load_state_dict(state)
    return model


def network_loss(model, outputs: dict, targets: list[dict]) -> dict:
    """The loss of the model's head: CenterNet's or the thesis' Eq. 3.3."""
    if isinstance(model, KeypointHeatmapNet):
        return keypoint_heatmap_loss(outputs, targets, model.config)
    return keypoint_loss(outputs, targets, model.config)


def decode_network(model, outputs: dict, min_score: float) -> list[list[dict]]:
    """The decoding of the model's head (points in network pixels)."""
    if isinstance(model, KeypointHeatmapNet):
        c = model.config
        return decode_keypoint_heatmaps(
            outputs, min_score, refine=c.refine, corner_score=c.corner_score
        )
    return decode_keypoint_peaks(outputs, min_score=min_score)


def _targets(samples: KeypointSamples, index: list[int]) -> list[dict]:
    return [
        {
            "points": torch.as_tensor(samples.points[i], dtype=torch.float64),
            "classes": torch.as_tensor(samples.classes[i], dtype=torch.long),
            "symmetry": list(samples.symmetry[i]),
        }
        for i in index
    ]


def train_keypoints(
    config: KeypointTrainConfig,
    train: KeypointSamples,
    validation: KeypointSamples | None = None,
    resume: dict | None = None,
    on_epoch: Callable[[EpochReport, torch.nn.Module, torch.optim.Optimizer], None] | None = None,
    progress: bool = True,
) -> KeypointHeatmapNet | KeypointNet:
    """Train the keypoint network on ``train``; validate on ``validation`` (5-px accuracy,
    pixel error) after every ``validate_every`` epochs. ``resume``: {"model", "optimizer",
    "epoch"} to go on from. Returns the model in eval mode."""
    if len(train) == 0:
        raise ValueError("no training images")
    device = configure_torch(config.threads, config.device)
    model = build_keypoint_model(config, train.class_names, resume["model"] if resume else None)
    model = model.to(device)
    optimizer = make_optimizer(model, config)
    if resume and resume.get("optimizer"):
        load_optimizer_tensors(optimizer, resume["optimizer"])
    start = int(resume["epoch"]) if resume else 0
    size = padded_size(max(i.shape[0] for i in train.images), max(i.shape[1] for i in train.images))

    def batch_loss(idx: list[int], generator: torch.Generator) -> dict:
        images = to_batch([train.images[i] for i in idx], size)
        targets = _targets(train, idx)
        if config.augment.enabled:
            images, targets = augment_keypoint_batch(
                images, targets, size, config.augment, generator
            )
        return network_loss(model, model(images.to(device)), targets)

    def validate(report: EpochReport) -> None:
        report.validation = keypoint_accuracy(
            predict_keypoint_samples(model, validation, config), validation, config
        )

    run_epochs(
        config, model, optimizer, len(train), batch_loss, start,
        validate if validation is not None and len(validation) else None,
        on_epoch, _describe if progress else None,
    )  # fmt: skip
    return model.eval()


def _describe(report: EpochReport) -> str:
    v = report.validation
    val = f"  val acc5 {v['acc5_points']:.3f} err {v['mean_px']:.1f} px" if v else ""
    return (
        f"epoch {report.epoch}: loss {report.losses['total']:.3f} (points "
        f"{report.losses['points']:.3f}) {report.images_per_second:.1f} img/s{val}"
    )


def predict_keypoints(
    model: KeypointHeatmapNet | KeypointNet,
    images: list[np.ndarray],
    frame_sizes,
    min_score: float = 0.1,
    batch_size: int = 8,
) -> list[list[dict]]:
    """Per image (network scale), the decoded objects with points in frame pixels: dicts of
    class (index), score and points (9, 2) float64."""
    model.eval()
    device = next(model.parameters()).device
    out = []
    with torch.no_grad():
        for start in range(0, len(images), batch_size):
            chunk = images[start : start + batch_size]
            decoded = decode_network(model, model(to_batch(chunk).to(device)), min_score)
            for image, size, found in zip(
                chunk, frame_sizes[start : start + batch_size], decoded, strict=True
            ):
                scale = (image.shape[1] / size[0], image.shape[0] / size[1])
                out.append(
                    [
                        {
                            "class": d["class"],
                            "score": d["score"],
                            "points": to_frame_points(d["points"].cpu().double().numpy(), scale),
                        }
                        for d in found
                    ]
                )
    return out


def predict_keypoint_samples(model, samples: KeypointSamples, config: KeypointTrainConfig):
    """``predict_keypoints`` over the samples with the config's threshold and batch size."""
    return predict_keypoints(
        model, samples.images, samples.frame_sizes, config.min_score, config.batch_size
    )


def symmetric_point_error(predicted: np.ndarray, truth: np.ndarray, symmetry: str) -> float:
    """Mean distance (pixels) of (9, 2) predicted points to the truth in the closest of the
    box's equivalent corner orders."""
    return float(symmetric_point_distances(predicted, truth, symmetry).mean())


def symmetric_point_distances(predicted: np.ndarray, truth: np.ndarray, symmetry: str) -> np.ndarray:  # fmt: skip
    """(9,) distances (pixels) of (9, 2) predicted points to the truth, point by point in
    the box's equivalent corner order of the lowest mean distance."""
    orders = symmetric_orders(symmetry).numpy()
    distances = np.linalg.norm(predicted[None] - truth[orders], axis=-1)  # (O, 9)
    return distances[int(np.argmin(distances.mean(axis=1)))]


def match_objects(found: list[dict], truth_points, truth_classes, match_px: float):
    """Predictions to labelled objects of one image, per class, one to one (Hungarian on the
    centre distance, pairs beyond ``match_px`` refused): a list of (truth index, found
    index) pairs."""
    pairs = []
    for c in np.unique(truth_classes):
        rows = np.flatnonzero(truth_classes == c)
        cols = [j for j, d in enumerate(found) if d["class"] == c]
        if not len(rows) or not cols:
            continue
        centres = np.stack([found[j]["points"][CENTRE] for j in cols])
        cost = np.linalg.norm(truth_points[rows, CENTRE][:, None] - centres[None], axis=-1)
        for r, k in zip(*linear_sum_assignment(cost), strict=True):
            if cost[r, k] <= match_px:
                pairs.append((int(rows[r]), cols[k]))
    return pairs


def keypoint_accuracy(
    predictions: list[list[dict]], samples: KeypointSamples, config: KeypointTrainConfig
) -> dict[str, float]:
    """acc5_points (labelled objects whose matched prediction's mean 9-point error is under
    5 frame pixels; unmatched ones count as failures), mean_px and p90_px (the mean and the
    90th percentile over the matched; the localisation's association gate), found (matched
    / labelled) and n_objects."""
    errors, n_objects = [], 0
    for found, points, classes, symmetry, image, size in zip(
        predictions, samples.points, samples.classes, samples.symmetry, samples.images,
        samples.frame_sizes, strict=True,
    ):  # fmt: skip
        scale = (image.shape[1] / size[0], image.shape[0] / size[1])
        truth = to_frame_points(points, scale)
        n_objects += len(truth)
        for t, f in match_objects(found, truth, classes, config.match_px):
            errors.append(symmetric_point_error(found[f]["points"], truth[t], symmetry[t]))
    return point_error_summary(np.asarray(errors), n_objects)


def point_error_summary(errors: np.ndarray, n_objects: int) -> dict[str, float]:
    """The validation's statistics of the (M,) 9-point errors (pixels) of the M found among
    ``n_objects`` labelled objects: acc5_points (under 5 px, over all labelled), mean_px,
    p90_px (over the found), found (M / n_objects) and n_objects; NaN where undefined."""
    return {
        "acc5_points": float((errors < 5.0).sum() / n_objects) if n_objects else float("nan"),
        "mean_px": float(errors.mean()) if len(errors) else float("nan"),
        "p90_px": float(np.percentile(errors, 90)) if len(errors) else float("nan"),
        "found": float(len(errors) / n_objects) if n_objects else float("nan"),
        "n_objects": float(n_objects),
    }
