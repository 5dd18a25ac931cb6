"""The learned 3D refinement of the worksite paper (section 3.2-3.3): a small VoxNet-like 3D CNN
over the carved anchor grid regresses the box's position and size encodings (Eq. 4-5,
``lift.anchor_coding.encode_box``) with the Huber losses of Eq. 6-7, and (``predict_yaw``, the
workbench's extension: the paper's boxes keep the anchor's orientation) the box's yaw
relative to the anchor as (sin 4r, cos 4r), with a third Huber term.

Input channels per voxel (``grid_channels``): the paper's alpha (not free), occupied (on the
measured surface), unknown (no measurement) and the pixel's RGB in [0, 1]. The paper joins
the 3D features with Mask R-CNN's RoIAlign features; the workbench's detectors have no RoI
features to share, so the detection's class (one-hot) is joined instead, which lets the
network learn per-class size priors.

Network: three 3x3x3 conv + batch norm + ReLU + 2x max-pool blocks (G = 24 -> 3), a fully
connected layer of 128 with the class one-hot, then 6 outputs (3 position, 3 size), or 8
with the yaw; the box quality's logit comes from a second such fully connected branch.

Anchors (``anchors``): the paper's frustum cubes, or (the workbench's extension) cubes
around the geometric lifting's boxes, so that the network corrects a box that already
overlaps its object, in a grid on the object at a finer scale and turned to its yaw.

Box quality (``predict_quality``, geometric anchors only; the workbench's extension): one
more output, a logit of the geometric box's quality, IoU-guided scoring as in PV-RCNN (Shi
et al., 2020, section 3.4): its target is the box's IoU_vol with its object, mapped to
clip(2 IoU - 0.5, 0, 1), trained by binary cross-entropy. The paper scores a 3D box by its
2D detection; a depth grid shows what the 2D score cannot (an object half hidden, beyond the
sensor's range, a detection of nothing), so per-frame 3D AP ranks the refined boxes by this
score instead. Its samples include the detections of no object the sensor measures (target
0, no box to regress), as the box has to learn to score those low.

Corrections per class (``choose_corrections``, geometric anchors): each validation picks, per
class, which parts of the predicted correction (position, size, yaw) raise that class's
validation boxes' mean IoU_vol over the geometric boxes; the refiner applies only those
(``apply_corrections``), so a class the network does not correct well keeps its geometric
box, as the keypoint network's crop stage refines only the classes it improves.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from sklearn.metrics import average_precision_score
from torch import nn

from workbench.boxes import iou_3d_upright
from workbench.lift.anchor_coding import decode_yaw
from workbench.lift.rgbd import FREE, OCCUPIED, UNKNOWN
from workbench.models.data import one_hot
from workbench.models.optimisation import (
    EpochReport,
    Optimisation,
    configure_torch,
    load_optimizer_tensors,
    make_optimizer,
    run_epochs,
)

N_CHANNELS = 6


@dataclass(frozen=True)
class Refine3DConfig(Optimisation):
    """The network (grid size, conv widths, hidden width, classes for the one-hot, whether it
    predicts the yaw), the Huber loss' delta and weights of Eq. 6-7 (and of the yaw), and
    the training run: the frames trained on,
    the flip augmentation and the shared optimisation (30 epochs, batch 32)."""

    grid_size: int = 24
    channels: tuple[int, ...] = (16, 32, 64)
    hidden: int = 128
    classes: tuple[str, ...] = ()
    huber_delta: float = 1.0
    position_weight: float = 1.0
    size_weight: float = 1.0
    predict_yaw: bool = True  # False: the paper's boxes, aligned with the anchor
    yaw_weight: float = 0.1  # the best of 0.1, 0.3 and 1 on the validation sequence
    batch_size: int = 32
    warmup_steps: int = 50
    frame_step: int = 2  # training frames: every k-th (30 Hz frames repeat each other)
    flip_augment: bool = True  # mirror grids left-right (y), with their targets
    # "frustum": the paper's anchor cubes (Eq. 1-3); "geometric" (the default: better on the
    # validation sequence and on the unseen ones): cubes around the geometric lifting's boxes
    # (``lift.rgbd.cube_around``, ``anchor_margin`` times their largest side), completed with
    # ``size_priors``: (class, length, width, height, their standard deviations, count),
    # filled from the training scenes' truth; the network predicts the box's correction.
    anchors: str = "geometric"
    anchor_margin: float = 1.5
    size_priors: tuple[tuple[str, float, float, float, float, float, float, int], ...] = ()
    predict_quality: bool = True  # the box-quality output (geometric anchors only)
    quality_weight: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.grid_size % 2 ** len(self.channels):
            raise ValueError(
                f"Refine3DConfig: grid_size {self.grid_size} must be divisible by "
                f"2^{len(self.channels)} (one 2x pooling per conv block)"
            )
        if self.frame_step < 1:
            raise ValueError(f"Refine3DConfig: frame_step must be >= 1, got {self.frame_step}")
        if self.anchors not in ("frustum", "geometric"):
            raise ValueError(f"Refine3DConfig: anchors must be 'frustum' or 'geometric', got {self.anchors!r}")  # fmt: skip
        if not math.isfinite(self.anchor_margin) or self.anchor_margin < 1.0:
            raise ValueError(f"Refine3DConfig: anchor_margin must be a number >= 1, got {self.anchor_margin}")  # fmt: skip
        if self.predict_quality and self.anchors != "geometric":
            raise ValueError("Refine3DConfig: predict_quality scores the geometric boxes; it needs anchors 'geometric' (set predict_quality false for frustum anchors)")  # fmt: skip
        if not math.isfinite(self.quality_weight) or self.quality_weight < 0:
            raise ValueError(f"Refine3DConfig: quality_weight must be a number >= 0, got {self.quality_weight}")  # fmt: skip


def grid_channels(state: np.ndarray, rgb: np.ndarray) -> np.ndarray:
    """Carved grids -> network input: state (N, G, G, G) and rgb (N, G, G, G, 3) uint8 ->
    (N, 6, G, G, G) float32 channels alpha, occupied, unknown, r, g, b."""
    state = np.asarray(state)
    out = np.empty((len(state), N_CHANNELS, *state.shape[1:]), np.float32)
    out[:, 0] = (state != FREE) & (state != UNKNOWN)
    out[:, 1] = state == OCCUPIED
    out[:, 2] = state == UNKNOWN
    out[:, 3:] = np.moveaxis(np.asarray(rgb), -1, 1) / 255.0
    return out


def n_encoding(config: Refine3DConfig) -> int:
    """The encoding's length: 6 (Eq. 4-5), or 8 with the yaw's (sin 4r, cos 4r)."""
    return 8 if config.predict_yaw else 6


def n_outputs(config: Refine3DConfig) -> int:
    """The network's outputs: the encoding, then the box-quality logit with
    ``predict_quality``."""
    return n_encoding(config) + int(config.predict_quality)


def quality_target(iou: np.ndarray) -> np.ndarray:
    """(N,) IoU_vol -> (N,) the box-quality target clip(2 IoU - 0.5, 0, 1) (PV-RCNN's
    IoU-guided scoring): 0 up to IoU 0.25, 1 from 0.75, linear between."""
    return np.clip(2.0 * np.asarray(iou, np.float64) - 0.5, 0.0, 1.0)


class VoxelRefiner(nn.Module):
    """(B, 6, G, G, G) grids and (B, n_classes) one-hots -> (B, 6 or 8) encodings (Eq. 4-5,
    and the yaw with ``predict_yaw``), then the box-quality logit with ``predict_quality``."""

    def __init__(self, config: Refine3DConfig):
        super().__init__()
        self.config = config
        layers, width = [], N_CHANNELS
        for out in config.channels:
            layers += [
                nn.Conv3d(width, out, 3, padding=1, bias=False),
                nn.BatchNorm3d(out),
                nn.ReLU(inplace=True),
                nn.MaxPool3d(2),
            ]
            width = out
        self.features = nn.Sequential(*layers)
        cells = (config.grid_size // 2 ** len(config.channels)) ** 3
        n_classes = max(len(config.classes), 1)
        self.head = nn.Sequential(
            nn.Linear(width * cells + n_classes, config.hidden),
            nn.ReLU(inplace=True),
            nn.Linear(config.hidden, n_encoding(config)),
        )
        # The box quality has a branch of its own on the shared features, as PV-RCNN's
        # confidence and box branches, so that its loss does not bend the encodings' layer.
        self.quality_head = None
        if config.predict_quality:
            self.quality_head = nn.Sequential(
                nn.Linear(width * cells + n_classes, config.hidden),
                nn.ReLU(inplace=True),
                nn.Linear(config.hidden, 1),
            )
        if config.anchors == "geometric":
            # It predicts a correction of the geometric box: zero at the start, so that an
            # untrained network gives the geometric lifting's boxes.
            nn.init.zeros_(self.head[-1].weight)
            nn.init.zeros_(self.head[-1].bias)

    def forward(self, grids: torch.Tensor, one_hot: torch.Tensor) -> torch.Tensor:
        """(B, 6, G, G, G) grids and (B, C) class one-hots -> (B, ``n_outputs``)."""
        joined = torch.cat([self.features(grids).flatten(1), one_hot], dim=1)
        if self.quality_head is None:
            return self.head(joined)
        return torch.cat([self.head(joined), self.quality_head(joined)], dim=1)


def refine_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    config: Refine3DConfig,
    regress: torch.Tensor | None = None,
    quality: torch.Tensor | None = None,
) -> dict:
    """Eq. 6-7: Huber losses of the position (0-2) and size (3-5) encodings, and of the yaw's
    (6-7) with ``predict_yaw``, each the mean of the per-component sum over the (B,) rows
    ``regress`` (all when None; 0 when none); with ``predict_quality``, the binary
    cross-entropy of the last output's logit against the (B,) ``quality`` targets."""
    huber = nn.functional.huber_loss
    rows = torch.ones(len(pred), dtype=torch.bool, device=pred.device) if regress is None else regress  # fmt: skip
    weight = rows.to(pred.dtype) / rows.sum().clamp(min=1)

    def term(a: int, b: int) -> torch.Tensor:
        per_row = huber(pred[:, a:b], target[:, a:b], delta=config.huber_delta, reduction="none").sum(1)  # fmt: skip
        return (per_row * weight).sum()

    pos, size = term(0, 3), term(3, 6)
    total = config.position_weight * pos + config.size_weight * size
    out = {"total": total, "position": pos, "size": size}
    if config.predict_yaw:
        out["yaw"] = term(6, 8)
        out["total"] = out["total"] + config.yaw_weight * out["yaw"]
    if config.predict_quality:
        if quality is None:
            raise ValueError("refine_loss: a network with predict_quality needs the quality targets")  # fmt: skip
        out["quality"] = nn.functional.binary_cross_entropy_with_logits(pred[:, -1], quality)
        out["total"] = out["total"] + config.quality_weight * out["quality"]
    return out


