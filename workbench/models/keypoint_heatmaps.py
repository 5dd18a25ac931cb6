"""The 9-keypoint network at stride 4, in CenterNet's keypoint design (Zhou et al.,
"Objects as Points", 2019, section 4 "human pose"): a heatmap of object centres per class,
the 8 box corners regressed as vectors from the centre's cell, and class-agnostic corner
heatmaps whose peaks can refine the regressed corners to a pixel (``refine``; trained
always, off at decoding by default since on the validation room it moved corners to the
wrong peaks more often than to the right ones).

Why this beside the thesis' grid (``models.keypoints``, the ``singleshot`` head): the grid
regresses every point from a 32-pixel cell, and one object per cell; at stride 4 the
centre is found to a quarter of a cell by its peak and sub-cell offset, and every cell
near an object's centre learns its points (the area regression below).

The object's centre is its 3D box centre's projection (control point 8, as the thesis), so
every labelled object has one, and an object whose centre lies just outside the image is
assigned to the border cell. Corners are split into two heatmaps, bottom (0-3) and top
(4-7): a rotation about the box's z axis (the symmetries of ``boxes.symmetric_orders``)
permutes corners within each group, so the heatmap targets need no symmetry handling, and
the regression's loss takes the minimum over the equivalent corner orders, as the grid's.

Shapes: ``KeypointHeatmapNet(x)`` takes (B, 3, H, W) in [0, 1] (H, W multiples of 32) and
returns at stride 4: "heatmap" (B, C, H/4, W/4) centre logits, "offset" (B, 2, ...) the
centre minus the cell, "corners" (B, 16, ...) the 8 corners minus the cell, in cells,
"corner_heatmap" (B, 2, ...) logits, "corner_offset" (B, 2, ...) the corners' sub-cell
offsets. Targets per image: "points" (N, 9, 2) network pixels, "classes" (N,), optional
"symmetry" (N,) names.

Losses are CenterNet's: the penalty-reduced focal loss on both heatmaps (Gaussians with
CenterNet's radius from the points' 2D extent), L1 on offsets and corner vectors at the
centre cell, or (``regression_area``, the default) TTFNet's Gaussian-weighted L1 over
every cell under the centre's Gaussian, which gives a few images many more regression
samples. Written by hand: no importable library ships this head for torch 2.13 on CPU.
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F
from torch import nn

from workbench.boxes import symmetric_orders as box_symmetric_orders
from workbench.models.backbone import Backbone
from workbench.models.centernet import (
    focal_loss,
    gaussian_radius,
    heatmap_layer,
    peak_scores,
    shared_trunk,
)

STRIDE = 4
N_POINTS = 9
CENTRE = 8
GROUPS = torch.tensor([0, 0, 0, 0, 1, 1, 1, 1])  # corner -> heatmap: bottom 0, top 1


class KeypointHeatmapNet(nn.Module):
    """Backbone with feature pyramid (stride 4), a shared 3x3 layer, then 1x1 outputs."""

    def __init__(self, config):
        super().__init__()
        self.config = config
        self.backbone = Backbone(config.backbone)
        h = config.head_channels
        self.trunk = shared_trunk(config.backbone.pyramid_channels, h)
        self.heatmap = heatmap_layer(h, config.n_classes)
        self.offset = nn.Conv2d(h, 2, 1)
        self.corners = nn.Conv2d(h, 16, 1)
        self.corner_heatmap = heatmap_layer(h, 2)
        self.corner_offset = nn.Conv2d(h, 2, 1)

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, 3, H, W) -> the five stride-4 outputs of the module docstring."""
        features = self.trunk(self.backbone(images.contiguous(memory_format=torch.channels_last)))
        return {
            "heatmap": self.heatmap(features),
            "offset": self.offset(features),
            "corners": self.corners(features),
            "corner_heatmap": self.corner_heatmap(features),
            "corner_offset": self.corner_offset(features),
        }


