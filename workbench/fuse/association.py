"""Track-to-detection assignment on volumetric IoU (the worksite paper, section 4.2), on
GIoU (``assign_per_class_giou``, AB3DMOT's score: it matches boxes that moved further than
their size), or on gated Mahalanobis distances of the centres (``assign_mahalanobis``: for
measurements whose errors exceed the objects' size, as a monocular camera's at range).

Per class, the assignment maximises the summed IoU_vol of tracks and detections; the paper
pads the cost matrix with zeros to make it square, which is what
``scipy.optimize.linear_sum_assignment`` does implicitly for a rectangular matrix (padded
rows and columns add 0 to every assignment). Pairs whose IoU is below ``min_iou`` weigh 0,
and a zero-weight pair in the optimum is not a match.

Scale: only boxes whose footprint circles and height ranges meet can overlap, so candidate
pairs come from a k-d tree on the centres, their exact IoUs from ``boxes.iou_3d_upright``,
and the assignment is solved per connected component of the candidate graph (a pair across
two components weighs 0, so the optimum splits). A thousand tracks then cost a thousand small
assignments, not one dense 10^6 matrix.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from workbench.boxes import iou_3d_upright
from workbench.fuse.giou import giou_and_iou_3d_upright, giou_reach


def candidate_pairs(
    center_a: np.ndarray, size_a: np.ndarray, center_b: np.ndarray, size_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) of upright boxes a[i], b[j] that may overlap: centres closer than
    the sum of their footprint half-diagonals. Returns two (P,) int arrays, sorted."""

    if len(center_a) == 0 or len(center_b) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    reach_a = 0.5 * np.hypot(size_a[:, 0], size_a[:, 1])
    reach_b = 0.5 * np.hypot(size_b[:, 0], size_b[:, 1])
    i, j = pairs_within(center_a, center_b, float(reach_a.max() + reach_b.max()))
    near = np.hypot(*(center_a[i, :2] - center_b[j, :2]).T) < reach_a[i] + reach_b[j]
    return i[near], j[near]


def pairs_within(
    center_a: np.ndarray, center_b: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j), sorted, that hold every pair of centres within ``radius`` in the
    ground plane: all pairs when there are few, else those a k-d tree finds."""
    if len(center_a) * len(center_b) <= 4096:
        i, j = np.meshgrid(np.arange(len(center_a)), np.arange(len(center_b)), indexing="ij")
        return i.ravel(), j.ravel()
    pairs = cKDTree(center_a[:, :2]).query_ball_tree(cKDTree(center_b[:, :2]), radius)
    counts = np.fromiter((len(p) for p in pairs), np.int64, len(pairs))
    i = np.repeat(np.arange(len(center_a)), counts)
    j = np.fromiter((k for p in pairs for k in p), np.int64, int(counts.sum()))
    order = np.lexsort((j, i))
    return i[order], j[order]


def _upright(center, size, yaw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (N, 3), sizes (N, 3) and yaws (N,) as float arrays."""
    return (
        np.asarray(center, np.float64).reshape(-1, 3),
        np.asarray(size, np.float64).reshape(-1, 3),
        np.asarray(yaw, np.float64).reshape(-1),
    )


def assign_max_iou(
    n_a: int, n_b: int, i: np.ndarray, j: np.ndarray, iou: np.ndarray, min_iou: float
) -> np.ndarray:
    """The one-to-one assignment of a[0..n_a) to b[0..n_b) maximising the summed IoU over the
    given pairs (others weigh 0); pairs below ``min_iou`` weigh 0. Returns (K, 2) matched
    (a, b) index pairs, sorted by a, and their IoUs (K,)."""

    keep = (iou >= min_iou) & (iou > 0)
    i, j, w = i[keep], j[keep], iou[keep]
    if not len(i):
        return np.zeros((0, 2), np.int64), np.zeros(0)
    if n_a * n_b <= 4096:  # small: one dense problem is cheaper than finding components
        weights = np.zeros((n_a, n_b))
        weights[i, j] = w
        r, c = linear_sum_assignment(weights, maximize=True)
        hit = weights[r, c] > 0
        return np.column_stack([r[hit], c[hit]]).astype(np.int64), weights[r[hit], c[hit]]
    graph = coo_matrix((np.ones(len(i)), (i, n_a + j)), shape=(n_a + n_b, n_a + n_b))
    _, label = connected_components(graph, directed=False)
    component = label[i]
    order = np.argsort(component, kind="stable")
    i, j, w, component = i[order], j[order], w[order], component[order]
    bounds = np.flatnonzero(np.diff(component)) + 1
    out, out_iou = [], []
    for start, stop in zip(np.r_[0, bounds], np.r_[bounds, len(i)], strict=True):
        ci, cj, cw = i[start:stop], j[start:stop], w[start:stop]
        if len(ci) == 1:
            out.append((ci[0], cj[0]))
            out_iou.append(cw[0])
            continue
        rows, row_of = np.unique(ci, return_inverse=True)
        cols, col_of = np.unique(cj, return_inverse=True)
        weights = np.zeros((len(rows), len(cols)))
        weights[row_of, col_of] = cw
        r, c = linear_sum_assignment(weights, maximize=True)
        hit = weights[r, c] > 0
        out += list(zip(rows[r[hit]], cols[c[hit]], strict=True))
        out_iou += weights[r[hit], c[hit]].tolist()
    matches = np.array(out, dtype=np.int64).reshape(-1, 2)
    order = np.argsort(matches[:, 0], kind="stable")
    return matches[order], np.asarray(out_iou, np.float64)[order]