def flip_left_right(grids: torch.Tensor, targets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """Mirror grids along the anchor's y (left) axis and the targets with them: the y offset
    changes sign, sizes stay (the anchor frame is x forward, y left, z up), and a relative
    yaw r becomes -r (sin 4r changes sign)."""
    flipped = targets.clone()
    flipped[:, 1] = -flipped[:, 1]
    if flipped.shape[1] == 8:
        flipped[:, 6] = -flipped[:, 6]
    return grids.flip(3), flipped


@dataclass
class RefineSamples:
    """Training samples: state (N, G, G, G) uint8, rgb (N, G, G, G, 3) uint8, labels (N,),
    targets (N, 6 or 8) encodings (``lift.anchor_coding.encode_box``), the anchor cubes (N, 5: cx, cy, cz, side, yaw) and
    truth boxes (N, 7: cx, cy, cz, sx, sy, sz, yaw) for validation, where each came from
    (scene, frame_id, det_id); for geometric anchors, the size priors they were completed
    with (``lift.size_priors.SizePriors``) and ``starts`` (N, 6 or 8), the geometric box's
    encoding in its anchor, which the targets are relative to (target = the truth's
    encoding - start); None for frustum anchors. With box quality: ``quality`` (N,) its
    targets (``quality_target`` of the start box's IoU_vol with its object where the sensor
    measures the object, else 0) and ``regress`` (N,) bool, the rows with a true box
    (detections of no object have none: their targets and truth rows are zeros); None
    without (every row regresses)."""

    state: np.ndarray
    rgb: np.ndarray
    labels: np.ndarray
    targets: np.ndarray
    anchors: np.ndarray
    truth: np.ndarray
    source: list[tuple] = field(default_factory=list)
    priors: object = None
    starts: np.ndarray | None = None
    quality: np.ndarray | None = None
    regress: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.labels)

    def regressed(self) -> np.ndarray:
        """(N,) bool: the rows with a true box to regress to."""
        return np.ones(len(self), bool) if self.regress is None else self.regress

    @classmethod
    def concat(cls, parts: list[RefineSamples]) -> RefineSamples:
        """One sample set from several scenes'."""
        return cls(
            np.concatenate([p.state for p in parts]), np.concatenate([p.rgb for p in parts]),
            np.concatenate([p.labels for p in parts]), np.concatenate([p.targets for p in parts]),
            np.concatenate([p.anchors for p in parts]), np.concatenate([p.truth for p in parts]),
            [s for p in parts for s in p.source], parts[0].priors if parts else None,
            *(None if any(getattr(p, name) is None for p in parts) else np.concatenate([getattr(p, name) for p in parts])
              for name in ("starts", "quality", "regress")),
        )  # fmt: skip