def _gaussians(centres: torch.Tensor, radius: torch.Tensor, grid: tuple[int, int]):
    """(K, 2) integer cells (column, row) and (K,) radii -> (K, rows, cols) Gaussians that
    peak at 1 and are cut at the radius (CenterNet's)."""
    rows, cols = grid
    ys = torch.arange(rows, dtype=torch.float32)[None, :, None]
    xs = torch.arange(cols, dtype=torch.float32)[None, None, :]
    x, y = centres[:, 0, None, None].float(), centres[:, 1, None, None].float()
    sigma = ((2 * radius + 1) / 6)[:, None, None]
    gauss = torch.exp(-((xs - x) ** 2 + (ys - y) ** 2) / (2 * sigma**2))
    r = radius[:, None, None]
    return torch.where(((xs - x).abs() <= r) & ((ys - y).abs() <= r), gauss, 0.0)


def build_keypoint_targets(
    points: torch.Tensor, classes: torch.Tensor, n_classes: int, grid: tuple[int, int],
    min_overlap: float = 0.7, stride: int = STRIDE, area: bool = True,
) -> dict[str, torch.Tensor]:  # fmt: skip
    """Targets of one image from (N, 9, 2) network-pixel points and (N,) classes.

    Returns heatmap (C, rows, cols) and corner_heatmap (2, rows, cols) Gaussians; the
    regression samples: index (M,) flat cells, object (M,) which object, weight (M,),
    offset (M, 2) the object's centre and corners (M, 8, 2) its corners minus the cell, in
    cells. Without ``area`` the samples are the objects' centre cells (CenterNet; clamped to
    the grid), weight 1; with it every cell under an object's centre Gaussian, weighted by
    the Gaussian and normalised to 1 per object, a cell under several belonging to the one
    whose Gaussian is highest there (TTFNet's area regression: many more samples per object
    for the same images). Then corner_index (K,), corner_group (K,), corner_offset (K, 2)
    for the corners inside the grid."""
    rows, cols = grid
    heatmap = torch.zeros(n_classes, rows, cols)
    corner_heatmap = torch.zeros(2, rows, cols)
    points = torch.as_tensor(points, dtype=torch.float64).reshape(-1, N_POINTS, 2)
    cells_of_points = (points + 0.5) / stride  # corner coordinates, in cells
    if not len(points):
        zero2, zero = torch.zeros(0, 2), torch.zeros(0, dtype=torch.long)
        return {"heatmap": heatmap, "corner_heatmap": corner_heatmap, "index": zero,
                "object": zero, "weight": torch.zeros(0), "offset": zero2,
                "corners": torch.zeros(0, 8, 2), "corner_index": zero, "corner_group": zero,
                "corner_offset": zero2}  # fmt: skip
    centre = cells_of_points[:, CENTRE]
    cell = torch.stack(
        [centre[:, 0].floor().clamp(0, cols - 1), centre[:, 1].floor().clamp(0, rows - 1)], 1
    )
    extent = cells_of_points.amax(1) - cells_of_points.amin(1)  # (N, 2) width, height
    radius = gaussian_radius(extent[:, 1], extent[:, 0], min_overlap).floor().clamp(min=0)
    gauss = _gaussians(cell.long(), radius.float(), grid)
    classes = torch.as_tensor(classes, dtype=torch.long)
    for k in range(len(points)):
        heatmap[classes[k]] = torch.maximum(heatmap[classes[k]], gauss[k])
    if area:
        strongest, owner = gauss.max(0)  # (rows, cols)
        r, c = torch.nonzero(strongest > 0, as_tuple=True)
        obj = owner[r, c]
        weight = strongest[r, c]
        totals = torch.zeros(len(points)).index_add_(0, obj, weight)
        weight = weight / totals[obj]
        sample_cell = torch.stack([c, r], 1).to(torch.float64)
    else:
        obj = torch.arange(len(points))
        weight = torch.ones(len(points))
        sample_cell = cell
    corners = cells_of_points[:, :CENTRE]  # (N, 8, 2)
    corner_cell = corners.floor()
    inside = (corner_cell[..., 0] >= 0) & (corner_cell[..., 0] < cols)
    inside &= (corner_cell[..., 1] >= 0) & (corner_cell[..., 1] < rows)
    corner_obj, corner = torch.nonzero(inside, as_tuple=True)
    groups = GROUPS[corner]
    if len(corner_obj):
        placed_cells = corner_cell[corner_obj, corner].long()
        corner_gauss = _gaussians(placed_cells, radius[corner_obj].float(), grid)
        for g in (0, 1):
            chosen = groups == g
            if chosen.any():
                corner_heatmap[g] = torch.maximum(corner_heatmap[g], corner_gauss[chosen].amax(0))
    placed = corner_cell[corner_obj, corner]
    return {
        "heatmap": heatmap,
        "corner_heatmap": corner_heatmap,
        "index": (sample_cell[:, 1] * cols + sample_cell[:, 0]).long(),
        "object": obj,
        "weight": weight.float(),
        "offset": (centre[obj] - sample_cell).float(),
        "corners": (corners[obj] - sample_cell[:, None]).float(),
        "corner_index": (placed[:, 1] * cols + placed[:, 0]).long(),
        "corner_group": groups,
        "corner_offset": (corners[corner_obj, corner] - placed).float(),
    }


