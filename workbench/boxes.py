"""3D boxes: corners and control points, 2D IoU, exact oriented 3D IoU, NMS.

``iou_3d`` is exact for any two oriented boxes: box b is expressed in a's local frame
(centred on a, so coordinates near 1e5 m lose no precision), clipped by a's six face
planes (Sutherland-Hodgman on every face, plus the cap polygon each plane cuts), and the
volume of the resulting convex polytope is summed as pyramids from an interior point.
``iou_3d_upright`` is the vectorised fast path for boxes rotated about +z only: the exact
rotated-rectangle intersection area (the same clipping in 2D, one compiled numba loop over
the pairs) times the height overlap.

Written by hand: OpenCV's rotatedRectangleIntersection works in float32 and one pair at a
time, scipy's HalfspaceIntersection needs an interior point and fails on touching boxes,
and PyTorch3D's box3d_overlap is not installable here. They serve as test references where
available (cv2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from workbench.structs import CORNER_SIGNS, Box3D

__all__ = [
    "Box3D",
    "CORNER_SIGNS",
    "BOX_FACES",
    "as_boxes_2d",
    "box2d_from_points",
    "iou_2d",
    "intersection_volume",
    "iou_3d",
    "rotated_rectangle_intersection_area",
    "iou_3d_upright",
    "iou_3d_matrix",
    "nms_2d",
    "nms_3d",
    "boxes_to_arrays",
    "BOX_EDGES",
    "SYMMETRIES",
    "symmetric_orders",
]

# The 6 faces of a box as corner indices, each in cyclic order.
BOX_FACES = np.array(
    [
        [0, 3, 2, 1],  # z-
        [4, 5, 6, 7],  # z+
        [0, 1, 5, 4],  # y-
        [3, 7, 6, 2],  # y+
        [0, 4, 7, 3],  # x-
        [1, 2, 6, 5],  # x+
    ]
)

# The 12 edges of the corner order (docs/architecture.md): bottom, top, verticals.
BOX_EDGES = (
    (0, 1), (1, 2), (2, 3), (3, 0),
    (4, 5), (5, 6), (6, 7), (7, 4),
    (0, 4), (1, 5), (2, 6), (3, 7),
)  # fmt: skip

# Rotational symmetries of an object about its box's z axis (the localisation thesis'
# future work): which control-point orders describe the same box.
SYMMETRIES = ("none", "2-fold", "4-fold", "continuous")


def symmetric_orders(symmetry: str) -> np.ndarray:
    """(P, 9) int64 index orders of the 9 control points (8 corners, centre) that describe
    the same box: the identity, and for "2-fold" the half turn, for "4-fold" / "continuous"
    the quarter turns about the box's z axis (corner signs (x, y) -> (-y, x): 0 -> 1 -> 2 ->
    3 -> 0, 4 -> 5 -> 6 -> 7). Row k is the order after k turns; ``points[order]``."""
    if symmetry not in SYMMETRIES:
        raise ValueError(f"symmetry must be one of {SYMMETRIES}, got {symmetry!r}")
    quarter = np.array([3, 0, 1, 2, 7, 4, 5, 6, 8])  # order[i]: the corner that takes i's place
    turns = {"none": 0, "2-fold": 1, "4-fold": 3, "continuous": 3}[symmetry]
    step = 2 if symmetry == "2-fold" else 1
    current = np.arange(9, dtype=np.int64)
    orders = [current.copy()]
    for _ in range(turns):
        for _ in range(step):
            current = current[quarter]
        orders.append(current.copy())
    return np.stack(orders)


# Snap tolerance for plane tests, relative to the boxes' scale: points this close to a
# plane are treated as on it, so touching and coincident faces make no slivers.
_REL_EPS = 1e-12


# --------------------------------------------------------------------------- 2D boxes


def as_boxes_2d(boxes: Any, name: str = "boxes") -> np.ndarray:
    """Validate (N, 4) x1, y1, x2, y2 boxes: finite, x2 >= x1, y2 >= y1."""
    array = np.asarray(boxes, dtype=np.float64)
    if array.ndim == 1 and array.shape[0] == 4:
        array = array[None]
    if array.ndim != 2 or array.shape[1] != 4:
        raise ValueError(f"{name}: expected shape (N, 4) as x1, y1, x2, y2, got {array.shape}")
    finite = np.all(np.isfinite(array), axis=1)
    if not finite.all():
        raise ValueError(f"{name}: row {int(np.flatnonzero(~finite)[0])} is not finite")
    inverted = (array[:, 2] < array[:, 0]) | (array[:, 3] < array[:, 1])
    if inverted.any():
        i = int(np.flatnonzero(inverted)[0])
        raise ValueError(f"{name}: row {i} has x2 < x1 or y2 < y1 ({array[i].tolist()})")
    return array


def box2d_from_points(uv: Any) -> np.ndarray:
    """(N, 2) pixels -> (4,) enclosing box x1, y1, x2, y2."""
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2 or len(uv) == 0:
        raise ValueError(f"box2d_from_points: expected (N >= 1, 2) points, got {uv.shape}")
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def iou_2d(boxes_a: Any, boxes_b: Any) -> np.ndarray:
    """Pairwise IoU of axis-aligned boxes, (N, 4) x (M, 4) -> (N, M).

    Continuous coordinates (area = (x2 - x1) (y2 - y1)), as COCO; boxes of zero area have
    IoU 0 with everything.
    """
    a = as_boxes_2d(boxes_a, "boxes_a")
    b = as_boxes_2d(boxes_b, "boxes_b")
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    w = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    h = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(w, 0, None) * np.clip(h, 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
    return np.clip(iou, 0.0, 1.0)


# --------------------------------------------------------------------------- exact 3D


def _clip_polytope(faces: list[np.ndarray], normal: np.ndarray, offset: float, eps: float):
    """Keep the part of a convex polytope (list of (k, 3) face polygons) with n.x <= offset."""
    distances = []
    for face in faces:
        s = face @ normal - offset
        s[np.abs(s) <= eps] = 0.0
        distances.append(s)
    all_s = np.concatenate(distances)
    if not np.any(all_s > 0):
        return faces  # entirely inside (a face may lie on the plane: no cap, no duplicate)
    if not np.any(all_s < 0):
        return []  # entirely outside, or touching the plane only
    kept: list[np.ndarray] = []
    cap: list[np.ndarray] = []
    for face, s in zip(faces, distances, strict=True):
        if np.all(s >= 0):
            cap.extend(face[s == 0])
            continue
        out = []
        k = len(face)
        for i in range(k):
            j = (i + 1) % k
            si, sj = s[i], s[j]
            if si <= 0:
                out.append(face[i])
                if si == 0:
                    cap.append(face[i])
            if (si < 0 < sj) or (sj < 0 < si):
                q = face[i] + (si / (si - sj)) * (face[j] - face[i])
                out.append(q)
                cap.append(q)
        if len(out) >= 3:
            kept.append(np.asarray(out))
    if len(cap) >= 3:
        points = np.asarray(cap)
        centroid = points.mean(axis=0)
        # Order the cap's points by angle in the plane.
        helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = np.cross(normal, helper)
        u /= np.linalg.norm(u)
        v = np.cross(normal, u)
        rel = points - centroid
        order = np.argsort(np.arctan2(rel @ v, rel @ u), kind="stable")
        kept.append(points[order])
    return kept


def _polytope_volume(faces: list[np.ndarray]) -> float:
    """Volume of a convex polytope from its face polygons (any consistent cyclic order)."""
    if len(faces) < 4:
        return 0.0
    reference = np.mean(np.vstack(faces), axis=0)
    volume = 0.0
    for face in faces:
        p0 = face[0] - reference
        rel = face - face[0]
        area_vector = 0.5 * np.sum(np.cross(rel[1:-1], rel[2:]), axis=0)
        volume += abs(float(area_vector @ p0)) / 3.0
    return volume


def intersection_volume(a: Box3D, b: Box3D) -> float:
    """Exact volume of the intersection of two oriented boxes (m^3)."""
    if a.volume == 0.0 or b.volume == 0.0:
        return 0.0
    half_a = 0.5 * a.size
    # b's corners in a's local frame; differences of centres first, so large coordinates
    # cancel exactly before any rotation.
    rel_center = a.R.T @ (b.center - a.center)
    rel_R = a.R.T @ b.R
    corners_b = (CORNER_SIGNS * (0.5 * b.size)) @ rel_R.T + rel_center
    # Quick reject on a's axes (exact separating-axis test for these 3 axes).
    if np.any(corners_b.min(axis=0) >= half_a) or np.any(corners_b.max(axis=0) <= -half_a):
        return 0.0
    eps = _REL_EPS * float(max(a.size.max(), b.size.max()))
    faces = [corners_b[f] for f in BOX_FACES]
    for axis in range(3):
        for sign in (1.0, -1.0):
            normal = np.zeros(3)
            normal[axis] = sign
            faces = _clip_polytope(faces, normal, float(half_a[axis]), eps)
            if len(faces) < 4:
                return 0.0
    return min(_polytope_volume(faces), a.volume, b.volume)


def _iou_from_volumes(inter: float, vol_a: float, vol_b: float) -> float:
    union = vol_a + vol_b - inter
    if union <= 0.0 or inter <= 0.0:
        return 0.0
    return min(1.0, inter / union)


def _same_box(a: Box3D, b: Box3D) -> bool:
    return (
        np.array_equal(a.center, b.center)
        and np.array_equal(a.size, b.size)
        and np.array_equal(a.R, b.R)
    )


def iou_3d(a: Box3D, b: Box3D) -> float:
    """Exact IoU of two oriented boxes, in [0, 1]; 0 for degenerate (zero-volume) boxes."""
    vol_a, vol_b = a.volume, b.volume
    if vol_a == 0.0 or vol_b == 0.0:
        return 0.0
    if _same_box(a, b):
        return 1.0
    return _iou_from_volumes(intersection_volume(a, b), vol_a, vol_b)


# --------------------------------------------------------------------------- upright fast path


_AREA_KERNEL = None


def _area_kernel():
    """The compiled pair loop of ``rotated_rectangle_intersection_area`` (numba, built on
    first use and cached on disk, so importing this module stays cheap)."""
    global _AREA_KERNEL
    if _AREA_KERNEL is not None:
        return _AREA_KERNEL
    import numba as nb  # heavy: loaded on first use, so importing this module stays cheap

    @nb.njit(cache=True)
    def areas(rel, cos_d, sin_d, half_a, half_b):  # pragma: no cover - compiled
        n = rel.shape[0]
        out = np.zeros(n)
        poly = np.empty((16, 2))
        nxt = np.empty((16, 2))
        signs = ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))
        for p in range(n):
            for k in range(4):
                lx, ly = signs[k][0] * half_b[p, 0], signs[k][1] * half_b[p, 1]
                poly[k, 0] = cos_d[p] * lx - sin_d[p] * ly + rel[p, 0]
                poly[k, 1] = sin_d[p] * lx + cos_d[p] * ly + rel[p, 1]
            count = 4
            # Sutherland-Hodgman against a's four sides: sign * x[axis] <= half[axis].
            for plane in range(4):
                axis = plane // 2
                sign = 1.0 if plane % 2 == 0 else -1.0
                limit = half_a[p, axis]
                m = 0
                for k in range(count):
                    k1 = k + 1 if k + 1 < count else 0
                    s0 = sign * poly[k, axis] - limit
                    s1 = sign * poly[k1, axis] - limit
                    if s0 <= 0:
                        nxt[m, 0], nxt[m, 1] = poly[k, 0], poly[k, 1]
                        m += 1
                    if (s0 < 0 and s1 > 0) or (s0 > 0 and s1 < 0):
                        t = s0 / (s0 - s1)
                        nxt[m, 0] = poly[k, 0] + t * (poly[k1, 0] - poly[k, 0])
                        nxt[m, 1] = poly[k, 1] + t * (poly[k1, 1] - poly[k, 1])
                        m += 1
                for k in range(m):
                    poly[k, 0], poly[k, 1] = nxt[k, 0], nxt[k, 1]
                count = m
                if count == 0:
                    break
            if count < 3:
                continue
            twice = 0.0
            for k in range(count):
                k1 = k + 1 if k + 1 < count else 0
                twice += poly[k, 0] * poly[k1, 1] - poly[k, 1] * poly[k1, 0]
            area = 0.5 * abs(twice)
            full_a = 4.0 * half_a[p, 0] * half_a[p, 1]
            full_b = 4.0 * half_b[p, 0] * half_b[p, 1]
            out[p] = min(area, full_a, full_b)
        return out

    _AREA_KERNEL = areas
    return areas


def rotated_rectangle_intersection_area(
    center_a: Any, size_a: Any, angle_a: Any, center_b: Any, size_b: Any, angle_b: Any
) -> np.ndarray:
    """Exact intersection areas of P pairs of rotated rectangles.

    b is expressed in a's frame and clipped by a's four sides (Sutherland-Hodgman), then the
    shoelace formula gives the area; one compiled loop over the pairs (numba).

    Args: centres (P, 2), full sizes (P, 2), angles (P,) in radians (counter-clockwise).
    Returns: (P,) areas.
    """
    ca = np.asarray(center_a, np.float64).reshape(-1, 2)
    cb = np.asarray(center_b, np.float64).reshape(-1, 2)
    sa = np.asarray(size_a, np.float64).reshape(-1, 2)
    sb = np.asarray(size_b, np.float64).reshape(-1, 2)
    ta = np.asarray(angle_a, np.float64).reshape(-1)
    tb = np.asarray(angle_b, np.float64).reshape(-1)
    P = len(ca)
    if not all(len(x) == P for x in (cb, sa, sb, ta, tb)):
        raise ValueError("rotated_rectangle_intersection_area: inputs differ in length")
    cos_a, sin_a = np.cos(ta), np.sin(ta)
    d = cb - ca
    rel = np.stack([cos_a * d[:, 0] + sin_a * d[:, 1], -sin_a * d[:, 0] + cos_a * d[:, 1]], axis=1)
    dt = tb - ta
    return _area_kernel()(rel, np.cos(dt), np.sin(dt), 0.5 * sa, 0.5 * sb)


def iou_3d_upright(
    center_a: Any, size_a: Any, yaw_a: Any, center_b: Any, size_b: Any, yaw_b: Any
) -> np.ndarray:
    """Exact IoU of P pairs of upright boxes (rotated by yaw about +z).

    Args: centres (P, 3), full sizes (P, 3), yaws (P,). Returns (P,) IoU in [0, 1].
    """
    ca = np.asarray(center_a, np.float64).reshape(-1, 3)
    cb = np.asarray(center_b, np.float64).reshape(-1, 3)
    sa = np.asarray(size_a, np.float64).reshape(-1, 3)
    sb = np.asarray(size_b, np.float64).reshape(-1, 3)
    ya = np.asarray(yaw_a, np.float64).reshape(-1)
    yb = np.asarray(yaw_b, np.float64).reshape(-1)
    for name, arr in (("center_a", ca), ("size_a", sa), ("center_b", cb), ("size_b", sb)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"iou_3d_upright: {name} is not finite")
    if np.any(sa < 0) or np.any(sb < 0):
        raise ValueError("iou_3d_upright: sizes must be non-negative")
    # Work relative to a's centre so large coordinates cancel first.
    rel_b = cb - ca
    top = np.minimum(0.5 * sa[:, 2], rel_b[:, 2] + 0.5 * sb[:, 2])
    bottom = np.maximum(-0.5 * sa[:, 2], rel_b[:, 2] - 0.5 * sb[:, 2])
    height = np.clip(top - bottom, 0.0, None)
    # Only pairs whose footprints' circumcircles meet and whose heights overlap can intersect.
    reach = 0.5 * (np.hypot(sa[:, 0], sa[:, 1]) + np.hypot(sb[:, 0], sb[:, 1]))
    candidate = (height > 0) & (np.hypot(rel_b[:, 0], rel_b[:, 1]) < reach)
    area = np.zeros(len(ca))
    if candidate.any():
        idx = np.flatnonzero(candidate)
        area[idx] = rotated_rectangle_intersection_area(
            np.zeros((len(idx), 2)), sa[idx, :2], ya[idx], rel_b[idx, :2], sb[idx, :2], yb[idx]
        )
    inter = area * height
    vol_a, vol_b = sa.prod(axis=1), sb.prod(axis=1)
    inter = np.minimum(inter, np.minimum(vol_a, vol_b))
    union = vol_a + vol_b - inter
    ok = (vol_a > 0) & (vol_b > 0) & (union > 0)
    iou = np.where(ok, inter / np.where(ok, union, 1.0), 0.0)
    same = (
        np.all(ca == cb, axis=1)
        & np.all(sa == sb, axis=1)
        & (np.cos(ya) == np.cos(yb))
        & (np.sin(ya) == np.sin(yb))
    )
    iou = np.where(same & ok, 1.0, iou)
    return np.clip(iou, 0.0, 1.0)


def boxes_to_arrays(boxes: Sequence[Box3D]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack boxes into centres (N, 3), sizes (N, 3), rotations (N, 3, 3)."""
    if len(boxes) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3, 3))
    return (
        np.stack([b.center for b in boxes]),
        np.stack([b.size for b in boxes]),
        np.stack([b.R for b in boxes]),
    )


