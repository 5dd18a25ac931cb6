"""Generalised IoU of upright 3D boxes, the association score of AB3DMOT (Weng et al. 2020)
after Rezatofighi et al. (2019): GIoU = IoU - (C - U) / C, with U the union volume and C
the volume of the smallest convex shape holding both boxes that AB3DMOT takes, the convex
hull of the two footprints times the height range of both boxes.

GIoU lies in (-1, 1]: unlike IoU it keeps falling as disjoint boxes move apart, so a
tracker can match a box that moved by more than its own size between frames (a pedestrian
seen from a moving car), where every IoU is 0.

The intersection is ``boxes.iou_3d_upright``'s exact clipping; the footprints' hull is one
compiled loop over the pairs (numba, Andrew's monotone chain on the 8 corners): written by
hand because neither scipy's Qhull (one call per pair) nor shapely batch a hull per pair.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from workbench.boxes import iou_3d_upright

_HULL_KERNEL = None


def _hull_kernel():
    """The compiled pair loop of ``footprint_hull_area`` (numba, built on first use)."""
    global _HULL_KERNEL
    if _HULL_KERNEL is not None:
        return _HULL_KERNEL
    import numba as nb  # heavy: loaded on first use, so importing this module stays cheap

    @nb.njit(cache=True)
    def areas(corners):  # pragma: no cover - compiled
        n = corners.shape[0]
        out = np.zeros(n)
        pts = np.empty((8, 2))
        hull = np.empty((17, 2))
        for p in range(n):
            for k in range(8):
                pts[k, 0], pts[k, 1] = corners[p, k, 0], corners[p, k, 1]
            for k in range(1, 8):  # insertion sort by (x, y)
                x, y = pts[k, 0], pts[k, 1]
                m = k - 1
                while m >= 0 and (pts[m, 0] > x or (pts[m, 0] == x and pts[m, 1] > y)):
                    pts[m + 1, 0], pts[m + 1, 1] = pts[m, 0], pts[m, 1]
                    m -= 1
                pts[m + 1, 0], pts[m + 1, 1] = x, y
            # Andrew's monotone chain: the lower hull over the sorted points (steps 0-7),
            # then the upper one back (steps 8-14), never popping into the lower one.
            count, floor = 0, 2
            for step in range(15):
                if step == 8:
                    floor = count + 1
                k = step if step < 8 else 14 - step
                while (
                    count >= floor
                    and (
                        (hull[count - 1, 0] - hull[count - 2, 0]) * (pts[k, 1] - hull[count - 2, 1])
                        - (hull[count - 1, 1] - hull[count - 2, 1])
                        * (pts[k, 0] - hull[count - 2, 0])
                    )
                    <= 0
                ):
                    count -= 1
                hull[count, 0], hull[count, 1] = pts[k, 0], pts[k, 1]
                count += 1
            twice = 0.0
            for k in range(count - 1):  # the last point repeats the first
                twice += hull[k, 0] * hull[k + 1, 1] - hull[k, 1] * hull[k + 1, 0]
            out[p] = 0.5 * abs(twice)
        return out

    _HULL_KERNEL = areas
    return areas


def footprint_corners(center: np.ndarray, size: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(P, 4, 2) the footprint corners of P upright boxes (centres (P, >=2), sizes (P, >=2),
    yaws (P,)), counter-clockwise."""
    signs = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    local = signs[None] * (0.5 * np.asarray(size)[:, None, :2])
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = c * local[..., 0] - s * local[..., 1] + np.asarray(center)[:, None, 0]
    y = s * local[..., 0] + c * local[..., 1] + np.asarray(center)[:, None, 1]
    return np.stack([x, y], axis=-1)