def assign_per_class(
    center_a: np.ndarray,
    size_a: np.ndarray,
    yaw_a: np.ndarray,
    class_a: np.ndarray,
    center_b: np.ndarray,
    size_b: np.ndarray,
    yaw_b: np.ndarray,
    class_b: np.ndarray,
    min_iou: float = 0.01,
) -> tuple[np.ndarray, np.ndarray]:
    """Hungarian assignment on IoU_vol, separately per class, of upright boxes a (N) to b (M).

    Args: centres (N, 3) / (M, 3), sizes (full extents), yaws, class labels (N,) / (M,).
    Returns:
        matches (K, 2) (a index, b index) and their IoUs (K,).
    """
    center_a, size_a, yaw_a = _upright(center_a, size_a, yaw_a)
    center_b, size_b, yaw_b = _upright(center_b, size_b, yaw_b)
    class_a, class_b = np.asarray(class_a), np.asarray(class_b)
    groups = []
    for name in np.intersect1d(class_a, class_b):
        ia = np.flatnonzero(class_a == name)
        ib = np.flatnonzero(class_b == name)
        i, j = candidate_pairs(center_a[ia], size_a[ia], center_b[ib], size_b[ib])
        if len(i):
            groups.append((ia, ib, i, j))
    if not groups:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    # One exact IoU call for the candidate pairs of every class (its cost is mostly per call).
    pa = np.concatenate([ia[i] for ia, _, i, _ in groups])
    pb = np.concatenate([ib[j] for _, ib, _, j in groups])
    iou_all = iou_3d_upright(
        center_a[pa], size_a[pa], yaw_a[pa], center_b[pb], size_b[pb], yaw_b[pb]
    )
    out, ious, start = [], [], 0
    for ia, ib, i, j in groups:
        iou = iou_all[start : start + len(i)]
        start += len(i)
        m, m_iou = assign_max_iou(len(ia), len(ib), i, j, iou, min_iou)
        if len(m):
            ious.append(m_iou)
            out.append(np.column_stack([ia[m[:, 0]], ib[m[:, 1]]]))
    if not out:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    matches = np.vstack(out)
    ious = np.concatenate(ious)
    order = np.argsort(matches[:, 0], kind="stable")
    return matches[order], ious[order]