def iou_3d_matrix(boxes_a: Sequence[Box3D], boxes_b: Sequence[Box3D]) -> np.ndarray:
    """Pairwise exact 3D IoU, (N,) x (M,) boxes -> (N, M); vectorised when all are upright."""
    n, m = len(boxes_a), len(boxes_b)
    if n == 0 or m == 0:
        return np.zeros((n, m))
    if all(b.is_upright() for b in boxes_a) and all(b.is_upright() for b in boxes_b):
        ca, sa, Ra = boxes_to_arrays(boxes_a)
        cb, sb, Rb = boxes_to_arrays(boxes_b)
        ya = np.arctan2(Ra[:, 1, 0], Ra[:, 0, 0])
        yb = np.arctan2(Rb[:, 1, 0], Rb[:, 0, 0])
        iou = iou_3d_upright(
            np.repeat(ca, m, 0), np.repeat(sa, m, 0), np.repeat(ya, m),
            np.tile(cb, (n, 1)), np.tile(sb, (n, 1)), np.tile(yb, n),
        )  # fmt: skip
        return iou.reshape(n, m)
    out = np.zeros((n, m))
    for i, a in enumerate(boxes_a):
        for j, b in enumerate(boxes_b):
            out[i, j] = iou_3d(a, b)
    return out


