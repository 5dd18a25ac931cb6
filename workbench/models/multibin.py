"""MultiBin: orientation and dimensions from an object's crop (the ship thesis, Section
3.4.2, Eq. 3.14-3.18; Deep3DBox, Mousavian et al. 2017).

The local yaw (KITTI's alpha: the yaw relative to the ray through the object, Eq. 3.13) is
split into ``n_bins`` bins of width w = 2 pi / n, bin i centred at c_i = i w, each widened
by ``overlap`` w / 2 on both sides, so that neighbouring bins share an overlap of
``overlap`` w (10 % in the thesis). The head predicts per bin a confidence (softmax over the
bins) and an offset (cos, sin) from the bin centre, L2-normalised (Fig. 3.9), and the
dimensions as residuals to the class's mean (h, w, l).

Losses, for a batch of n objects:

- L_conf: cross-entropy of the bin confidences with a target spread evenly over the bins
  that cover the angle (one bin, or two in an overlap);
- L_o: Eq. 3.14 per covering bin, (cos d - cos d^)^2 + (sin d - sin d^)^2 = 2 - 2 cos(d - d^)
  for unit vectors, averaged over the covering bins and the batch (Eq. 3.15 sums over the
  covering bins without that average, which weights overlap samples twice and lets the
  loss go below zero);
- L_dims: Eq. 3.17, the squared residual error summed over (h, w, l), mean over the batch;
  the residuals are relative to the class mean, (D - D_mean) / D_mean, not metres: ship
  classes span 6 m small craft to 130 m container ships, where a metre residual would
  let the largest class dominate the loss (for KITTI's cars the two differ by a factor);
- L = alpha L_dims + L_conf + beta L_o (Eq. 3.18; alpha 4, beta 10 in the thesis).

Decoding: the most confident bin's centre plus its offset's angle, wrapped; dimensions are
the class mean times (1 + the residual). Horizontal flips of a crop map alpha to pi - alpha.

Network: the workbench backbone (``models.backbone``) over the crop resized to
``crop_size``, pooled to 4 x 4, then, with the class one-hot and the 2D box's log aspect
ratio joined, the three branches of Fig. 3.9 (fully connected, LeakyReLU, dropout: the
thesis' changes to Deep3DBox). The crop is resized to a square, as in Deep3DBox, which
hides the box's shape; for a 20:1 container ship that shape is most of what tells its
yaw, so it is given back as an input.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch
from torch import nn

from workbench.evaluate.metrics3d import (
    mse_dimensions,
    orientation_error,
    orientation_score,
    yaw_difference,
)
from workbench.models.backbone import Backbone, BackboneConfig
from workbench.models.data import one_hot
from workbench.models.optimisation import (
    EpochReport,
    Optimisation,
    configure_torch,
    load_optimizer_tensors,
    make_optimizer,
    run_epochs,
)
from workbench.transforms import wrap_angle

POOLED = 4


@dataclass(frozen=True)
class MultiBinConfig(Optimisation):
    """The head (bins, overlap, branch widths, dropout, LeakyReLU slope), the loss weights
    (alpha for the dimensions, beta for the offsets), classes and their mean (h, w, l)
    (filled from the training data), and the training run: the frames and boxes trained
    on, the flip augmentation and the shared optimisation (30 epochs, batch 32)."""

    crop_size: int = 64
    n_bins: int = 2
    overlap: float = 0.1
    backbone: BackboneConfig = field(default_factory=lambda: BackboneConfig(widths=(16, 32, 64, 96), pyramid_channels=32))  # fmt: skip
    dims_hidden: int = 256
    orientation_hidden: int = 256
    dropout: float = 0.3
    leaky_slope: float = 0.1
    alpha: float = 4.0
    beta: float = 10.0
    classes: tuple[str, ...] = ()
    mean_dims: tuple[tuple[float, float, float], ...] = ()
    batch_size: int = 32
    warmup_steps: int = 50
    frame_step: int = 2
    min_box_px: int = 6  # shorter 2D box sides are not trained on
    min_visible_iou: float = 0.8  # mask box vs projected 3D box: "fully visible" (thesis)
    flip_augment: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_bins < 1 or not 0.0 <= self.overlap < 1.0:
            raise ValueError("MultiBinConfig: n_bins must be >= 1 and overlap in [0, 1)")
        if self.crop_size < 32 or self.crop_size % 32:
            raise ValueError(f"MultiBinConfig: crop_size {self.crop_size} must be a positive multiple of 32")  # fmt: skip
        if self.mean_dims and len(self.mean_dims) != len(self.classes):
            raise ValueError("MultiBinConfig: one mean (h, w, l) per class")
        if self.frame_step < 1:
            raise ValueError(f"MultiBinConfig: frame_step must be >= 1, got {self.frame_step}")


def bin_centres(n_bins: int) -> np.ndarray:
    """(n,) bin centres c_i = i 2 pi / n, wrapped to [-pi, pi)."""
    return wrap_angle(np.arange(n_bins) * 2 * math.pi / n_bins)


def encode_angles(alpha: np.ndarray, n_bins: int, overlap: float) -> tuple[np.ndarray, np.ndarray]:
    """(N,) local yaws -> covering (N, n) bool (the bins whose widened range holds the
    angle) and offsets (N, n, 2): (cos, sin) of the angle minus each bin's centre."""
    alpha = np.asarray(alpha, dtype=np.float64).reshape(-1)
    delta = wrap_angle(alpha[:, None] - bin_centres(n_bins)[None])
    half = math.pi / n_bins * (1.0 + overlap)
    covering = np.abs(delta) <= half + 1e-12
    return covering, np.stack([np.cos(delta), np.sin(delta)], axis=-1)


