"""The learned refinement's box coding (the worksite paper, Eq. 4-5): a box as offsets and
sizes relative to its anchor cube, divided by the anchor's side, and (the workbench's
extension) its yaw relative to the anchor.

    encoding = encode_box(anchor, box, with_yaw=True)   # (8,)
    box = decode_box(anchor, encoding)                  # the same box, up to a quarter turn
"""

from __future__ import annotations

import math

import numpy as np

from workbench.structs import Box3D


def _quarter_and_residual(anchor: Box3D, box: Box3D) -> tuple[int, float]:
    """The box's yaw relative to the anchor as a whole number of quarter turns and the rest,
    in [-45, 45) degrees: an upright box is the same box turned by 90 degrees with its x and
    y sizes swapped."""
    relative = box.yaw - anchor.yaw
    quarter = int(np.floor((relative + math.pi / 4) / (math.pi / 2)))
    return quarter, float(relative - quarter * math.pi / 2)


def _anchor_axes_size(anchor: Box3D, box: Box3D) -> np.ndarray:
    """The box's size along the anchor's axes, its yaw relative to the anchor taken into
    [-45, 45) degrees and the sizes following (``_quarter_and_residual``)."""
    quarter, _ = _quarter_and_residual(anchor, box)
    size = np.asarray(box.size, np.float64)
    return size[[1, 0, 2]] if quarter % 2 else size.copy()


def encode_box(anchor: Box3D, box: Box3D, with_yaw: bool = False) -> np.ndarray:
    """Eq. 4-5: (6,) the box's centre offset from the anchor's, in the anchor's axes, and its
    size (along the anchor's axes), both divided by the anchor's side H_A; ``with_yaw``
    appends (sin 4r, cos 4r) of its yaw r relative to the anchor in [-45, 45) degrees
    ((8,): the workbench's extension; the paper predicts no orientation, and an upright
    box repeats every quarter turn, which the factor 4 makes continuous)."""
    side = float(anchor.size[0])
    offset = anchor.R.T @ (np.asarray(box.center) - anchor.center)
    out = [offset / side, _anchor_axes_size(anchor, box) / side]
    if with_yaw:
        _, residual = _quarter_and_residual(anchor, box)
        out.append([math.sin(4 * residual), math.cos(4 * residual)])
    return np.concatenate(out)


def decode_yaw(anchor_yaw, encoding: np.ndarray):
    """The yaw of (N, 8) or (8,) encodings (``encode_box(..., with_yaw=True)``) on anchors
    of ``anchor_yaw``; 6-value encodings keep the anchor's yaw."""
    encoding = np.asarray(encoding, np.float64)
    if encoding.shape[-1] < 8:
        return np.asarray(anchor_yaw, np.float64) + 0.0 * encoding[..., 0]
    return anchor_yaw + np.arctan2(encoding[..., 6], encoding[..., 7]) / 4


def decode_box(anchor: Box3D, encoding: np.ndarray) -> Box3D:
    """The inverse of ``encode_box``: with 6 values a box aligned with the anchor (the paper
    predicts no orientation), with 8 turned by the predicted relative yaw; sizes are
    clipped at zero."""
    encoding = np.asarray(encoding, np.float64).ravel()
    if encoding.shape not in ((6,), (8,)):
        raise ValueError(f"decode_box: an encoding has 6 or 8 values, got {encoding.shape[0]}")
    side = float(anchor.size[0])
    centre = anchor.center + anchor.R @ (encoding[:3] * side)
    size = np.clip(encoding[3:6] * side, 0.0, None)
    if len(encoding) == 6:
        return Box3D(centre, size, anchor.R)
    return Box3D.from_upright(centre, size, float(decode_yaw(anchor.yaw, encoding)))