def predict_refinement(
    model: VoxelRefiner, state: np.ndarray, rgb: np.ndarray, labels, batch_size: int = 64
) -> tuple[np.ndarray, np.ndarray | None]:
    """Carved grids -> (N, 6 or 8) encodings and, with ``predict_quality``, (N,) box-quality
    scores in [0, 1] (else None); eval mode, no gradients."""
    model.eval()
    device = next(model.parameters()).device
    out = []
    with torch.no_grad():
        for start in range(0, len(state), batch_size):
            grids = torch.from_numpy(grid_channels(state[start : start + batch_size], rgb[start : start + batch_size]))  # fmt: skip
            hot = torch.from_numpy(one_hot(labels[start : start + batch_size], model.config.classes))  # fmt: skip
            out.append(model(grids.to(device), hot.to(device)).cpu().double().numpy())
    raw = np.concatenate(out) if out else np.zeros((0, n_outputs(model.config)))
    encodings = raw[:, : n_encoding(model.config)]
    if not model.config.predict_quality:
        return encodings, None
    return encodings, 1.0 / (1.0 + np.exp(-raw[:, -1]))


def decoded_iou(samples: RefineSamples, encodings: np.ndarray) -> np.ndarray:
    """(N,) IoU_vol of the boxes decoded from ``encodings`` with the samples' true boxes."""
    a = samples.anchors
    offset = encodings[:, :3] * a[:, 3:4]  # in the anchor's axes (x forward, y left, z up)
    c, s = np.cos(a[:, 4]), np.sin(a[:, 4])
    centre = a[:, :3] + np.column_stack([c * offset[:, 0] - s * offset[:, 1], s * offset[:, 0] + c * offset[:, 1], offset[:, 2]])  # fmt: skip
    size = np.clip(encodings[:, 3:6] * a[:, 3:4], 1e-6, None)
    t = samples.truth
    return iou_3d_upright(
        centre, size, decode_yaw(a[:, 4], encodings), t[:, :3], t[:, 3:6], t[:, 6]
    )


