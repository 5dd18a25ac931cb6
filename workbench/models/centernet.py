"""An anchor-free one-stage box detector in the style of CenterNet (Zhou et al., "Objects as
Points", 2019): per class a heatmap of object centres at stride 4, and at each centre the
sub-cell offset and the log width / height of the box.

Why CenterNet rather than FCOS: one output level (the feature pyramid fused at stride 4)
needs no assignment of objects to levels and no centre-ness branch, the decoding is a 3x3
max-pool peak search, and objects of the recipes (20 to 400 px) are covered by one level
with log-size regression. NMS per class after decoding removes the rare double peaks.

Coordinates. Boxes enter and leave in the workbench convention (pixel centres at integers,
x1, y1, x2, y2 the outer edges). Internally they are shifted by +0.5 to corner coordinates,
where output cell (i, j) covers [s j, s (j + 1)) x [s i, s (i + 1)) input pixels.

Shapes: images (B, 3, H, W), H and W multiples of 32; outputs heatmap logits (B, C, H/4, W/4),
offset (B, 2, H/4, W/4), log size (B, 2, H/4, W/4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from workbench.models.backbone import Backbone, BackboneConfig
from workbench.models.nms import batched_nms

STRIDE = 4


@dataclass(frozen=True)
class DetectorConfig:
    """The network: backbone widths, head width, number of classes; and its decoding."""

    n_classes: int = 1
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    head_channels: int = 64
    min_overlap: float = 0.7  # CenterNet's Gaussian radius rule
    max_detections: int = 100
    score_threshold: float = 0.05
    nms_iou: float = 0.5


PEAK_PRIOR = 0.01  # every heatmap cell's starting probability (RetinaNet / CenterNet)


def shared_trunk(pyramid_channels: int, head_channels: int) -> nn.Sequential:
    """The one 3x3 layer (and ReLU) every stride-4 head's 1x1 outputs share: the 3x3
    convolutions at stride 4 are most of a head's cost, and sharing one loses nothing
    measurable here."""
    return nn.Sequential(nn.Conv2d(pyramid_channels, head_channels, 3, 1, 1), nn.ReLU(inplace=True))


def heatmap_layer(head_channels: int, n_maps: int) -> nn.Conv2d:
    """A 1x1 heatmap output whose sigmoid starts at ``PEAK_PRIOR`` everywhere, so the focal
    loss of the many background cells does not swamp the first steps."""
    layer = nn.Conv2d(head_channels, n_maps, 1)
    nn.init.constant_(layer.bias, -math.log((1 - PEAK_PRIOR) / PEAK_PRIOR))
    return layer


def peak_scores(logits: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) heatmap logits -> sigmoid scores, kept only where they are the maximum
    of their 3 x 3 neighbourhood (0 elsewhere): CenterNet's peak search."""
    heat = torch.sigmoid(logits)
    return heat * (F.max_pool2d(heat, 3, stride=1, padding=1) == heat)