def decode_angles(confidence: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(N, n) confidences (logits or probabilities) and (N, n, 2) offsets -> (N,) local yaw:
    the most confident bin's centre plus its offset's angle, wrapped."""
    confidence, offsets = np.asarray(confidence), np.asarray(offsets)
    best = np.argmax(confidence, axis=1)
    chosen = offsets[np.arange(len(best)), best]
    return wrap_angle(
        bin_centres(confidence.shape[1])[best] + np.arctan2(chosen[:, 1], chosen[:, 0])
    )


def flip_alpha(alpha):
    """The local yaw of the horizontally mirrored crop: pi - alpha, wrapped."""
    return wrap_angle(math.pi - alpha)


class MultiBinNet(nn.Module):
    """(B, 3, S, S) crops in [0, 1], (B, C) class one-hots and (B, 1) log aspect ratios of
    the 2D boxes -> confidences (B, n) logits, offsets (B, n, 2) unit vectors, dimension
    residuals (B, 3)."""

    def __init__(self, config: MultiBinConfig):
        super().__init__()
        self.config = config
        self.backbone = Backbone(config.backbone)
        self.pool = nn.AdaptiveAvgPool2d(POOLED)
        width = config.backbone.pyramid_channels * POOLED * POOLED + max(len(config.classes), 1) + 1

        def branch(hidden: int, out: int) -> nn.Sequential:
            return nn.Sequential(
                nn.Linear(width, hidden), nn.LeakyReLU(config.leaky_slope), nn.Dropout(config.dropout),
                nn.Linear(hidden, hidden), nn.LeakyReLU(config.leaky_slope), nn.Dropout(config.dropout),
                nn.Linear(hidden, out),
            )  # fmt: skip

        n = config.n_bins
        self.confidence = branch(config.orientation_hidden, n)
        self.orientation = branch(config.orientation_hidden, 2 * n)
        self.dimensions = branch(config.dims_hidden, 3)

    def forward(self, crops: torch.Tensor, one_hot: torch.Tensor, log_aspect: torch.Tensor):
        """See the class docstring."""
        features = torch.cat([self.pool(self.backbone(crops)).flatten(1), one_hot, log_aspect], dim=1)  # fmt: skip
        offsets = self.orientation(features).view(len(crops), self.config.n_bins, 2)
        offsets = nn.functional.normalize(offsets, dim=-1)  # the L2 normalisation of Fig. 3.9
        return self.confidence(features), offsets, self.dimensions(features)


def multibin_loss(
    confidence: torch.Tensor,
    offsets: torch.Tensor,
    residuals: torch.Tensor,
    covering: torch.Tensor,
    target_offsets: torch.Tensor,
    target_residuals: torch.Tensor,
    config: MultiBinConfig,
) -> dict:
    """Eq. 3.14-3.18 (see the module docstring): confidence (B, n) logits, offsets (B, n, 2),
    residuals (B, 3); covering (B, n) bool, target offsets (B, n, 2), target residuals (B, 3).
    Returns total, confidence, orientation and dimensions losses."""
    cover = covering.to(confidence.dtype)
    n_cover = cover.sum(1).clamp(min=1.0)
    soft = cover / n_cover[:, None]
    l_conf = -(soft * torch.log_softmax(confidence, dim=1)).sum(1).mean()
    per_bin = ((offsets - target_offsets) ** 2).sum(-1)  # 2 - 2 cos(d - d^) for unit vectors
    l_o = ((per_bin * cover).sum(1) / n_cover).mean()
    l_dims = ((residuals - target_residuals) ** 2).sum(1).mean()
    total = config.alpha * l_dims + l_conf + config.beta * l_o
    return {"total": total, "confidence": l_conf, "orientation": l_o, "dimensions": l_dims}


def dimension_residuals(config: MultiBinConfig, labels, hwl: np.ndarray) -> np.ndarray:
    """(N, 3) targets of the dimension branch: (hwl - class mean) / class mean."""
    means = class_means(config, labels)
    return (np.asarray(hwl, dtype=np.float64) - means) / np.where(means > 0, means, 1.0)


def class_means(config: MultiBinConfig, labels) -> np.ndarray:
    """(N, 3) each label's class mean (h, w, l); zeros for classes the model does not know."""
    means = {c: m for c, m in zip(config.classes, config.mean_dims, strict=True)}
    return np.array([means.get(name, (0.0, 0.0, 0.0)) for name in labels], np.float64).reshape(-1, 3)  # fmt: skip


def log_aspect(boxes: np.ndarray) -> np.ndarray:
    """(N, 4) boxes -> (N, 1) float32 log(width / height)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.log(np.maximum(b[:, 2] - b[:, 0], 1e-3) / np.maximum(b[:, 3] - b[:, 1], 1e-3)).astype(np.float32)[:, None]  # fmt: skip


@dataclass
class MultiBinSamples:
    """Crops (N, S, S, 3) uint8, class labels (N,), local yaw alpha (N,), true (h, w, l)
    (N, 3), the 2D boxes (N, 4), and where each came from (scene, frame_id, object_id)."""

    crops: np.ndarray
    labels: np.ndarray
    alpha: np.ndarray
    hwl: np.ndarray
    boxes: np.ndarray
    source: list[tuple] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.labels)

    @classmethod
    def concat(cls, parts: list[MultiBinSamples]) -> MultiBinSamples:
        """One sample set from several scenes'."""
        return cls(
            np.concatenate([p.crops for p in parts]), np.concatenate([p.labels for p in parts]),
            np.concatenate([p.alpha for p in parts]), np.concatenate([p.hwl for p in parts]),
            np.concatenate([p.boxes for p in parts]), [s for p in parts for s in p.source],
        )  # fmt: skip


def predict(model: MultiBinNet, crops: np.ndarray, labels, boxes: np.ndarray, batch_size: int = 64):  # fmt: skip
    """(N, S, S, 3) uint8 crops, their classes and 2D boxes (N, 4) -> (alpha (N,), hwl
    (N, 3), confidence (N, n) softmax); eval mode, no gradients."""
    model.eval()
    device = next(model.parameters()).device
    alphas, dims, confs = [], [], []
    labels = np.asarray(labels, dtype=object)
    aspect = log_aspect(boxes)
    with torch.no_grad():
        for start in range(0, len(crops), batch_size):
            batch = torch.from_numpy(np.ascontiguousarray(crops[start : start + batch_size])).permute(0, 3, 1, 2)  # fmt: skip
            hot = torch.from_numpy(one_hot(labels[start : start + batch_size], model.config.classes))  # fmt: skip
            ratio = torch.from_numpy(aspect[start : start + batch_size])
            conf, off, res = model(
                batch.float().div(255.0).to(device), hot.to(device), ratio.to(device)
            )
            conf, off = conf.softmax(1).cpu().double().numpy(), off.cpu().double().numpy()
            alphas.append(decode_angles(conf, off))
            means = class_means(model.config, labels[start : start + batch_size])
            dims.append(means * (1.0 + res.cpu().double().numpy()))
            confs.append(conf)
    if not alphas:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, model.config.n_bins))
    return np.concatenate(alphas), np.maximum(np.concatenate(dims), 1e-3), np.concatenate(confs)