def upright_corners(center: np.ndarray, size: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(P, 8, 3) the corners of P upright boxes (centres (P, 3), full sizes (P, 3), yaws
    (P,)): the footprint's four at the bottom, then the same four at the top."""
    center, size = np.asarray(center, np.float64), np.asarray(size, np.float64)
    footprint = footprint_corners(center, size, np.asarray(yaw, np.float64))
    bottom = (center[:, 2] - 0.5 * size[:, 2])[:, None, None] * np.ones((1, 4, 1))
    top = bottom + size[:, None, 2:3]
    return np.concatenate([np.concatenate([footprint, bottom], 2), np.concatenate([footprint, top], 2)], 1)  # fmt: skip


def footprint_hull_area(
    center_a: Any, size_a: Any, yaw_a: Any, center_b: Any, size_b: Any, yaw_b: Any
) -> np.ndarray:
    """Area of the convex hull of P pairs of upright boxes' footprints.

    Args: centres (P, 3), full sizes (P, 3), yaws (P,). Returns (P,) areas (m^2).
    """
    return _hull_areas(*_pairs(center_a, size_a, yaw_a, center_b, size_b, yaw_b))


def _hull_areas(ca, sa, ya, cb, sb, yb) -> np.ndarray:
    # Relative to a's centre, so large coordinates cancel before the products.
    corners = np.concatenate(
        [footprint_corners(np.zeros_like(ca), sa, ya), footprint_corners(cb - ca, sb, yb)], axis=1
    )
    return _hull_kernel()(np.ascontiguousarray(corners))


def giou_3d_upright(
    center_a: Any, size_a: Any, yaw_a: Any, center_b: Any, size_b: Any, yaw_b: Any
) -> np.ndarray:
    """GIoU of P pairs of upright boxes (AB3DMOT's ``giou_3d``).

    Args: centres (P, 3), full sizes (P, 3), yaws (P,) about +z.
    Returns: (P,) GIoU in [-1, 1]: the IoU for identical boxes, towards -1 as they part.
    """
    return giou_and_iou_3d_upright(center_a, size_a, yaw_a, center_b, size_b, yaw_b)[0]


def giou_and_iou_3d_upright(
    center_a: Any, size_a: Any, yaw_a: Any, center_b: Any, size_b: Any, yaw_b: Any
) -> tuple[np.ndarray, np.ndarray]:
    """``giou_3d_upright`` and the IoU it is computed from: two (P,) arrays."""
    ca, sa, ya, cb, sb, yb = _pairs(center_a, size_a, yaw_a, center_b, size_b, yaw_b)
    iou = iou_3d_upright(ca, sa, ya, cb, sb, yb)
    vol_a, vol_b = sa.prod(axis=1), sb.prod(axis=1)
    union = (vol_a + vol_b) / (1.0 + iou)  # U = Va + Vb - I and I = IoU * U
    top = np.maximum(ca[:, 2] + 0.5 * sa[:, 2], cb[:, 2] + 0.5 * sb[:, 2])
    bottom = np.minimum(ca[:, 2] - 0.5 * sa[:, 2], cb[:, 2] - 0.5 * sb[:, 2])
    hull = _hull_areas(ca, sa, ya, cb, sb, yb) * (top - bottom)
    ok = hull > 0
    giou = np.where(ok, iou - (hull - union) / np.where(ok, hull, 1.0), iou)
    return np.clip(giou, -1.0, 1.0), iou


def giou_reach(size_a: np.ndarray, size_b: np.ndarray, min_giou: float) -> np.ndarray:
    """The centre distance in the ground plane beyond which two upright boxes' GIoU is below
    ``min_giou`` (> -1), elementwise over sizes (..., 3): a bound for finding candidate pairs.

    Disjoint boxes have GIoU = U / C - 1. The hull of the footprints holds the band between
    the discs inscribed in them (radii r = half the shorter side), of area at least
    d * (r_a + r_b); the height range is at least the taller box's; so C >= d (r_a + r_b) h
    and GIoU >= t needs d <= (V_a + V_b) / ((1 + t) (r_a + r_b) h). Overlapping pairs lie
    within the sum of the footprints' half-diagonals.
    """
    if not -1.0 < min_giou <= 1.0:
        raise ValueError(f"giou_reach: min_giou must lie in (-1, 1], got {min_giou}")
    size_a, size_b = np.asarray(size_a, np.float64), np.asarray(size_b, np.float64)
    overlap = 0.5 * (np.hypot(size_a[..., 0], size_a[..., 1]) + np.hypot(size_b[..., 0], size_b[..., 1]))  # fmt: skip
    radii = 0.5 * (size_a[..., :2].min(axis=-1) + size_b[..., :2].min(axis=-1))
    height = np.maximum(size_a[..., 2], size_b[..., 2])
    volume = size_a.prod(axis=-1) + size_b.prod(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        apart = np.where(radii * height > 0, volume / ((1.0 + min_giou) * radii * height), np.inf)
    return np.maximum(overlap, apart)


def _pairs(center_a, size_a, yaw_a, center_b, size_b, yaw_b):
    ca = np.asarray(center_a, np.float64).reshape(-1, 3)
    cb = np.asarray(center_b, np.float64).reshape(-1, 3)
    sa = np.asarray(size_a, np.float64).reshape(-1, 3)
    sb = np.asarray(size_b, np.float64).reshape(-1, 3)
    ya = np.asarray(yaw_a, np.float64).reshape(-1)
    yb = np.asarray(yaw_b, np.float64).reshape(-1)
    if not all(len(x) == len(ca) for x in (cb, sa, sb, ya, yb)):
        raise ValueError("giou_3d_upright: inputs differ in length")
    for name, arr in (("center_a", ca), ("size_a", sa), ("yaw_a", ya), ("center_b", cb), ("size_b", sb), ("yaw_b", yb)):  # fmt: skip
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"giou_3d_upright: {name} is not finite")
    return ca, sa, ya, cb, sb, yb