class CenterNet(nn.Module):
    """Backbone with feature pyramid, a shared 3x3 layer, then 1x1 outputs: heatmap (one
    channel per class), offset, log size. Runs in channels-last memory order (faster
    convolutions on CPU)."""

    def __init__(self, config: DetectorConfig):
        super().__init__()
        self.config = config
        self.backbone = Backbone(config.backbone)
        h = config.head_channels
        self.trunk = shared_trunk(config.backbone.pyramid_channels, h)
        self.heatmap = heatmap_layer(h, config.n_classes)
        self.offset = nn.Conv2d(h, 2, 1)
        self.size = nn.Conv2d(h, 2, 1)

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, 3, H, W) in [0, 1] -> {"heatmap": logits, "offset", "size"} at stride 4."""
        features = self.trunk(self.backbone(images.contiguous(memory_format=torch.channels_last)))
        return {
            "heatmap": self.heatmap(features),
            "offset": self.offset(features),
            "size": self.size(features),
        }


# --------------------------------------------------------------------------- box coding


def encode_boxes(boxes: torch.Tensor, stride: int = STRIDE):
    """Boxes -> (cell, offset, log size) at the output stride.

    Args:
        boxes: (N, 4) x1, y1, x2, y2 in the workbench pixel convention, positive size.
    Returns:
        cells (N, 2) long column, row of the cell holding the centre; offsets (N, 2) in
        [0, 1); log_sizes (N, 2) log(width / stride), log(height / stride).
    """
    corner = boxes + 0.5
    centre = (corner[:, :2] + corner[:, 2:]) / (2 * stride)
    cells = torch.floor(centre)
    size = (boxes[:, 2:] - boxes[:, :2]) / stride
    return cells.long(), centre - cells, torch.log(size)


def decode_boxes(
    cells: torch.Tensor, offsets: torch.Tensor, log_sizes: torch.Tensor, stride: int = STRIDE
) -> torch.Tensor:
    """Inverse of ``encode_boxes``: (N, 2), (N, 2), (N, 2) -> (N, 4) x1, y1, x2, y2."""
    centre = (cells.to(offsets.dtype) + offsets) * stride
    half = torch.exp(log_sizes) * stride / 2
    return torch.cat([centre - half, centre + half], dim=1) - 0.5


def gaussian_radius(height: torch.Tensor, width: torch.Tensor, min_overlap: float = 0.7):
    """The largest corner shift r (in cells) that keeps IoU >= min_overlap with the box, the
    smallest over CornerNet's three cases: both corners moved by (r, r) (a translation),
    both moved inward by r, both moved outward by r. Each is the small root of a quadratic.
    (The CornerNet / CenterNet reference code divides by 2 instead of 2a and takes the large
    root in the first case, a known bug that inflates the radius; this is the exact one.)"""
    h, w, o = height, width, min_overlap
    # translation: (w - r)(h - r) = o (2wh - (w - r)(h - r))
    b1, c1 = h + w, w * h * (1 - o) / (1 + o)
    r1 = (b1 - torch.sqrt(b1**2 - 4 * c1)) / 2
    # inward: (w - 2r)(h - 2r) = o wh
    b2, c2 = 2 * (h + w), (1 - o) * w * h
    r2 = (b2 - torch.sqrt(b2**2 - 16 * c2)) / 8
    # outward: wh = o (w + 2r)(h + 2r)
    b3, c3 = 2 * o * (h + w), (o - 1) * w * h
    r3 = (-b3 + torch.sqrt(b3**2 - 16 * o * c3)) / (8 * o)
    return torch.minimum(torch.minimum(r1, r2), r3)


def build_targets(
    boxes: torch.Tensor,
    classes: torch.Tensor,
    n_classes: int,
    grid: tuple[int, int],
    min_overlap: float = 0.7,
    stride: int = STRIDE,
) -> dict[str, torch.Tensor]:
    """Training targets of one image.

    Args:
        boxes: (N, 4) in input pixels; classes: (N,) long in [0, n_classes).
        grid: (rows, cols) of the output.
    Returns:
        heatmap (C, rows, cols) Gaussians peaking at 1 on each centre cell (max where they
        overlap); index (M,) flat cell index of each box kept (centre inside the grid),
        offset (M, 2), log_size (M, 2).
    """
    rows, cols = grid
    heatmap = torch.zeros(n_classes, rows, cols)
    if len(boxes) == 0:
        empty = torch.zeros(0, 2)
        return {"heatmap": heatmap, "index": torch.zeros(0, dtype=torch.long),
                "offset": empty, "log_size": empty}  # fmt: skip
    cells, offsets, log_sizes = encode_boxes(boxes, stride)
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < cols) & (cells[:, 1] >= 0) & (cells[:, 1] < rows)
    cells, offsets, log_sizes, classes = (
        cells[inside],
        offsets[inside],
        log_sizes[inside],
        classes[inside],
    )
    size = torch.exp(log_sizes)
    radius = gaussian_radius(size[:, 1], size[:, 0], min_overlap).floor().clamp(min=0)
    sigma = (2 * radius + 1) / 6
    ys = torch.arange(rows, dtype=torch.float32)[:, None]
    xs = torch.arange(cols, dtype=torch.float32)[None, :]
    for k in range(len(cells)):
        x, y, r = int(cells[k, 0]), int(cells[k, 1]), radius[k]
        gauss = torch.exp(-((xs - x) ** 2 + (ys - y) ** 2) / (2 * sigma[k] ** 2))
        # CenterNet cuts the Gaussian at the radius.
        gauss = torch.where(((xs - x).abs() <= r) & ((ys - y).abs() <= r), gauss, 0.0)
        heatmap[classes[k]] = torch.maximum(heatmap[classes[k]], gauss)
    return {
        "heatmap": heatmap,
        "index": cells[:, 1] * cols + cells[:, 0],
        "offset": offsets.float(),
        "log_size": log_sizes.float(),
    }


# --------------------------------------------------------------------------- losses


def focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, beta: float = 4.0):
    """CenterNet's penalty-reduced pixel-wise focal loss (Eq. 1 of "Objects as Points"):

        -1/N sum (1 - p)^alpha log p                      where target == 1
        -1/N sum (1 - y)^beta p^alpha log(1 - p)          elsewhere

    with p = sigmoid(logits), N the number of cells where target == 1 (at least 1).
    logits, target: the same shape. Log-probabilities come from logsigmoid (no log(0)).
    """
    p = torch.sigmoid(logits)
    log_p, log_not_p = F.logsigmoid(logits), F.logsigmoid(-logits)
    positive = target == 1
    pos = ((1 - p) ** alpha * log_p)[positive].sum()
    neg = ((1 - target) ** beta * p**alpha * log_not_p)[~positive].sum()
    return -(pos + neg) / positive.sum().clamp(min=1)


def detection_loss(outputs: dict, targets: list[dict], size_weight: float = 1.0) -> dict:
    """Focal loss on the heatmaps plus L1 on offsets and log sizes at the object centres.

    Args:
        outputs: the network's dict for a batch of B images.
        targets: B dicts of ``build_targets``.
    Returns:
        {"total", "heatmap", "offset", "size"} scalar tensors.
    """
    heat = focal_loss(
        outputs["heatmap"],
        torch.stack([t["heatmap"] for t in targets]).to(outputs["heatmap"].device),
    )
    batch, _, rows, cols = outputs["offset"].shape
    image = torch.cat(
        [torch.full((len(t["index"]),), b, dtype=torch.long) for b, t in enumerate(targets)]
    )
    index = torch.cat([t["index"] for t in targets])
    n = max(len(index), 1)
    device = outputs["offset"].device
    if len(index):
        flat_off = outputs["offset"].flatten(2)[image.to(device), :, index.to(device)]
        flat_size = outputs["size"].flatten(2)[image.to(device), :, index.to(device)]
        off = (
            F.l1_loss(
                flat_off, torch.cat([t["offset"] for t in targets]).to(device), reduction="sum"
            )
            / n
        )
        size = (
            F.l1_loss(
                flat_size, torch.cat([t["log_size"] for t in targets]).to(device), reduction="sum"
            )
            / n
        )
    else:
        off = size = outputs["offset"].sum() * 0.0
    return {"total": heat + off + size_weight * size, "heatmap": heat, "offset": off, "size": size}


# --------------------------------------------------------------------------- decoding


@torch.no_grad()
def decode_predictions(outputs: dict, config: DetectorConfig, stride: int = STRIDE) -> list[dict]:
    """Peaks of the heatmaps -> boxes per image, after score threshold and per-class NMS.

    Returns:
        B dicts of tensors: boxes (K, 4) in input pixels, scores (K,), classes (K,) long,
        sorted by decreasing score.
    """
    peaks = peak_scores(outputs["heatmap"])
    batch, n_classes, rows, cols = peaks.shape
    k = min(config.max_detections, n_classes * rows * cols)
    scores, flat = peaks.flatten(1).topk(k, dim=1)
    classes, cell = flat // (rows * cols), flat % (rows * cols)
    results = []
    for b in range(batch):
        keep = scores[b] >= config.score_threshold
        s, c, idx = scores[b][keep], classes[b][keep], cell[b][keep]
        cells = torch.stack([idx % cols, idx // cols], dim=1)
        offsets = outputs["offset"][b].flatten(1)[:, idx].T
        log_sizes = outputs["size"][b].flatten(1)[:, idx].T.clamp(max=math.log(4096 / stride))
        boxes = decode_boxes(cells, offsets, log_sizes, stride)
        kept = batched_nms(boxes, s, c, config.nms_iou)
        results.append({"boxes": boxes[kept], "scores": s[kept], "classes": c[kept]})
    return results