def crop_boxes(image: np.ndarray, boxes: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) image, (N, 4) boxes (outer pixel edges) -> (N, size, size, 3) uint8 crops,
    each box's pixels resized to the square (its aspect ratio is not kept, as Deep3DBox)."""

    height, width = image.shape[:2]
    out = np.zeros((len(boxes), size, size, 3), np.uint8)
    for i, (x1, y1, x2, y2) in enumerate(np.asarray(boxes, dtype=np.float64).reshape(-1, 4)):
        c1, r1 = max(int(np.floor(x1 + 0.5)), 0), max(int(np.floor(y1 + 0.5)), 0)
        c2, r2 = min(int(np.ceil(x2 - 0.5)), width - 1), min(int(np.ceil(y2 - 0.5)), height - 1)
        if c2 < c1 or r2 < r1:
            continue
        out[i] = cv2.resize(image[r1 : r2 + 1, c1 : c2 + 1], (size, size), interpolation=cv2.INTER_AREA)  # fmt: skip
    return out


def validation_metrics(model: MultiBinNet, samples: MultiBinSamples) -> dict:
    """Table 4.2's OS, OE (deg) and MSE_d over the samples, and the median |d alpha| (deg)."""
    alpha, hwl, _ = predict(model, samples.crops, samples.labels, samples.boxes)
    os_ = orientation_score(alpha, samples.alpha)
    return {
        "OS": os_,
        "OE_deg": math.degrees(orientation_error(os_)),
        "median_error_deg": float(np.degrees(np.median(yaw_difference(alpha, samples.alpha)))),
        "MSE_d": mse_dimensions(hwl, samples.hwl),
    }