def train_voxel_refiner(
    config: Refine3DConfig,
    train: RefineSamples,
    validation: RefineSamples | None = None,
    resume: dict | None = None,
    on_epoch: Callable[[EpochReport, VoxelRefiner, torch.optim.Optimizer], None] | None = None,
    progress: bool = True,
) -> VoxelRefiner:
    """Train the refinement on ``train`` (``config.classes`` set) with the shared epoch loop,
    grids mirrored left-right at random (``flip_augment``); validation reports the decoded
    boxes' mean IoU_vol with the truth and the share above 0.5. ``resume``: {"model",
    "optimizer", "epoch"} to go on from. Returns the model in eval mode."""
    if len(train) == 0:
        raise ValueError("no training samples")
    device = configure_torch(config.threads, config.device)
    resume = resume or {}
    torch.manual_seed(config.seed)
    model = VoxelRefiner(config)
    if resume.get("model") is not None:
        model.load_state_dict(resume["model"])
    model.to(device)
    optimizer = make_optimizer(model, config)
    if resume.get("optimizer"):
        load_optimizer_tensors(optimizer, resume["optimizer"])
    hot_all = one_hot(train.labels, config.classes)
    if config.predict_quality and train.quality is None:
        raise ValueError("a refinement with predict_quality needs samples with quality targets")
    regress_all = train.regressed()

    def batch_loss(idx, generator):
        grids = torch.from_numpy(grid_channels(train.state[idx], train.rgb[idx]))
        target = torch.from_numpy(train.targets[idx].astype(np.float32))
        regress = torch.from_numpy(regress_all[idx]).to(device)
        quality = None
        if config.predict_quality:
            quality = torch.from_numpy(train.quality[idx].astype(np.float32)).to(device)
        if config.flip_augment:
            flip = torch.rand(len(idx), generator=generator) < 0.5
            if flip.any():
                g, t = flip_left_right(grids[flip], target[flip])
                grids, target = grids.clone(), target.clone()
                grids[flip], target[flip] = g, t
        hot = torch.from_numpy(hot_all[idx])
        return refine_loss(model(grids.to(device), hot.to(device)), target.to(device), config, regress, quality)  # fmt: skip

    def validate(report: EpochReport):
        if validation is None or not len(validation):
            return
        encodings, quality = predict_refinement(model, validation.state, validation.rgb, validation.labels)  # fmt: skip
        rows = validation.regressed()
        if validation.starts is not None:  # corrections of the geometric boxes
            start = decoded_iou(validation, validation.starts)[rows]
            report.validation.update({"start_mean_iou": float(start.mean()), "start_iou50": float((start > 0.5).mean())})  # fmt: skip
            chosen = choose_corrections(validation, encodings, correction_parts(config))
            picked = decoded_iou(validation, apply_corrections(validation.starts, encodings, validation.labels, chosen))[rows]  # fmt: skip
            report.validation.update({"corrections": chosen, "chosen_mean_iou": float(picked.mean()), "chosen_iou50": float((picked > 0.5).mean())})  # fmt: skip
            encodings = encodings + validation.starts
        iou = decoded_iou(validation, encodings)[rows]
        report.validation.update({"mean_iou": float(iou.mean()), "iou50": float((iou > 0.5).mean())})  # fmt: skip
        if quality is not None and validation.quality is not None:
            report.validation["quality_ap"] = quality_average_precision(quality, validation.quality)

    run_epochs(
        config, model, optimizer, len(train), batch_loss, resume.get("epoch", 0), validate,
        on_epoch, _describe if progress else None,
    )  # fmt: skip
    return model.eval()


