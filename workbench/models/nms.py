"""Greedy non-maximum suppression in torch, per class, with the rules of
``workbench.boxes.nms_2d``: boxes are visited in decreasing score order (ties keep input
order); one is dropped when its IoU with a kept box of the same class exceeds the threshold.

Written by hand because torchvision.ops.batched_nms cannot be imported beside this machine's
CPU torch. The IoU matrix is masked by class rather than offsetting boxes per class (the
offset trick changes the rounding of IoU and so can disagree with nms_2d at the threshold).
"""

from __future__ import annotations

import torch


def box_iou(boxes_a: torch.Tensor, boxes_b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU, (N, 4) x (M, 4) x1, y1, x2, y2 -> (N, M); zero-area boxes have IoU 0."""
    area_a = (boxes_a[:, 2] - boxes_a[:, 0]) * (boxes_a[:, 3] - boxes_a[:, 1])
    area_b = (boxes_b[:, 2] - boxes_b[:, 0]) * (boxes_b[:, 3] - boxes_b[:, 1])
    lo = torch.maximum(boxes_a[:, None, :2], boxes_b[None, :, :2])
    hi = torch.minimum(boxes_a[:, None, 2:], boxes_b[None, :, 2:])
    wh = (hi - lo).clamp(min=0)
    inter = wh[..., 0] * wh[..., 1]
    union = area_a[:, None] + area_b[None, :] - inter
    iou = torch.where(union > 0, inter / torch.where(union > 0, union, 1.0), 0.0)
    return iou.clamp(0.0, 1.0)


def batched_nms(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    classes: torch.Tensor | None = None,
    iou_threshold: float = 0.5,
) -> torch.Tensor:
    """Indices of the boxes kept, in decreasing score order.

    Args:
        boxes: (N, 4) x1, y1, x2, y2.
        scores: (N,).
        classes: (N,) integer classes; boxes of different classes never suppress each other.
            None: one class.
    Returns:
        (K,) long indices into ``boxes``.
    """
    if boxes.ndim != 2 or boxes.shape[-1] != 4:
        raise ValueError(f"boxes must be (N, 4), got {tuple(boxes.shape)}")
    if scores.shape != boxes.shape[:1]:
        raise ValueError(f"scores must be ({len(boxes)},), got {tuple(scores.shape)}")
    if not 0.0 <= iou_threshold <= 1.0:
        raise ValueError(f"iou_threshold must be in [0, 1], got {iou_threshold}")
    n = len(boxes)
    if n == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    order = torch.sort(scores, descending=True, stable=True).indices
    suppress = box_iou(boxes[order], boxes[order]) > iou_threshold
    if classes is not None:
        if classes.shape != boxes.shape[:1]:
            raise ValueError(f"classes must be ({n},), got {tuple(classes.shape)}")
        ordered = classes[order]
        suppress &= ordered[:, None] == ordered[None, :]
    suppress = suppress.triu(diagonal=1).cpu()
    if not suppress.any():  # nothing overlaps enough: the common case after peak decoding
        return order
    keep = torch.ones(n, dtype=torch.bool)
    for i in range(n):
        if keep[i]:
            later = suppress[i, i + 1 :]
            keep[i + 1 :] &= ~later
    return order[keep.to(order.device)]
