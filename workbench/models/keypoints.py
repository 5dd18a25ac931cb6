"""The localisation thesis' single-shot 9-keypoint network (chapter 3, after Tekin et al.'s
singleshotpose): an S x S grid over the image, each cell predicting the 9 control points
of an object (8 box corners and the centre, the workbench's order) as offsets from the
cell's top-left corner in cell units (the centre squashed into its cell), a confidence and
class scores.

Shapes: ``KeypointNet(x)`` takes (B, 3, H, W) in [0, 1] (H, W multiples of 32) and returns
``points`` (B, S_h, S_w, 9, 2) offsets, ``confidence`` (B, S_h, S_w) logits and ``classes``
(B, S_h, S_w, C) logits at stride 32 (13 x 13 at 416 x 416, as the thesis).

The confidence target is Eq. 3.2 as singleshotpose computes it, c(D) = (exp(a (1 - D / d))
- 1) / (exp(a) - 1) for D < d and 0 beyond, averaged over the 9 points (the printed Eq. 3.2
lacks the normalisation and so jumps from 1 to 0 at d); a = 2, d = 80 px. The loss is
Eq. 3.3: point MSE and class cross-entropy over the cells holding an object (weights 1),
confidence MSE weighted 5 there and 0.1 elsewhere. At test time each class's best cell and
the confidence-weighted mean of its 3 x 3 neighbourhood's points (section 3.4). Written by
hand: no library ships this head (singleshotpose is research code on an old torch).

Symmetric objects (the thesis' future work): ``symmetric_orders`` lists the corner orders
that describe the same box under 2-fold or 4-fold symmetry about its z axis, and the point
loss takes the minimum over them, so the network is not asked to tell apart what looks the
same. A continuously symmetric object's box is treated as 4-fold (its corners are where
the 90-degree turns put them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from workbench.boxes import symmetric_orders as box_symmetric_orders
from workbench.models.backbone import Backbone, BackboneConfig, conv_bn_relu

STRIDE = 32
N_POINTS = 9
CENTRE = 8  # index of the centre among the 9 control points
HEADS = ("centernet", "singleshot")


@dataclass(frozen=True)
class KeypointConfig:
    """The keypoint network and its loss. ``head``: "centernet" (stride 4, the default;
    ``models.keypoint_heatmaps``) or "singleshot" (the thesis' stride-32 grid, this
    module). The grid's: the confidence function's sharpness ``alpha`` and cut-off ``d_th``
    (pixels) and the loss weights of Eq. 3.3. CenterNet's: the Gaussian radius'
    ``min_overlap``, whether the points are regressed at every cell under the centre's
    Gaussian (``regression_area``, TTFNet's) or at the centre cell only, the corner
    heatmaps' loss weight, and whether decoding refines the regressed corners with the
    corner heatmaps' peaks (``refine``, peaks of at least ``corner_score``). Both: the
    point loss' weight and whether it is symmetry-aware."""

    classes: tuple[str, ...] = ("object",)
    head: str = "centernet"
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    head_channels: int = 64
    min_overlap: float = 0.7
    regression_area: bool = True
    weight_corner_heatmap: float = 1.0
    refine: bool = False  # measured: it lowers the validation room's 9-point accuracy
    corner_score: float = 0.1
    alpha: float = 2.0
    d_th: float = 80.0
    weight_points: float = 1.0
    weight_classes: float = 1.0
    weight_confidence_object: float = 5.0
    weight_confidence_empty: float = 0.1
    symmetry_aware: bool = True

    def __post_init__(self) -> None:
        if not self.classes:
            raise ValueError("KeypointConfig.classes must name at least one class")
        if self.head not in HEADS:
            raise ValueError(f"KeypointConfig.head must be one of {HEADS}, got {self.head!r}")
        if not 0 < self.min_overlap < 1 or not 0 <= self.corner_score < 1:
            raise ValueError(
                "KeypointConfig: min_overlap must be in (0, 1), corner_score in [0, 1)"
            )
        if not self.alpha > 0 or not self.d_th > 0:
            raise ValueError(
                f"KeypointConfig: alpha and d_th must be > 0, got {self.alpha}, {self.d_th}"
            )

    @property
    def n_classes(self) -> int:
        return len(self.classes)


class KeypointNet(nn.Module):
    """The backbone's stride-4 features brought to stride 32 by three strided 3x3 layers,
    then a 1x1 output of 9 x 2 + 1 + C channels per cell."""

    def __init__(self, config: KeypointConfig):
        super().__init__()
        self.config = config
        self.backbone = Backbone(config.backbone)
        c, h = config.backbone.pyramid_channels, config.head_channels
        self.down = nn.Sequential(
            conv_bn_relu(c, h, 2), conv_bn_relu(h, h, 2), conv_bn_relu(h, h, 2)
        )
        self.out = nn.Conv2d(h, N_POINTS * 2 + 1 + config.n_classes, 1)

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, 3, H, W) -> {"points": (B, Sh, Sw, 9, 2), "confidence": (B, Sh, Sw),
        "classes": (B, Sh, Sw, C)}; the centre offset is squashed into (0, 1)."""
        y = self.out(self.down(self.backbone(images)))
        y = y.permute(0, 2, 3, 1)  # (B, Sh, Sw, D)
        b, sh, sw, _ = y.shape
        points = y[..., : N_POINTS * 2].reshape(b, sh, sw, N_POINTS, 2)
        centre = torch.sigmoid(points[..., CENTRE : CENTRE + 1, :])
        points = torch.cat([points[..., :CENTRE, :], centre, points[..., CENTRE + 1 :, :]], dim=-2)
        return {
            "points": points,
            "confidence": y[..., N_POINTS * 2],
            "classes": y[..., N_POINTS * 2 + 1 :],
        }


def confidence_function(
    distance: torch.Tensor, alpha: float = 2.0, d_th: float = 80.0
) -> torch.Tensor:
    """Eq. 3.2 per point, normalised to 1 at distance 0 and 0 at ``d_th`` (pixels)."""
    value = (torch.exp(alpha * (1.0 - distance / d_th)) - 1.0) / (math.exp(alpha) - 1.0)
    return torch.where(distance < d_th, value, torch.zeros_like(value))


def keypoint_confidence(
    predicted: torch.Tensor, truth: torch.Tensor, alpha: float = 2.0, d_th: float = 80.0
) -> torch.Tensor:
    """(..., 9, 2) predicted and true points in pixels -> (...) the mean confidence."""
    distance = torch.linalg.vector_norm(predicted - truth, dim=-1)
    return confidence_function(distance, alpha, d_th).mean(dim=-1)


def symmetric_orders(symmetry: str) -> torch.Tensor:
    """``boxes.symmetric_orders`` as a (P, 9) int64 tensor (the loss' minimum over orders)."""
    return torch.from_numpy(box_symmetric_orders(symmetry))


def cell_of(points_px: torch.Tensor, grid: tuple[int, int], stride: int = STRIDE) -> torch.Tensor:
    """(N, 9, 2) pixel points -> (N, 2) (row, column) of the cell holding each centre,
    clamped to the grid (a centre just outside the image belongs to the border cell)."""
    # Cells span [k * stride - 0.5, (k + 1) * stride - 0.5) in pixel-centre coordinates.
    centre = (points_px[:, CENTRE] + 0.5) / stride
    column = centre[:, 0].floor().clamp(0, grid[1] - 1)
    row = centre[:, 1].floor().clamp(0, grid[0] - 1)
    return torch.stack([row, column], dim=1).long()


def to_pixels(offsets: torch.Tensor, stride: int = STRIDE) -> torch.Tensor:
    """(..., Sh, Sw, 9, 2) cell offsets -> pixels: (column + dx) * stride - 0.5, likewise y."""
    sh, sw = offsets.shape[-4], offsets.shape[-3]
    rows = torch.arange(sh, dtype=offsets.dtype, device=offsets.device)
    columns = torch.arange(sw, dtype=offsets.dtype, device=offsets.device)
    origin = torch.stack(torch.meshgrid(columns, rows, indexing="xy"), dim=-1)  # (Sh, Sw, 2)
    return (offsets + origin[:, :, None, :]) * stride - 0.5


def keypoint_loss(
    outputs: dict, targets: list[dict], config: KeypointConfig, stride: int = STRIDE
) -> dict:
    """Eq. 3.3 over a batch. ``targets[b]``: "points" (N, 9, 2) pixels, "classes" (N,) class
    indices, optional "symmetry" (N,) strings. Returns the terms and their weighted sum
    ("total"); each object is assigned to the cell of its centre (one object per cell: the
    later one wins)."""
    points, confidence, logits = outputs["points"], outputs["confidence"], outputs["classes"]
    b, sh, sw = confidence.shape
    pixels = to_pixels(points, stride)
    zero = points.sum() * 0.0
    point_terms, class_terms, conf_object = [], [], []
    empty = torch.ones_like(confidence, dtype=torch.bool)
    for i, target in enumerate(targets):
        truth = torch.as_tensor(target["points"], dtype=points.dtype, device=points.device).reshape(
            -1, N_POINTS, 2
        )
        if not len(truth):
            continue
        cells = cell_of(truth, (sh, sw), stride)
        r, c = cells[:, 0], cells[:, 1]
        empty[i, r, c] = False
        predicted_px = pixels[i, r, c]  # (N, 9, 2)
        predicted = points[i, r, c]
        origin = torch.stack([c, r], dim=1).to(points.dtype)[:, None, :]
        truth_cells = (truth + 0.5) / stride - origin
        symmetry = target.get("symmetry") or ["none"] * len(truth)
        for k in range(len(truth)):
            kind = symmetry[k] if config.symmetry_aware else "none"
            orders = symmetric_orders(kind).to(points.device)
            candidates = truth_cells[k][orders]  # (P, 9, 2)
            errors = ((predicted[k][None] - candidates) ** 2).sum(dim=(-1, -2))
            best = int(torch.argmin(errors))
            point_terms.append(errors[best] / (N_POINTS * 2))
            with torch.no_grad():  # the confidence target follows the current prediction
                wanted = keypoint_confidence(
                    predicted_px[k], truth[k][orders[best]], config.alpha, config.d_th
                )
            conf_object.append((torch.sigmoid(confidence[i, r[k], c[k]]) - wanted) ** 2)
        labels = torch.as_tensor(target["classes"], dtype=torch.long, device=points.device)
        class_terms.append(F.cross_entropy(logits[i, r, c], labels, reduction="sum"))
    n_objects = max(len(point_terms), 1)
    loss_points = torch.stack(point_terms).sum() / n_objects if point_terms else zero
    loss_classes = torch.stack(class_terms).sum() / n_objects if class_terms else zero
    loss_object = torch.stack(conf_object).sum() / n_objects if conf_object else zero
    loss_empty = (torch.sigmoid(confidence[empty]) ** 2).sum() / n_objects
    loss_confidence = (
        config.weight_confidence_object * loss_object + config.weight_confidence_empty * loss_empty
    )
    total = (
        config.weight_points * loss_points + config.weight_classes * loss_classes + loss_confidence
    )
    return {
        "total": total,
        "points": loss_points,
        "classes": loss_classes,
        "confidence": loss_confidence,
    }


def decode_keypoints(
    outputs: dict, stride: int = STRIDE, min_confidence: float = 0.0
) -> list[list[dict]]:
    """Per image, per class: the cell whose confidence times class probability is highest,
    and the confidence-weighted mean of the pixel points of its 3 x 3 neighbourhood (the
    thesis' test-time rule); classes below ``min_confidence`` are left out. Each entry:
    class (index), score, cell (row, column), points (9, 2) pixels."""
    pixels = to_pixels(outputs["points"], stride)
    confidence = torch.sigmoid(outputs["confidence"])
    probabilities = torch.softmax(outputs["classes"], dim=-1)
    out = []
    for i in range(confidence.shape[0]):
        found = []
        for k in range(probabilities.shape[-1]):
            score = confidence[i] * probabilities[i, ..., k]
            best = int(torch.argmax(score))
            row, column = divmod(best, score.shape[1])
            if float(score[row, column]) < min_confidence:
                continue
            r0, r1 = max(row - 1, 0), min(row + 2, score.shape[0])
            c0, c1 = max(column - 1, 0), min(column + 2, score.shape[1])
            weights = confidence[i, r0:r1, c0:c1].reshape(-1)
            window = pixels[i, r0:r1, c0:c1].reshape(-1, N_POINTS, 2)
            mean = (weights[:, None, None] * window).sum(0) / weights.sum().clamp_min(1e-12)
            found.append(
                {
                    "class": k,
                    "score": float(score[row, column]),
                    "cell": (row, column),
                    "points": mean,
                }
            )
        out.append(found)
    return out


def decode_keypoint_peaks(
    outputs: dict, stride: int = STRIDE, min_score: float = 0.1, max_per_class: int = 8
) -> list[list[dict]]:
    """Several objects per class (a room holds four chairs): every cell whose confidence
    times class probability is at least ``min_score`` and the highest of its 3 x 3
    neighbourhood (as CenterNet's peaks), at most ``max_per_class`` per class, each with the
    3 x 3 confidence-weighted points of ``decode_keypoints``. Entries as there, by score."""
    pixels = to_pixels(outputs["points"], stride)
    confidence = torch.sigmoid(outputs["confidence"])
    scores = confidence[..., None] * torch.softmax(outputs["classes"], dim=-1)  # (B, Sh, Sw, C)
    b, sh, sw, n_classes = scores.shape
    grid = scores.permute(0, 3, 1, 2)
    peaks = (grid == F.max_pool2d(grid, 3, 1, 1)) & (grid >= min_score)
    # The 3 x 3 weighted mean of every cell at once: sums of w * p and of w over windows.
    weights = confidence[:, None]  # (B, 1, Sh, Sw)
    flat = pixels.reshape(b, sh, sw, N_POINTS * 2).permute(0, 3, 1, 2)
    summed = F.avg_pool2d(weights * flat, 3, 1, 1, count_include_pad=False)
    total = F.avg_pool2d(weights, 3, 1, 1, count_include_pad=False).clamp_min(1e-12)
    means = (summed / total).permute(0, 2, 3, 1).reshape(b, sh, sw, N_POINTS, 2)
    out = []
    for i in range(b):
        found = []
        for k in range(n_classes):
            rows, columns = torch.nonzero(peaks[i, k], as_tuple=True)
            values = grid[i, k, rows, columns]
            order = torch.argsort(values, descending=True, stable=True)[:max_per_class]
            for j in order.tolist():
                r, c = int(rows[j]), int(columns[j])
                found.append(
                    {
                        "class": k,
                        "score": float(values[j]),
                        "cell": (r, c),
                        "points": means[i, r, c],
                    }
                )
        out.append(sorted(found, key=lambda d: -d["score"]))
    return out