def assign_per_class_giou(
    center_a: np.ndarray,
    size_a: np.ndarray,
    yaw_a: np.ndarray,
    class_a: np.ndarray,
    center_b: np.ndarray,
    size_b: np.ndarray,
    yaw_b: np.ndarray,
    class_b: np.ndarray,
    min_giou: dict[str, float],
) -> tuple[np.ndarray, np.ndarray]:
    """Hungarian assignment on GIoU, separately per class, of upright boxes a (N) to b (M).

    A pair can match when its GIoU reaches its class's ``min_giou`` (the "default" entry for
    classes not named); the assignment maximises the summed margin GIoU - min_giou over the
    matched pairs (a pair below the threshold weighs 0 and is never a match). AB3DMOT instead
    solves the assignment on the raw GIoU of every pair and drops matches below the
    threshold afterwards, which can trade a good match for two poor ones.
    Candidate pairs are those within ``giou.giou_reach`` of each other (a bound, so no pair
    that reaches its threshold is missed).

    Args: centres (N, 3) / (M, 3), sizes (full extents), yaws, class labels (N,) / (M,).
    Returns: matches (K, 2) (a index, b index), sorted by a, their GIoUs (K,) and IoUs (K,).
    """
    center_a, size_a, yaw_a = _upright(center_a, size_a, yaw_a)
    center_b, size_b, yaw_b = _upright(center_b, size_b, yaw_b)
    class_a, class_b = np.asarray(class_a), np.asarray(class_b)
    out = []
    for name in np.intersect1d(class_a, class_b):
        threshold = float(min_giou.get(str(name), min_giou["default"]))
        ia, ib = np.flatnonzero(class_a == name), np.flatnonzero(class_b == name)
        radius = _largest_giou_reach(size_a[ia], size_b[ib], threshold)
        i, j = pairs_within(center_a[ia], center_b[ib], radius)
        distance = np.hypot(*(center_a[ia[i], :2] - center_b[ib[j], :2]).T)
        near = distance <= giou_reach(size_a[ia[i]], size_b[ib[j]], threshold)
        i, j = i[near], j[near]
        if not len(i):
            continue
        giou, iou = giou_and_iou_3d_upright(center_a[ia[i]], size_a[ia[i]], yaw_a[ia[i]], center_b[ib[j]], size_b[ib[j]], yaw_b[ib[j]])  # fmt: skip
        # The margin over the threshold, nudged above 0 so that a pair exactly at it counts.
        margin = np.where(giou >= threshold, giou - threshold + 1e-9, 0.0)
        m, _ = assign_max_iou(len(ia), len(ib), i, j, margin, 0.0)
        if len(m):
            key = i * len(ib) + j  # the pairs come sorted by (i, j), so their keys are sorted
            at = np.searchsorted(key, m[:, 0] * len(ib) + m[:, 1])
            out.append((np.column_stack([ia[m[:, 0]], ib[m[:, 1]]]), giou[at], iou[at]))
    if not out:
        return np.zeros((0, 2), np.int64), np.zeros(0), np.zeros(0)
    matches = np.vstack([m for m, _, _ in out]).astype(np.int64)
    scores = np.concatenate([g for _, g, _ in out])
    ious = np.concatenate([v for _, _, v in out])
    order = np.argsort(matches[:, 0], kind="stable")
    return matches[order], scores[order], ious[order]


def _largest_giou_reach(size_a: np.ndarray, size_b: np.ndarray, min_giou: float) -> float:
    """An upper bound of ``giou_reach`` over every pair of sizes a (N, 3) and b (M, 3): the
    largest volumes and diagonals over the smallest inscribed radii and heights."""
    diagonal = 0.5 * (np.hypot(*size_a[:, :2].T).max() + np.hypot(*size_b[:, :2].T).max())
    radii = 0.5 * (size_a[:, :2].min(axis=1).min() + size_b[:, :2].min(axis=1).min())
    height = max(size_a[:, 2].min(), size_b[:, 2].min())
    volume = size_a.prod(axis=1).max() + size_b.prod(axis=1).max()
    if radii * height <= 0:
        return float("inf")
    return float(max(diagonal, volume / ((1.0 + min_giou) * radii * height)))


def assign_mahalanobis(
    mean_a: np.ndarray,
    cov_a: np.ndarray,
    class_a: np.ndarray,
    point_b: np.ndarray,
    class_b: np.ndarray,
    gate: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Hungarian assignment, per class, of predicted positions a (N, 3) with innovation
    covariances (N, 3, 3) to measured positions b (M, 3), minimising the summed squared
    Mahalanobis distances; pairs beyond ``gate`` (a chi-square quantile, e.g. 11.34 for 3
    dof at 0.99) are never matched (Bar-Shalom's gated global nearest neighbour).
    Returns matches (K, 2) (a, b), sorted by a, and their squared distances (K,)."""

    mean_a = np.asarray(mean_a, np.float64).reshape(-1, 3)
    point_b = np.asarray(point_b, np.float64).reshape(-1, 3)
    class_a, class_b = np.asarray(class_a), np.asarray(class_b)
    out, out_d2 = [], []
    for name in np.intersect1d(class_a, class_b):
        ia, ib = np.flatnonzero(class_a == name), np.flatnonzero(class_b == name)
        diff = point_b[ib][None, :, :] - mean_a[ia][:, None, :]  # (Ta, Db, 3)
        inverse = np.linalg.inv(np.asarray(cov_a, np.float64)[ia])
        d2 = np.einsum("tdi,tij,tdj->td", diff, inverse, diff)
        cost = np.where(d2 <= gate, d2, gate * 1e6)  # gated pairs: never chosen over a miss
        r, c = linear_sum_assignment(cost)
        keep = d2[r, c] <= gate
        out.append(np.column_stack([ia[r[keep]], ib[c[keep]]]))
        out_d2.append(d2[r[keep], c[keep]])
    if not out:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    matches, d2 = np.vstack(out).astype(np.int64), np.concatenate(out_d2)
    order = np.argsort(matches[:, 0], kind="stable")
    return matches[order], d2[order]