# --------------------------------------------------------------------------- NMS


def _greedy_nms(iou: np.ndarray, scores: np.ndarray, threshold: float, classes) -> np.ndarray:
    order = np.argsort(-scores, kind="stable")
    suppressed = np.zeros(len(scores), dtype=bool)
    keep = []
    for i in order:
        if suppressed[i]:
            continue
        keep.append(i)
        overlap = iou[i] > threshold
        if classes is not None:
            overlap &= classes == classes[i]
        suppressed |= overlap
    return np.asarray(keep, dtype=np.int64)


def _check_nms_inputs(n: int, scores: Any, threshold: float, classes: Any):
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(scores) != n:
        raise ValueError(f"nms: {n} boxes but {len(scores)} scores")
    if not np.all(np.isfinite(scores)):
        raise ValueError(f"nms: score {int(np.flatnonzero(~np.isfinite(scores))[0])} is not finite")
    if not (0.0 <= threshold <= 1.0) or math.isnan(threshold):
        raise ValueError(f"nms: iou_threshold must lie in [0, 1], got {threshold}")
    if classes is not None:
        classes = np.asarray(classes)
        if len(classes) != n:
            raise ValueError(f"nms: {n} boxes but {len(classes)} class labels")
    return scores, classes


def nms_2d(boxes: Any, scores: Any, iou_threshold: float = 0.5, classes: Any = None) -> np.ndarray:
    """Greedy non-maximum suppression of (N, 4) boxes; a box is dropped when its IoU with a
    higher-scoring kept box exceeds ``iou_threshold`` (and, with ``classes``, shares its class).

    Returns kept indices in decreasing score order (ties keep input order).
    """
    boxes = as_boxes_2d(boxes)
    scores, classes = _check_nms_inputs(len(boxes), scores, iou_threshold, classes)
    return _greedy_nms(iou_2d(boxes, boxes), scores, iou_threshold, classes)


def nms_3d(
    boxes: Sequence[Box3D], scores: Any, iou_threshold: float = 0.25, classes: Any = None
) -> np.ndarray:
    """Greedy NMS on exact 3D IoU; same rules and return value as ``nms_2d``."""
    scores, classes = _check_nms_inputs(len(boxes), scores, iou_threshold, classes)
    return _greedy_nms(iou_3d_matrix(boxes, boxes), scores, iou_threshold, classes)