def correction_parts(config: Refine3DConfig) -> tuple[str, ...]:
    """The parts of a correction: position and size, and the yaw with ``predict_yaw``."""
    return ("position", "size", "yaw") if config.predict_yaw else ("position", "size")


PART_COLUMNS = {"position": slice(0, 3), "size": slice(3, 6), "yaw": slice(6, 8)}


def apply_corrections(starts: np.ndarray, corrections: np.ndarray, labels, chosen: dict | None) -> np.ndarray:  # fmt: skip
    """(N, 6 or 8) start encodings plus the (N, 6 or 8) predicted ``corrections``, of each
    row only the parts ``chosen`` names for its class ({class: [part, ...]}); a class
    ``chosen`` does not name keeps its start; ``chosen`` None applies every part."""
    if chosen is None:
        return starts + corrections
    out = np.array(starts, np.float64, copy=True)
    labels = np.asarray(labels)
    for name, parts in chosen.items():
        rows = labels == name
        for part in parts:
            out[rows, PART_COLUMNS[part]] += corrections[rows, PART_COLUMNS[part]]
    return out


def choose_corrections(samples: RefineSamples, corrections: np.ndarray, parts: tuple[str, ...]) -> dict[str, list[str]]:  # fmt: skip
    """Per class of the samples' rows with a true box, the subset of ``parts`` whose
    correction of the start boxes (``samples.starts``) gives that class's boxes the highest
    mean IoU_vol with their truth; a subset must beat every smaller one to be chosen (the
    empty subset, the start boxes as they are, wins ties)."""
    rows = samples.regressed()
    subsets = [list(c) for k in range(len(parts) + 1) for c in itertools.combinations(parts, k)]
    ious = []
    for subset in subsets:
        encodings = apply_corrections(samples.starts, corrections, samples.labels, {c: subset for c in set(samples.labels.tolist())})  # fmt: skip
        ious.append(decoded_iou(samples, encodings))
    chosen = {}
    for name in sorted(set(samples.labels[rows].tolist())):
        mine = rows & (samples.labels == name)
        means = [float(iou[mine].mean()) for iou in ious]
        chosen[name] = subsets[int(np.argmax(means))]  # the first maximum: the smallest subset
    return chosen


def quality_average_precision(score: np.ndarray, target: np.ndarray) -> float:
    """How well (N,) box-quality scores rank the boxes whose (N,) ``quality_target`` is 0.5
    or more (IoU_vol 0.5) first: scikit-learn's average precision (NaN without such a box)."""
    hits = np.asarray(target) >= 0.5
    if not hits.any():
        return float("nan")
    return float(average_precision_score(hits, score))


def _describe(report: EpochReport) -> str:
    v = report.validation
    val = f"  val mean IoU {v['mean_iou']:.3f}, > 0.5 {v['iou50']:.3f}" if v else ""
    if "start_mean_iou" in v:
        val += f" (geometric boxes: {v['start_mean_iou']:.3f}, > 0.5 {v['start_iou50']:.3f}; corrected per class: {v['chosen_mean_iou']:.3f}, > 0.5 {v['chosen_iou50']:.3f})"  # fmt: skip
    if "quality_ap" in v:
        val += f", quality AP {v['quality_ap']:.3f}"
    yaw = f", yaw {report.losses['yaw']:.4f}" if "yaw" in report.losses else ""
    yaw += f", quality {report.losses['quality']:.4f}" if "quality" in report.losses else ""
    return f"epoch {report.epoch}: loss {report.losses['total']:.4f} (position {report.losses['position']:.4f}, size {report.losses['size']:.4f}{yaw}) {report.images_per_second:.0f} grids/s{val}"  # fmt: skip
