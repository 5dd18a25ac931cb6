"""2D boxes in images: the pixel convention and its one conversion to COCO's, and the tight
boxes of label-image pixels (BOP's bbox_visib).

The workbench puts (0, 0) at the centre of the top-left pixel (as OpenCV); COCO, BOP and
FiftyOne at its corner. Every COCO writer and reader converts through this module, so the
shift happens exactly once each way.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from workbench.boxes import as_boxes_2d

__all__ = ["PIXEL_CENTRE_TO_CORNER", "boxes_to_coco", "boxes_from_coco", "mask_boxes"]

# A pixel spans [-0.5, 0.5] around its centre.
PIXEL_CENTRE_TO_CORNER = 0.5


def boxes_to_coco(boxes: Any) -> np.ndarray:
    """(N, 4) x1, y1, x2, y2 in the workbench's pixel-centre coordinates -> (N, 4) COCO
    [x, y, w, h] measured from the top-left pixel's corner."""
    b = as_boxes_2d(boxes)
    return np.column_stack(
        [b[:, 0] + PIXEL_CENTRE_TO_CORNER, b[:, 1] + PIXEL_CENTRE_TO_CORNER, b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]]
    )  # fmt: skip


def boxes_from_coco(xywh: Any) -> np.ndarray:
    """(N, 4) COCO [x, y, w, h] -> (N, 4) x1, y1, x2, y2 in pixel-centre coordinates (the
    inverse of ``boxes_to_coco``)."""
    a = np.asarray(xywh, dtype=np.float64).reshape(-1, 4)
    x1 = a[:, 0] - PIXEL_CENTRE_TO_CORNER
    y1 = a[:, 1] - PIXEL_CENTRE_TO_CORNER
    return np.column_stack([x1, y1, x1 + a[:, 2], y1 + a[:, 3]])


def mask_boxes(labels: Any, ids: Any) -> tuple[np.ndarray, np.ndarray]:
    """Tight boxes of the pixels of each id in a label image (BOP's bbox_visib).

    Args:
        labels: (H, W) integer image (an instance image; negative values are background).
        ids: (N,) the ids to box.

    Returns:
        boxes (N, 4) x1, y1, x2, y2 in pixel-centre coordinates (a pixel's box is its whole
        square, so one pixel at (u, v) gives [u - 0.5, v - 0.5, u + 0.5, v + 0.5]; NaN for an
        id without pixels) and pixel counts (N,).
    """
    labels = np.asarray(labels)
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    if labels.ndim != 2:
        raise ValueError(f"mask_boxes: expected an (H, W) label image, got shape {labels.shape}")
    boxes = np.full((len(ids), 4), np.nan)
    counts = np.zeros(len(ids), dtype=np.int64)
    if not len(ids):
        return boxes, counts
    flat = labels.reshape(-1).astype(np.int64)
    hit = np.isin(flat, ids)
    if not hit.any():
        return boxes, counts
    index = np.flatnonzero(hit)
    values = flat[index]
    rows, cols = np.divmod(index, labels.shape[1])
    order = np.argsort(values, kind="stable")
    values, rows, cols = values[order], rows[order], cols[order]
    unique, starts, n = np.unique(values, return_index=True, return_counts=True)
    position = {int(v): k for k, v in enumerate(unique)}
    for i, object_id in enumerate(ids.tolist()):
        k = position.get(object_id)
        if k is None:
            continue
        part = slice(starts[k], starts[k] + n[k])
        boxes[i] = [
            cols[part].min() - 0.5,
            rows[part].min() - 0.5,
            cols[part].max() + 0.5,
            rows[part].max() + 0.5,
        ]
        counts[i] = n[k]
    return boxes, counts