def train_multibin_net(
    config: MultiBinConfig,
    train: MultiBinSamples,
    validation: MultiBinSamples | None = None,
    resume: dict | None = None,
    on_epoch: Callable[[EpochReport, MultiBinNet, torch.optim.Optimizer], None] | None = None,
    progress: bool = True,
) -> MultiBinNet:
    """Train MultiBin on ``train`` (``config.classes`` and ``mean_dims`` set) with the shared
    epoch loop, crops mirrored at random (``flip_augment``, the local yaw with them);
    validation reports Table 4.2's metrics (``validation_metrics``). ``resume``: {"model",
    "optimizer", "epoch"} to go on from. Returns the model in eval mode."""
    if len(train) == 0:
        raise ValueError("no training samples")
    device = configure_torch(config.threads, config.device)
    resume = resume or {}
    torch.manual_seed(config.seed)
    model = MultiBinNet(config)
    if resume.get("model") is not None:
        model.load_state_dict(resume["model"])
    model.to(device)
    optimizer = make_optimizer(model, config)
    if resume.get("optimizer"):
        load_optimizer_tensors(optimizer, resume["optimizer"])
    hot_all = one_hot(train.labels, config.classes)
    residual_all = dimension_residuals(config, train.labels, train.hwl)
    aspect_all = log_aspect(train.boxes)

    def batch_loss(idx, generator):
        crops = torch.from_numpy(train.crops[idx]).permute(0, 3, 1, 2).float().div(255.0)
        alpha = train.alpha[idx].copy()
        if config.flip_augment:
            flip = (torch.rand(len(idx), generator=generator) < 0.5).numpy()
            if flip.any():
                crops[flip] = crops[flip].flip(3)
                alpha[flip] = flip_alpha(alpha[flip])
        covering, offsets = encode_angles(alpha, config.n_bins, config.overlap)
        out = model(crops.to(device), torch.from_numpy(hot_all[idx]).to(device), torch.from_numpy(aspect_all[idx]).to(device))  # fmt: skip
        return multibin_loss(
            *out, torch.from_numpy(covering).to(device),
            torch.from_numpy(offsets.astype(np.float32)).to(device),
            torch.from_numpy(residual_all[idx].astype(np.float32)).to(device), config,
        )  # fmt: skip

    def validate(report: EpochReport):
        if validation is not None and len(validation):
            report.validation.update(validation_metrics(model, validation))

    run_epochs(
        config, model, optimizer, len(train), batch_loss, resume.get("epoch", 0), validate,
        on_epoch, _describe if progress else None,
    )  # fmt: skip
    return model.eval()


def _describe(report: EpochReport) -> str:
    v, losses = report.validation, report.losses
    val = f"  val OE {v['OE_deg']:.1f} deg, median {v['median_error_deg']:.1f} deg, MSE_d {v['MSE_d']:.3f}" if v else ""  # fmt: skip
    return f"epoch {report.epoch}: loss {losses['total']:.4f} (conf {losses['confidence']:.3f}, orientation {losses['orientation']:.4f}, dims {losses['dimensions']:.4f}) {report.images_per_second:.0f} crops/s{val}"  # fmt: skip