def _at(output: torch.Tensor, image: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(B, D, rows, cols) output at (M,) images and flat cells -> (M, D)."""
    return output.flatten(2)[image, :, index]


@functools.cache
def _symmetry_orders() -> tuple[dict[str, int], torch.Tensor]:
    """Symmetry name -> row, and (S, 4, 8) the corner orders of each (padded with the
    identity: padding leaves a minimum unchanged)."""
    names = ("none", "2-fold", "4-fold", "continuous")
    table = torch.zeros(len(names), 4, 8, dtype=torch.long)
    for k, name in enumerate(names):
        orders = torch.from_numpy(box_symmetric_orders(name)[:, :CENTRE])
        table[k] = torch.cat([orders, orders[:1].expand(4 - len(orders), 8)])
    return {name: k for k, name in enumerate(names)}, table


def keypoint_heatmap_loss(outputs: dict, targets: list[dict], config) -> dict:
    """CenterNet's losses over a batch; ``targets[b]`` as the module docstring. Returns the
    terms and their sum "total", with "points" the corner vectors' weighted L1 in cells per
    object (the minimum over each object's equivalent corner orders when
    ``config.symmetry_aware``)."""
    heat = outputs["heatmap"]
    device = heat.device
    _, _, rows, cols = heat.shape
    row_of, order_table = _symmetry_orders()
    built, kinds = [], []
    for target in targets:
        t = build_keypoint_targets(
            target["points"], target["classes"], config.n_classes, (rows, cols),
            config.min_overlap, STRIDE, config.regression_area,
        )  # fmt: skip
        names = target.get("symmetry") or ["none"] * len(target["points"])
        per_object = torch.tensor(
            [row_of[name] if config.symmetry_aware else 0 for name in names], dtype=torch.long
        )
        kinds.append(per_object[t["object"]] if len(per_object) else t["object"])
        built.append(t)
    centre_loss = focal_loss(heat, torch.stack([t["heatmap"] for t in built]).to(device))
    corner_heat_loss = focal_loss(
        outputs["corner_heatmap"], torch.stack([t["corner_heatmap"] for t in built]).to(device)
    )
    image = torch.cat([torch.full((len(t["index"]),), b) for b, t in enumerate(built)]).to(device)
    index = torch.cat([t["index"] for t in built]).to(device)
    weight = torch.cat([t["weight"] for t in built]).to(device)
    n = max(sum(len(target["points"]) for target in targets), 1)
    zero = heat.sum() * 0.0
    if len(index):
        offset_error = (_at(outputs["offset"], image, index) - torch.cat(
            [t["offset"] for t in built]).to(device)).abs().sum(1)  # fmt: skip
        offset = (weight * offset_error).sum() / n
        predicted = _at(outputs["corners"], image, index).reshape(-1, 1, 8, 2)
        truth = torch.cat([t["corners"] for t in built]).to(device)  # (M, 8, 2)
        orders = order_table.to(device)[torch.cat(kinds).to(device)]  # (M, 4, 8)
        candidates = torch.gather(
            truth[:, None].expand(-1, 4, -1, -1), 2, orders[..., None].expand(-1, -1, -1, 2)
        )  # (M, 4, 8, 2): the truth in each equivalent order
        errors = (predicted - candidates).abs().sum(dim=(-1, -2)).amin(1) / 16
        points = (weight * errors).sum() / n
    else:
        offset = points = zero
    corner_image = torch.cat(
        [torch.full((len(t["corner_index"]),), b) for b, t in enumerate(built)]
    ).to(device)
    corner_index = torch.cat([t["corner_index"] for t in built]).to(device)
    if len(corner_index):
        corner_offset = F.l1_loss(
            _at(outputs["corner_offset"], corner_image, corner_index),
            torch.cat([t["corner_offset"] for t in built]).to(device), reduction="sum",
        ) / len(corner_index)  # fmt: skip
    else:
        corner_offset = zero
    total = (
        centre_loss + offset + config.weight_points * points
        + config.weight_corner_heatmap * (corner_heat_loss + corner_offset)
    )  # fmt: skip
    return {"total": total, "points": points, "heatmap": centre_loss,
            "corner_heatmap": corner_heat_loss, "offset": offset + corner_offset}  # fmt: skip


@torch.no_grad()
def decode_keypoint_heatmaps(
    outputs: dict, min_score: float = 0.1, max_per_class: int = 8, refine: bool = False,
    corner_score: float = 0.1, stride: int = STRIDE,
) -> list[list[dict]]:  # fmt: skip
    """Per image: every centre peak of at least ``min_score`` (at most ``max_per_class`` per
    class), its 9 points in network pixels (the centre from its peak and offset, the corners
    from the regressed vectors), and with ``refine`` each corner moved to the nearest
    corner-heatmap peak of its group (score >= ``corner_score``) that is nearer to it than
    to any other of the object's regressed corners of the group and lies within the
    regressed points' 2D extent grown by a quarter of its size on every side (CenterNet
    keeps a joint's peak inside the person's box; a box's outermost corners are that
    extent's edges, so the true corner lies outside it half of the time, hence the margin;
    the nearest-corner test because a box's corners can project close together). Entries:
    class, score, cell (row, column), points (9, 2) torch, by score."""
    heat = peak_scores(outputs["heatmap"])
    b, n_classes, rows, cols = heat.shape
    corner_heat = peak_scores(outputs["corner_heatmap"]) if refine else None
    out = []
    for i in range(b):
        candidates = []
        if refine:
            spots = []
            for g in (0, 1):
                r, c = torch.nonzero(corner_heat[i, g] >= corner_score, as_tuple=True)
                idx = r * cols + c
                offset = outputs["corner_offset"][i].flatten(1)[:, idx].T
                xy = (torch.stack([c, r], 1).to(offset.dtype) + offset) * stride - 0.5
                spots.append(xy)
        for k in range(n_classes):
            scores, flat = heat[i, k].flatten().topk(min(max_per_class, rows * cols))
            for score, cell in zip(scores.tolist(), flat.tolist(), strict=True):
                if score < min_score:
                    break
                r, c = divmod(cell, cols)
                origin = torch.tensor([c, r], dtype=outputs["offset"].dtype)
                centre = origin + outputs["offset"][i, :, r, c]
                corners = origin + outputs["corners"][i, :, r, c].reshape(8, 2)
                points = torch.cat([corners, centre[None]]) * stride - 0.5
                if refine:
                    points = _snap_corners(points, spots)
                candidates.append({"class": k, "score": score, "cell": (r, c), "points": points})
        out.append(sorted(candidates, key=lambda d: -d["score"]))
    return out


def _snap_corners(points: torch.Tensor, spots: list[torch.Tensor]) -> torch.Tensor:
    """(9, 2) regressed points -> the same with each corner moved onto its group's nearest
    peak (``spots[g]`` (M_g, 2) pixels) when that peak lies inside the points' extent grown
    by a quarter of its size and is nearer to this corner than to the group's other
    regressed corners."""
    low, high = points.amin(0), points.amax(0)
    margin = (high - low) / 4
    low, high = low - margin, high + margin
    out = points.clone()
    for g, spot in enumerate(spots):
        if not len(spot):
            continue
        inside = ((spot >= low) & (spot <= high)).all(1)
        spot = spot[inside]
        if not len(spot):
            continue
        corners = points[4 * g : 4 * g + 4]  # (4, 2)
        distance = torch.cdist(corners.double(), spot.double())  # (4, M)
        owner = distance.argmin(0)  # the regressed corner each peak is nearest to
        for j in range(4):
            mine = torch.nonzero(owner == j).flatten()
            if len(mine):
                best = mine[distance[j, mine].argmin()]
                out[4 * g + j] = spot[best].to(points.dtype)
    return out
