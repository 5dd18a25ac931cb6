"""The compiled loop of ``fuse.sequence``: the rules of ``fuse.tracker.Tracker.step`` for a
whole sequence in one numba call (imported on first use, so that importing the workbench
does not load numba).

Every function mirrors a part of the stepwise tracker, which stays the reference the tests
compare with: ``_iou_pairs`` / ``_giou_pairs`` are ``boxes.iou_3d_upright`` and
``giou.giou_and_iou_3d_upright`` (their compiled area and hull loops are called as they
are), ``_associate`` is ``association.assign_per_class`` / ``assign_per_class_giou``
(candidates from a sweep over x instead of a k-d tree) and ``_kalman_update`` is
``kalman.update`` for one track. The assignment itself is ``fuse._assignment_kernel``.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from workbench.boxes import _area_kernel
from workbench.fuse._assignment_kernel import assign_max, hungarian
from workbench.fuse.giou import _hull_kernel

_rectangle_areas = _area_kernel()
_hull_areas = _hull_kernel()

ASSOCIATION_IOU, ASSOCIATION_GIOU = 0, 1


@nb.njit(cache=True)
def _iou_pairs(ca, sa, ya, cb, sb, yb):  # pragma: no cover - compiled
    """``boxes.iou_3d_upright`` of P pairs: (P, 3), (P, 3), (P,) each side; (P,) IoU."""
    n = ca.shape[0]
    height = np.zeros(n)
    candidate = np.zeros(n, np.bool_)
    for p in range(n):
        rz = cb[p, 2] - ca[p, 2]
        top = min(0.5 * sa[p, 2], rz + 0.5 * sb[p, 2])
        bottom = max(-0.5 * sa[p, 2], rz - 0.5 * sb[p, 2])
        height[p] = max(top - bottom, 0.0)
        reach = 0.5 * (np.hypot(sa[p, 0], sa[p, 1]) + np.hypot(sb[p, 0], sb[p, 1]))
        candidate[p] = height[p] > 0 and np.hypot(cb[p, 0] - ca[p, 0], cb[p, 1] - ca[p, 1]) < reach
    idx = np.flatnonzero(candidate)
    k = idx.shape[0]
    rel = np.empty((k, 2))
    cos_d, sin_d = np.empty(k), np.empty(k)
    half_a, half_b = np.empty((k, 2)), np.empty((k, 2))
    for q in range(k):
        p = idx[q]
        dx, dy = cb[p, 0] - ca[p, 0], cb[p, 1] - ca[p, 1]
        cos_a, sin_a = np.cos(ya[p]), np.sin(ya[p])
        rel[q, 0] = cos_a * dx + sin_a * dy
        rel[q, 1] = -sin_a * dx + cos_a * dy
        cos_d[q], sin_d[q] = np.cos(yb[p] - ya[p]), np.sin(yb[p] - ya[p])
        for axis in range(2):
            half_a[q, axis], half_b[q, axis] = 0.5 * sa[p, axis], 0.5 * sb[p, axis]
    area = np.zeros(n)
    if k:
        found = _rectangle_areas(rel, cos_d, sin_d, half_a, half_b)
        for q in range(k):
            area[idx[q]] = found[q]
    iou = np.zeros(n)
    for p in range(n):
        vol_a = sa[p, 0] * sa[p, 1] * sa[p, 2]
        vol_b = sb[p, 0] * sb[p, 1] * sb[p, 2]
        inter = min(area[p] * height[p], min(vol_a, vol_b))
        union = vol_a + vol_b - inter
        if vol_a > 0 and vol_b > 0 and union > 0:
            value = inter / union
            same = (
                ca[p, 0] == cb[p, 0] and ca[p, 1] == cb[p, 1] and ca[p, 2] == cb[p, 2]
                and sa[p, 0] == sb[p, 0] and sa[p, 1] == sb[p, 1] and sa[p, 2] == sb[p, 2]
                and np.cos(ya[p]) == np.cos(yb[p]) and np.sin(ya[p]) == np.sin(yb[p])
            )  # fmt: skip
            iou[p] = min(max(1.0 if same else value, 0.0), 1.0)
    return iou


@nb.njit(cache=True)
def _giou_pairs(ca, sa, ya, cb, sb, yb):  # pragma: no cover - compiled
    """``giou.giou_and_iou_3d_upright`` of P pairs: (P,) GIoU and (P,) IoU."""
    n = ca.shape[0]
    iou = _iou_pairs(ca, sa, ya, cb, sb, yb)
    corners = np.empty((n, 8, 2))
    signs = ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))
    for p in range(n):
        for side in range(2):
            yaw = ya[p] if side == 0 else yb[p]
            c, s = np.cos(yaw), np.sin(yaw)
            for k in range(4):
                if side == 0:
                    lx, ly = signs[k][0] * (0.5 * sa[p, 0]), signs[k][1] * (0.5 * sa[p, 1])
                    ox, oy = 0.0, 0.0
                else:
                    lx, ly = signs[k][0] * (0.5 * sb[p, 0]), signs[k][1] * (0.5 * sb[p, 1])
                    ox, oy = cb[p, 0] - ca[p, 0], cb[p, 1] - ca[p, 1]
                corners[p, 4 * side + k, 0] = c * lx - s * ly + ox
                corners[p, 4 * side + k, 1] = s * lx + c * ly + oy
    hull_area = _hull_areas(corners)
    giou = np.empty(n)
    for p in range(n):
        vol_a = sa[p, 0] * sa[p, 1] * sa[p, 2]
        vol_b = sb[p, 0] * sb[p, 1] * sb[p, 2]
        union = (vol_a + vol_b) / (1.0 + iou[p])
        top = max(ca[p, 2] + 0.5 * sa[p, 2], cb[p, 2] + 0.5 * sb[p, 2])
        bottom = min(ca[p, 2] - 0.5 * sa[p, 2], cb[p, 2] - 0.5 * sb[p, 2])
        hull = hull_area[p] * (top - bottom)
        value = iou[p] - (hull - union) / hull if hull > 0 else iou[p]
        giou[p] = min(max(value, -1.0), 1.0)
    return giou, iou


@nb.njit(cache=True)
def _giou_reach(sa, sb, min_giou):  # pragma: no cover - compiled
    """``giou.giou_reach`` of two sizes (3,)."""
    overlap = 0.5 * (np.hypot(sa[0], sa[1]) + np.hypot(sb[0], sb[1]))
    radii = 0.5 * (min(sa[0], sa[1]) + min(sb[0], sb[1]))
    height = max(sa[2], sb[2])
    volume = sa[0] * sa[1] * sa[2] + sb[0] * sb[1] * sb[2]
    apart = volume / ((1.0 + min_giou) * radii * height) if radii * height > 0 else np.inf
    return max(overlap, apart)


@nb.njit(cache=True)
def _largest_giou_reach(sa, sb, min_giou):  # pragma: no cover - compiled
    """``association._largest_giou_reach``: a bound of ``_giou_reach`` over every pair of
    sizes a (Ta, 3) and b (Nb, 3)."""
    diagonal_a, diagonal_b, radius_a, radius_b = 0.0, 0.0, np.inf, np.inf
    height_a, height_b, volume_a, volume_b = np.inf, np.inf, 0.0, 0.0
    for k in range(sa.shape[0]):
        diagonal_a = max(diagonal_a, np.hypot(sa[k, 0], sa[k, 1]))
        radius_a = min(radius_a, min(sa[k, 0], sa[k, 1]))
        height_a = min(height_a, sa[k, 2])
        volume_a = max(volume_a, sa[k, 0] * sa[k, 1] * sa[k, 2])
    for k in range(sb.shape[0]):
        diagonal_b = max(diagonal_b, np.hypot(sb[k, 0], sb[k, 1]))
        radius_b = min(radius_b, min(sb[k, 0], sb[k, 1]))
        height_b = min(height_b, sb[k, 2])
        volume_b = max(volume_b, sb[k, 0] * sb[k, 1] * sb[k, 2])
    radii, height = 0.5 * (radius_a + radius_b), max(height_a, height_b)
    if radii * height <= 0:
        return np.inf
    return max(0.5 * (diagonal_a + diagonal_b), (volume_a + volume_b) / ((1.0 + min_giou) * radii * height))  # fmt: skip


@nb.njit(cache=True)
def _class_pairs(xa, xb, order_b, radius):  # pragma: no cover - compiled
    """Index pairs (a, b) whose x coordinates differ by at most ``radius``: a sweep over the
    b sorted by x (``order_b``, their x ``xb`` in that order). Returns two (P,) arrays."""
    count = 0
    lo = np.empty(xa.shape[0], np.int64)
    hi = np.empty(xa.shape[0], np.int64)
    for a in range(xa.shape[0]):
        lo[a] = np.searchsorted(xb, xa[a] - radius, side="left")
        hi[a] = np.searchsorted(xb, xa[a] + radius, side="right")
        count += hi[a] - lo[a]
    pa, pb = np.empty(count, np.int64), np.empty(count, np.int64)
    k = 0
    for a in range(xa.shape[0]):
        for q in range(lo[a], hi[a]):
            pa[k], pb[k] = a, order_b[q]
            k += 1
    return pa, pb


@nb.njit(cache=True)
def _associate(tx, tsize, tyaw, tcls, dc, ds, dy, dcls, n_classes, association, min_iou, min_giou):  # pragma: no cover - compiled  # fmt: skip
    """Per class, the assignment of tracks (their predicted centres tx (T, 3), sizes, yaws,
    classes) to detections, on IoU_vol or GIoU as ``Tracker.step``. Returns (T,) the
    detection of each track (-1: none) and (T,) the IoU of each match."""
    T = tx.shape[0]
    det_of = np.full(T, -1, np.int64)
    iou_of = np.zeros(T)
    for cls in range(n_classes):
        ia = np.flatnonzero(tcls == cls)
        ib = np.flatnonzero(dcls == cls)
        if ia.shape[0] == 0 or ib.shape[0] == 0:
            continue
        # The widest reach of any pair of the class bounds the candidates' x difference.
        radius = 0.0
        if association == ASSOCIATION_IOU:
            for a in ia:
                radius = max(radius, 0.5 * np.hypot(tsize[a, 0], tsize[a, 1]))
            top_b = 0.0
            for b in ib:
                top_b = max(top_b, 0.5 * np.hypot(ds[b, 0], ds[b, 1]))
            radius += top_b
        else:
            radius = _largest_giou_reach(tsize[ia], ds[ib], min_giou[cls])
        xb = dc[ib, 0]
        order_b = np.argsort(xb, kind="mergesort")
        pa, pb = _class_pairs(tx[ia, 0], xb[order_b], order_b, radius)
        near = np.zeros(pa.shape[0], np.bool_)
        for k in range(pa.shape[0]):
            a, b = ia[pa[k]], ib[pb[k]]
            distance = np.hypot(tx[a, 0] - dc[b, 0], tx[a, 1] - dc[b, 1])
            if association == ASSOCIATION_IOU:
                reach = 0.5 * np.hypot(tsize[a, 0], tsize[a, 1]) + 0.5 * np.hypot(ds[b, 0], ds[b, 1])  # fmt: skip
                near[k] = distance < reach
            else:
                near[k] = distance <= _giou_reach(tsize[a], ds[b], min_giou[cls])
        keep = np.flatnonzero(near)
        if keep.shape[0] == 0:
            continue
        pa, pb = pa[keep], pb[keep]
        ga, gb = ia[pa], ib[pb]
        if association == ASSOCIATION_IOU:
            iou = _iou_pairs(tx[ga], tsize[ga], tyaw[ga], dc[gb], ds[gb], dy[gb])
            weight = iou.copy()
            for k in range(weight.shape[0]):
                if not (iou[k] >= min_iou and iou[k] > 0):
                    weight[k] = 0.0
        else:
            giou, iou = _giou_pairs(tx[ga], tsize[ga], tyaw[ga], dc[gb], ds[gb], dy[gb])
            # The margin over the threshold, nudged above 0 so that a pair at it counts.
            weight = np.zeros(giou.shape[0])
            for k in range(weight.shape[0]):
                if giou[k] >= min_giou[cls]:
                    weight[k] = giou[k] - min_giou[cls] + 1e-9
        positive = np.flatnonzero(weight > 0)
        chosen = assign_max(ia.shape[0], ib.shape[0], pa[positive], pb[positive], weight[positive])  # fmt: skip
        for k in range(ia.shape[0]):
            if chosen[k] >= 0:
                q = positive[chosen[k]]
                det_of[ia[k]], iou_of[ia[k]] = ib[pb[q]], iou[q]
    return det_of, iou_of


@nb.njit(cache=True)
def _kalman_update(x, P, z, sigma2):  # pragma: no cover - compiled
    """``kalman.update`` of one track in place: x (6,), P (6, 6), position z (3,), R =
    sigma2 I, H = [I 0]; the gain from the 3 x 3 innovation covariance's inverse (adjugate)."""
    S = P[:3, :3].copy()
    for r in range(3):
        S[r, r] += sigma2
    inverse = np.empty((3, 3))
    for r in range(3):
        for col in range(3):
            r1, r2, c1, c2 = (col + 1) % 3, (col + 2) % 3, (r + 1) % 3, (r + 2) % 3
            inverse[r, col] = S[r1, c1] * S[r2, c2] - S[r1, c2] * S[r2, c1]
    det = S[0, 0] * inverse[0, 0] + S[0, 1] * inverse[1, 0] + S[0, 2] * inverse[2, 0]
    K = np.zeros((6, 3))  # P H^T S^-1
    for r in range(6):
        for col in range(3):
            for m in range(3):
                K[r, col] += P[r, m] * inverse[m, col]
            K[r, col] /= det
    innovation = np.empty(3)
    for m in range(3):
        innovation[m] = z[m] - x[m]
    for r in range(6):
        for m in range(3):
            x[r] += K[r, m] * innovation[m]
    I_KH = np.eye(6)
    for r in range(6):
        for col in range(3):
            I_KH[r, col] -= K[r, col]
    left = np.zeros((6, 6))  # (I - KH) P
    for r in range(6):
        for col in range(6):
            for m in range(6):
                left[r, col] += I_KH[r, m] * P[m, col]
    for r in range(6):
        for col in range(6):
            value = 0.0
            for m in range(6):
                value += left[r, m] * I_KH[col, m]
            for m in range(3):
                value += sigma2 * K[r, m] * K[col, m]
            P[r, col] = value


