"""The second stage of the 9-keypoint localisation: the 9 control points regressed again in
a fixed-size crop around each object the first stage (``models.keypoints``,
``models.keypoint_heatmaps``) found, as BB8 (Rad and Lepetit, 2017) regresses a box's
corners in a window around its detection.

Why a second stage: the first stage regresses every point of every object from one
stride-4 cell of a whole frame, so an object 60 pixels tall and one 400 pixels tall are
read at the same resolution, and on CPU-sized data it does not get below 20 pixels. In a
crop the object always fills the network's input at one scale, so the network learns one
object's shape instead of many scales, at a fraction of a frame's cost per sample.

The network: the workbench's backbone (``models.backbone``, a small ResNet with a feature
pyramid fused at stride 4) on a ``crop_size`` square, a 3x3 layer, and per class 9
heatmaps whose soft-argmax gives the points (integral regression, Sun et al., "Integral
Human Pose Regression", 2018): differentiable, sub-cell, and trained by L1 on the points
themselves, so an invisible corner (a box's back corners) is placed by the whole crop's
evidence rather than by a peak that is not there. A cross-entropy of each map against a
Gaussian at its point is added (``weight_heatmap``): from a flat map the integral loss's
gradient is weak, and the dense term gives every cell a target. The loss takes the
minimum over the box's equivalent corner orders (``symmetric_orders``), as the first
stage's.

The crop (``crop_window``): a square of ``context`` times the larger side of the points'
2D extent, centred on it, cut from the full-resolution frame (zero outside the image) and
area-resized to ``crop_size`` (``cv2.resize``; ``cv2.warpAffine`` would alias a 500-pixel
window brought to 128). Training windows come from the labels with a random shift and
scale (``jitter_shift``, ``jitter_scale``), so the network learns to correct a first
stage's misplaced window; at test time the window comes from the first stage's points,
and ``iterations`` > 1 cuts it again around the refined points. The last pass may average
the points of ``test_windows`` windows (``averaged_window_offsets``: the centred one and
windows moved by ``test_shift`` of the extent along each axis, 5, or also diagonally, 9),
test-time augmentation as pose networks average flipped or shifted inputs: the network's
error in one window is partly the window's own sampling of the image, which the others
sample differently. For the classes in ``flip_classes`` the last pass also reads every
window mirrored left to right (``mirror_crop_points``): the mirror image of a box is the
box reflected across its own x axis, seen in the mirrored frame, so the network's points
there, mirrored back and renamed by that reflection (``X_REFLECTION``), are the original
box's points. That holds for objects that look the same reflected across their box's x
axis: furniture whose front faces the box's -y side (``labels.canonical``) and whose left
and right mirror each other.

Shapes: ``CropKeypointNet(crops, classes)`` takes (B, 3, S, S) in [0, 1] (S a multiple of
32) and (B,) class indices and returns (B, 9, 2) points in crop pixels. Pixel centres are
at integers (the workbench convention); ``CropWindow.matrix`` maps frame pixels to crop
pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from workbench.models.backbone import Backbone, BackboneConfig, conv_bn_relu
from workbench.models.keypoints import symmetric_orders
from workbench.structs import CORNER_SIGNS

N_POINTS = 9
STRIDE = 4
TEST_WINDOWS = (1, 5, 9)
QUARTER_TURNS = symmetric_orders("4-fold").numpy()  # (4, 9) orders
# X_REFLECTION[k]: the point of a box that its reflection across its x axis has as point k
# (the corner of the opposite x sign; the centre, last, stays).
X_REFLECTION = np.array(
    [int(np.flatnonzero((CORNER_SIGNS == s * [-1, 1, 1]).all(axis=1))[0]) for s in CORNER_SIGNS]
    + [N_POINTS - 1]
)


@dataclass(frozen=True)
class CropConfig:
    """The crop network and its windows: the crop's side in pixels (a multiple of 32), the
    window's side as a multiple of the points' 2D extent (``context``), the training
    windows' random shift (a fraction of the extent's larger side, uniform in +-) and scale
    (log-uniform in 1 +- ``jitter_scale``), how often a prediction is cut again
    (``iterations``), and how many windows the last pass averages (``test_windows``: 1, 5
    or 9, moved by ``test_shift`` of the extent; inference only, training ignores it), and
    the classes whose last pass also reads those windows mirrored (``flip_classes``: class
    names, each mirror-symmetric across its box's x axis; inference only)."""

    classes: tuple[str, ...] = ("object",)
    crop_size: int = 128
    context: float = 1.5
    jitter_shift: float = 0.15
    jitter_scale: float = 0.25
    iterations: int = 2
    test_windows: int = 1
    test_shift: float = 0.05
    flip_classes: tuple[str, ...] = ()
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    head_channels: int = 64
    heatmap_sigma: float = 1.5
    weight_heatmap: float = 1.0
    symmetry_aware: bool = True

    def __post_init__(self) -> None:
        if not self.classes:
            raise ValueError("CropConfig.classes must name at least one class")
        if self.crop_size < 32 or self.crop_size % 32:
            raise ValueError(f"CropConfig.crop_size must be a multiple of 32, got {self.crop_size}")
        if not (math.isfinite(self.context) and self.context >= 1):
            raise ValueError(f"CropConfig.context must be >= 1, got {self.context}")
        if not 0 <= self.jitter_shift < 0.5 or not 0 <= self.jitter_scale < 1:
            raise ValueError("CropConfig: jitter_shift must be in [0, 0.5), jitter_scale in [0, 1)")
        if not (self.heatmap_sigma > 0 and self.weight_heatmap >= 0):
            raise ValueError("CropConfig: heatmap_sigma must be > 0 and weight_heatmap >= 0")
        if self.iterations < 1:
            raise ValueError(f"CropConfig.iterations must be >= 1, got {self.iterations}")
        if self.test_windows not in TEST_WINDOWS:
            raise ValueError(f"CropConfig.test_windows must be one of {TEST_WINDOWS}, got {self.test_windows}")  # fmt: skip
        if not (math.isfinite(self.test_shift) and 0 < self.test_shift < 0.5):
            raise ValueError(f"CropConfig.test_shift must be in (0, 0.5), got {self.test_shift}")
        if not all(isinstance(name, str) and name for name in self.flip_classes):
            raise ValueError(f"CropConfig.flip_classes must be class names, got {self.flip_classes}")  # fmt: skip


class CropKeypointNet(nn.Module):
    """Backbone (stride 4), a 3x3 layer, then 9 heatmap logits per class."""

    def __init__(self, config: CropConfig):
        super().__init__()
        self.config = config
        self.backbone = Backbone(config.backbone)
        self.trunk = conv_bn_relu(config.backbone.pyramid_channels, config.head_channels)
        self.heatmaps = nn.Conv2d(config.head_channels, N_POINTS * len(config.classes), 1)

    def forward(self, crops: torch.Tensor, classes: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S), (B,) -> (B, 9, 2) points in crop pixels."""
        return soft_argmax(self.heatmap_logits(crops, classes), STRIDE)

    def heatmap_logits(self, crops: torch.Tensor, classes: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S), (B,) -> (B, 9, S/4, S/4): the logits of each point's map for the
        object's class."""
        logits = self.heatmaps(self.trunk(self.backbone(crops)))
        b, _, rows, cols = logits.shape
        logits = logits.view(b, len(self.config.classes), N_POINTS, rows, cols)
        return logits[torch.arange(b, device=crops.device), classes.to(crops.device)]


def soft_argmax(logits: torch.Tensor, stride: int) -> torch.Tensor:
    """(B, K, H, W) logits -> (B, K, 2) expected (x, y) in input pixels under the softmax
    over each map, a cell's centre being input pixel (col + 0.5) * stride - 0.5."""
    b, k, rows, cols = logits.shape
    weights = F.softmax(logits.flatten(2).float(), dim=-1).view(b, k, rows, cols)
    xs = (torch.arange(cols, dtype=weights.dtype, device=logits.device) + 0.5) * stride - 0.5
    ys = (torch.arange(rows, dtype=weights.dtype, device=logits.device) + 0.5) * stride - 0.5
    x = (weights.sum(dim=2) * xs).sum(dim=-1)
    y = (weights.sum(dim=3) * ys).sum(dim=-1)
    return torch.stack([x, y], dim=-1)


@dataclass(frozen=True)
class CropWindow:
    """A square window of the frame: its integer top-left corner (x0, y0) and side (pixels),
    brought to ``size`` crop pixels."""

    x0: int
    y0: int
    side: int
    size: int

    @property
    def matrix(self) -> np.ndarray:
        """(2, 3) frame pixel centres -> crop pixel centres (cv2.resize's mapping)."""
        a = self.size / self.side
        return np.array([[a, 0, (0.5 - self.x0) * a - 0.5], [0, a, (0.5 - self.y0) * a - 0.5]])

    def to_crop(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) frame pixels -> crop pixels."""
        m = self.matrix
        return points @ m[:, :2].T + m[:, 2]

    def to_frame(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) crop pixels -> frame pixels."""
        a = self.side / self.size
        return (points + 0.5) * a - 0.5 + np.array([self.x0, self.y0])


def crop_window(
    points: np.ndarray, config: CropConfig, shift=(0.0, 0.0), scale: float = 1.0
) -> CropWindow:
    """The window around (9, 2) frame points: centred on their 2D extent (moved by
    ``shift`` times its larger side), its side ``context * scale`` times that side (at
    least 8 pixels), rounded to whole pixels."""
    points = np.asarray(points, np.float64)
    if points.shape != (N_POINTS, 2) or not np.isfinite(points).all():
        raise ValueError(f"points must be a finite (9, 2) array, got shape {points.shape}")
    lo, hi = points.min(axis=0), points.max(axis=0)
    extent = float(max(hi - lo))
    centre = (lo + hi) / 2 + np.asarray(shift, np.float64) * extent
    side = max(8, int(round(config.context * scale * extent)))
    # Corner coordinates: the window covers [x0 - 0.5, x0 + side - 0.5) in pixel centres.
    x0, y0 = (int(round(c + 0.5 - side / 2)) for c in centre)
    return CropWindow(x0, y0, side, config.crop_size)


def averaged_window_offsets(config: CropConfig) -> np.ndarray:
    """(test_windows, 2) shifts of the last pass's windows, fractions of the extent: the
    centred window first, then +-``test_shift`` along x and y (5), then the diagonals (9)."""
    d = config.test_shift
    offsets = [(0, 0), (d, 0), (-d, 0), (0, d), (0, -d), (d, d), (-d, d), (d, -d), (-d, -d)]
    return np.array(offsets[: config.test_windows], np.float64)


def align_to(reference: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(9, 2) points in the order of the box's quarter turns closest to the (9, 2)
    reference: two windows' predictions of one object may name a symmetric box's corners
    from different turns, and averaging them unaligned would pull corners to the middle.
    The quarter turns hold every symmetry's orders; for an asymmetric box the network keeps
    one order, whose distance is the noise's, far below a turn's."""
    candidates = points[QUARTER_TURNS]  # (4, 9, 2)
    distance = np.linalg.norm(candidates - reference[None], axis=-1).mean(axis=-1)
    return candidates[int(np.argmin(distance))]


def mirror_crop_points(points: np.ndarray, size: int) -> np.ndarray:
    """(..., 9, 2) points found in a crop of side ``size`` mirrored left to right -> the
    same box's points in the unmirrored crop: x back to ``size - 1 - x``, and each point
    renamed to the one that the reflection across the box's x axis swaps it with."""
    back = np.array(points, np.float64)
    back[..., 0] = size - 1 - back[..., 0]
    return back[..., X_REFLECTION, :]


def cut_crop(image: np.ndarray, window: CropWindow) -> np.ndarray:
    """(H, W, 3) uint8 frame -> (S, S, 3) uint8 crop of ``window`` (zero outside the
    frame), area-resized."""
    h, w = image.shape[:2]
    x0, y0, side = window.x0, window.y0, window.side
    canvas = np.zeros((side, side, 3), np.uint8)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + side, w), min(y0 + side, h)
    if sx1 > sx0 and sy1 > sy0:
        canvas[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = image[sy0:sy1, sx0:sx1]
    size = (window.size, window.size)
    interpolation = cv2.INTER_AREA if side > window.size else cv2.INTER_LINEAR
    return cv2.resize(canvas, size, interpolation=interpolation)


def crop_batch(crops: list[np.ndarray]) -> torch.Tensor:
    """S x S x 3 uint8 crops -> (B, 3, S, S) float32 in [0, 1]."""
    return torch.from_numpy(np.stack(crops)).permute(0, 3, 1, 2).float().div_(255.0)


def crop_point_loss(
    logits: torch.Tensor, target: torch.Tensor, symmetry: list[str], config: CropConfig
) -> dict[str, torch.Tensor]:
    """The crop network's loss on (B, 9, H, W) heatmap logits and (B, 9, 2) target crop
    pixels, in the equivalent corner order whose points lie closest (the labelled order
    only without ``symmetry_aware``): "points", the mean L1 distance (crop pixels) of the
    soft-argmax points; "heatmap", the cross-entropy of each map's softmax against a
    Gaussian of ``heatmap_sigma`` cells at the target (dense supervision, which the
    integral regression alone learns slowly from: its gradient at a flat map is weak);
    "total", their sum with the heatmap weighted ``weight_heatmap``."""
    predicted = soft_argmax(logits, STRIDE)
    ordered, distances = [], []
    for i, name in enumerate(symmetry):
        orders = symmetric_orders(name if config.symmetry_aware else "none")
        candidates = target[i][orders.to(target.device)]  # (O, 9, 2)
        l1 = (predicted[i][None] - candidates).abs().sum(-1).mean(-1)
        best = int(torch.argmin(l1.detach()))
        ordered.append(candidates[best])
        distances.append(l1[best])
    points = torch.stack(distances).mean()
    heatmap = heatmap_cross_entropy(logits, torch.stack(ordered), config.heatmap_sigma)
    return {"total": points + config.weight_heatmap * heatmap, "points": points, "heatmap": heatmap}


def heatmap_cross_entropy(logits: torch.Tensor, target: torch.Tensor, sigma: float) -> torch.Tensor:  # fmt: skip
    """Mean over (B, 9) maps of the cross-entropy of softmax(logits) against a normalised
    Gaussian of ``sigma`` cells at the (B, 9, 2) target crop pixels."""
    b, k, rows, cols = logits.shape
    cells = (target.detach() + 0.5) / STRIDE - 0.5  # cell-centre coordinates
    xs = torch.arange(cols, dtype=logits.dtype, device=logits.device)
    ys = torch.arange(rows, dtype=logits.dtype, device=logits.device)
    gx = torch.exp(-((xs - cells[..., :1]) ** 2) / (2 * sigma**2))  # (B, 9, W)
    gy = torch.exp(-((ys - cells[..., 1:]) ** 2) / (2 * sigma**2))  # (B, 9, H)
    gauss = (gy[..., :, None] * gx[..., None, :]).flatten(2)
    gauss = gauss / gauss.sum(-1, keepdim=True).clamp(min=1e-12)
    log_p = F.log_softmax(logits.flatten(2).float(), dim=-1)
    return -(gauss * log_p).sum(-1).mean()