@nb.njit(cache=True)
def track_sequence_kernel(
    timestamps, offsets, dc, ds, dy, dcls, n_classes,
    accel_std, meas_std, init_vel_std, min_giou, young_speed, young_on,
    association, min_iou, min_hits, max_misses, max_live, max_rows,
):  # pragma: no cover - compiled  # fmt: skip
    """Every frame of a sequence through the tracker's rules. Detections of frame f are
    rows offsets[f]:offsets[f + 1] of dc (N, 3), ds (N, 3), dy (N,), dcls (N,) (class codes
    0..n_classes-1; per-class parameters are (n_classes,) arrays). Returns the state rows of
    every live track after each frame: frame index (R,), track id (R,), class (R,), state
    (R, 6), mean size (R, 3), yaw (R,), hits (R,), misses (R,), matched (R,); and (N,) the
    track id each detection went to. ``max_live`` and ``max_rows`` bound the live tracks
    and the rows (a track lives only ``max_misses`` frames past its latest detection)."""
    cap = max_live
    ids = np.zeros(cap, np.int64)
    cls = np.zeros(cap, np.int64)
    x = np.zeros((cap, 6))
    P = np.zeros((cap, 6, 6))
    size_sum = np.zeros((cap, 3))
    yaw = np.zeros(cap)
    hits = np.zeros(cap, np.int64)
    misses = np.zeros(cap, np.int64)
    matched = np.zeros(cap, np.bool_)
    updated = np.zeros(cap)
    T, next_id = 0, 0
    have_time, now = False, 0.0
    out_cap = max_rows
    o_frame = np.zeros(out_cap, np.int64)
    o_id = np.zeros(out_cap, np.int64)
    o_cls = np.zeros(out_cap, np.int64)
    o_x = np.zeros((out_cap, 6))
    o_size = np.zeros((out_cap, 3))
    o_yaw = np.zeros(out_cap)
    o_hits = np.zeros(out_cap, np.int64)
    o_misses = np.zeros(out_cap, np.int64)
    o_matched = np.zeros(out_cap, np.bool_)
    rows = 0
    det_track = np.full(dc.shape[0], -1, np.int64)
    for f in range(timestamps.shape[0]):
        t = timestamps[f]
        dt = t - now if have_time else 0.0
        have_time, now = True, t
        if T and dt != 0:  # predict (Eq. 12-13)
            q00, q03, q33 = dt**4 / 4, dt**3 / 2, dt**2
            for k in range(T):
                a2 = accel_std[cls[k]] ** 2
                for r in range(3):
                    x[k, r] += dt * x[k, r + 3]
                Pk = P[k]
                FP = Pk.copy()
                for r in range(3):
                    for col in range(6):
                        FP[r, col] = Pk[r, col] + dt * Pk[r + 3, col]
                for r in range(6):
                    for col in range(3):
                        Pk[r, col] = FP[r, col] + dt * FP[r, col + 3]
                    for col in range(3, 6):
                        Pk[r, col] = FP[r, col]
                for r in range(3):
                    Pk[r, r] += q00 * a2
                    Pk[r, r + 3] += q03 * a2
                    Pk[r + 3, r] += q03 * a2
                    Pk[r + 3, r + 3] += q33 * a2
        lo, hi = offsets[f], offsets[f + 1]
        n_det = hi - lo
        if T == 0 and n_det == 0:
            continue
        c, s, yw, dcl = dc[lo:hi], ds[lo:hi], dy[lo:hi], dcls[lo:hi]
        det_of = np.full(T, -1, np.int64)
        iou_of = np.zeros(T)
        if T and n_det:
            mean_size = size_sum[:T] / np.maximum(hits[:T], 1).astype(np.float64).reshape(-1, 1)
            det_of, iou_of = _associate(x[:T, :3].copy(), mean_size, yaw[:T].copy(), cls[:T].copy(), c, s, yw, dcl, n_classes, association, min_iou, min_giou)  # fmt: skip
            if young_on:  # tracks seen once: the nearest free detection within their reach
                taken = np.zeros(n_det, np.bool_)
                for k in range(T):
                    if det_of[k] >= 0:
                        taken[det_of[k]] = True
                young = np.flatnonzero((hits[:T] == 1) & (det_of < 0))
                free = np.flatnonzero(~taken)
                if young.shape[0] and free.shape[0]:
                    cost = np.full((young.shape[0], free.shape[0]), 1e12)
                    allowed = np.zeros((young.shape[0], free.shape[0]), np.bool_)
                    for r in range(young.shape[0]):
                        k = young[r]
                        reach = young_speed[cls[k]] * (now - updated[k])
                        for q in range(free.shape[0]):
                            b = free[q]
                            d = np.sqrt((x[k, 0] - c[b, 0]) ** 2 + (x[k, 1] - c[b, 1]) ** 2 + (x[k, 2] - c[b, 2]) ** 2)  # fmt: skip
                            if dcl[b] == cls[k] and d <= reach:
                                allowed[r, q] = True
                                cost[r, q] = d
                    if allowed.any():
                        assigned = hungarian(cost)
                        for r in range(young.shape[0]):
                            q = assigned[r]
                            if q >= 0 and allowed[r, q]:
                                k, b = young[r], free[q]
                                det_of[k] = b
                                one = _iou_pairs(x[k : k + 1, :3].copy(), mean_size[k : k + 1], yaw[k : k + 1].copy(), c[b : b + 1], s[b : b + 1], yw[b : b + 1])  # fmt: skip
                                iou_of[k] = one[0]
        for k in range(T):  # update (Eq. 14-16, Joseph form)
            b = det_of[k]
            if b < 0:
                continue
            sigma2 = meas_std[cls[k]] ** 2
            second = hits[k] == 1
            first = x[k, :3].copy()
            _kalman_update(x[k], P[k], c[b], sigma2)
            Pk = P[k]
            if young_on and second:  # two-point start
                gap = now - updated[k]
                if gap > 0:
                    x[k, :3] = c[b]
                    Pk[:] = 0.0
                    for r in range(3):
                        x[k, r + 3] = (c[b, r] - first[r]) / gap
                        Pk[r, r] = sigma2
                        Pk[r, r + 3] = Pk[r + 3, r] = sigma2 / gap
                        Pk[r + 3, r + 3] = 2 * sigma2 / gap**2
            updated[k] = now
            size_sum[k] += s[b]
            yaw[k] = yw[b]
            hits[k] += 1
            det_track[lo + b] = ids[k]
        live = 0
        for k in range(T):  # misses, and the tracks kept (in order)
            matched[k] = det_of[k] >= 0
            misses[k] = 0 if matched[k] else misses[k] + 1
            if misses[k] < max_misses:
                if live != k:
                    ids[live], cls[live], x[live], P[live] = ids[k], cls[k], x[k], P[k]
                    size_sum[live], yaw[live], hits[live] = size_sum[k], yaw[k], hits[k]
                    misses[live], matched[live], updated[live] = misses[k], matched[k], updated[k]
                live += 1
        T = live
        for b in range(n_det):  # new tracks from the unmatched detections
            if det_track[lo + b] >= 0:
                continue
            ids[T], cls[T] = next_id, dcl[b]
            x[T] = 0.0
            x[T, :3] = c[b]
            P[T] = 0.0
            for r in range(3):
                P[T, r, r] = meas_std[dcl[b]] ** 2
                P[T, r + 3, r + 3] = init_vel_std[dcl[b]] ** 2
            size_sum[T], yaw[T] = s[b], yw[b]
            hits[T], misses[T], matched[T], updated[T] = 1, 0, True, now
            det_track[lo + b] = next_id
            next_id += 1
            T += 1
        for k in range(T):
            o_frame[rows], o_id[rows], o_cls[rows] = f, ids[k], cls[k]
            o_x[rows] = x[k]
            o_size[rows] = size_sum[k] / max(hits[k], 1)
            o_yaw[rows], o_hits[rows], o_misses[rows], o_matched[rows] = yaw[k], hits[k], misses[k], matched[k]  # fmt: skip
            rows += 1
    return (o_frame[:rows], o_id[:rows], o_cls[:rows], o_x[:rows], o_size[:rows], o_yaw[:rows],
            o_hits[:rows], o_misses[:rows], o_matched[:rows], det_track)  # fmt: skip
