"""COCO box evaluation, identical to pycocotools' COCOeval (iouType "bbox") on the same input.

The rules are pycocotools', reproduced operation for operation so the numbers agree to the
last digit:

- ground truth per (image, category) in file order; a ground truth is ignored when it is a
  crowd region (``iscrowd``; pycocotools overwrites any ``ignore`` field with it) or its
  ``area`` (the file's field, not the box) lies outside the area range;
- detections per (image, category) sorted by score (stable), the first ``max_dets[-1]`` kept;
  box IoU as maskUtils.iou (for crowd regions the union is the detection's area);
- greedy matching per IoU threshold: each detection, in score order, takes the unmatched
  non-ignored ground truth of highest IoU >= min(t, 1 - 1e-10), ties to the later one, and
  only when there is none an ignored one (crowd regions can take several detections);
  unmatched detections outside the area range are ignored;
- precision at 101 recall points from the running max of precision, recall at the last
  detection; summary numbers are means over entries > -1.

Written by hand (pycocotools is the test oracle, not a dependency): the matching is
vectorised over images, categories, area ranges and thresholds at once, which is what makes
it faster than pycocotools and faster-coco-eval on large sets (see benchmarks/).

Rules for input pycocotools leaves undefined or gets wrong: a detection on an image the
ground truth does not list is an error (pycocotools asserts); a detection of a category the
ground truth does not list is an error unless ``unknown_categories="drop"`` (pycocotools
drops it silently); NaN scores and negative sizes are rejected by the readers. Ground-truth
ids are not used for matching (pycocotools treats an annotation id 0 as "unmatched", a bug
we do not copy; with positive ids the results are the same).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from workbench.structs import CocoDataset

STAT_NAMES = (
    "AP",
    "AP50",
    "AP75",
    "APs",
    "APm",
    "APl",
    "AR1",
    "AR10",
    "AR100",
    "ARs",
    "ARm",
    "ARl",
)


def _default_iou_thresholds() -> tuple[float, ...]:
    return tuple(
        np.linspace(0.5, 0.95, int(np.round((0.95 - 0.5) / 0.05)) + 1, endpoint=True).tolist()
    )


def _default_recall_thresholds() -> tuple[float, ...]:
    return tuple(
        np.linspace(0.0, 1.00, int(np.round((1.00 - 0.0) / 0.01)) + 1, endpoint=True).tolist()
    )


@dataclass(frozen=True)
class CocoEvalConfig:
    """pycocotools' Params for iouType "bbox"."""

    iou_thresholds: tuple[float, ...] = field(default_factory=_default_iou_thresholds)
    recall_thresholds: tuple[float, ...] = field(default_factory=_default_recall_thresholds)
    max_dets: tuple[int, ...] = (1, 10, 100)
    area_ranges: tuple[tuple[float, float], ...] = (
        (0.0, 1e10),
        (0.0, 32.0**2),
        (32.0**2, 96.0**2),
        (96.0**2, 1e10),
    )
    area_labels: tuple[str, ...] = ("all", "small", "medium", "large")
    unknown_categories: str = "error"  # or "drop", as pycocotools does silently
    # pycocotools overwrites a ground truth's "ignore" with "iscrowd"; True honours it too.
    use_ignore_flag: bool = False

    def __post_init__(self) -> None:
        if len(self.area_ranges) != len(self.area_labels):
            raise ValueError("CocoEvalConfig: area_ranges and area_labels differ in length")
        if not self.max_dets or any(m <= 0 for m in self.max_dets):
            raise ValueError("CocoEvalConfig: max_dets must be positive")
        if self.unknown_categories not in ("error", "drop"):
            raise ValueError("CocoEvalConfig.unknown_categories must be 'error' or 'drop'")


@dataclass(frozen=True)
class CocoEvalResult:
    """COCO evaluation: the 12 summary numbers (``stats``) and the full precision / recall / score
    arrays, as pycocotools computes them."""

    stats: dict[str, float]  # the 12 summary numbers under pycocotools' names
    precision: np.ndarray  # (T, R, K, A, M), -1 where undefined
    recall: np.ndarray  # (T, K, A, M)
    scores: np.ndarray  # (T, R, K, A, M)
    category_ids: tuple[int, ...]
    category_names: tuple[str, ...]
    config: CocoEvalConfig

    def per_class(self) -> pd.DataFrame:
        """AP, AP50, AP75 and AR100 per category (area "all", max_dets[-1])."""
        rows = []
        thr = np.asarray(self.config.iou_thresholds)
        for k, (cid, name) in enumerate(zip(self.category_ids, self.category_names, strict=True)):
            p = self.precision[:, :, k, 0, -1]
            r = self.recall[:, k, 0, -1]
            row = {"category_id": cid, "class": name, "AP": _mean_valid(p), "AR": _mean_valid(r)}
            for t, label in ((0.5, "AP50"), (0.75, "AP75")):
                hit = np.flatnonzero(np.isclose(thr, t))
                row[label] = _mean_valid(p[hit]) if len(hit) else -1.0
            rows.append(row)
        return pd.DataFrame(rows, columns=["category_id", "class", "AP", "AP50", "AP75", "AR"])

    def pr_curves(self, iou_threshold: float = 0.5) -> pd.DataFrame:
        """Interpolated precision at the recall thresholds, per category (long table)."""
        thr = np.asarray(self.config.iou_thresholds)
        hit = np.flatnonzero(np.isclose(thr, iou_threshold))
        if not len(hit):
            raise ValueError(
                f"iou_threshold {iou_threshold} is not one of {self.config.iou_thresholds}"
            )
        rec = np.asarray(self.config.recall_thresholds)
        frames = []
        for k, name in enumerate(self.category_names):
            prec = self.precision[hit[0], :, k, 0, -1]
            if np.all(prec < 0):
                continue
            frames.append(
                pd.DataFrame(
                    {
                        "class": name,
                        "iou_threshold": iou_threshold,
                        "recall": rec,
                        "precision": prec,
                    }
                )
            )
        return (
            pd.concat(frames, ignore_index=True)
            if frames
            else pd.DataFrame(columns=["class", "iou_threshold", "recall", "precision"])
        )

    def summary_table(self) -> pd.DataFrame:
        """The 12 numbers as a table (name, value), in pycocotools' order."""
        return pd.DataFrame({"metric": list(self.stats), "value": list(self.stats.values())})


def _mean_valid(values: np.ndarray) -> float:
    valid = values[values > -1]
    return -1.0 if len(valid) == 0 else float(np.mean(valid))


def _box_iou_pairs(det: np.ndarray, gt: np.ndarray, crowd: np.ndarray) -> np.ndarray:
    """maskUtils' bbIou on broadcast arrays: det (..., 4) and gt (..., 4) as x, y, w, h."""
    dx, dy, dw, dh = (det[..., i] for i in range(4))
    gx, gy, gw, gh = (gt[..., i] for i in range(4))
    w = np.minimum(dw + dx, gw + gx) - np.maximum(dx, gx)
    h = np.minimum(dh + dy, gh + gy) - np.maximum(dy, gy)
    inter = w * h
    da = dw * dh
    ga = gw * gh
    union = np.where(crowd, da, da + ga - inter)
    ok = (w > 0) & (h > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, inter / np.where(ok, union, 1.0), 0.0)


@dataclass
class _Groups:
    """Per (image, category) group: ground truth and detections as padded arrays."""

    gt_box: np.ndarray  # (B, G, 4)
    gt_area: np.ndarray  # (B, G)
    gt_crowd: np.ndarray  # (B, G) bool
    gt_flagged: np.ndarray  # (B, G) bool, ignored whatever the area
    gt_valid: np.ndarray  # (B, G) bool
    det_box: np.ndarray  # (B, D, 4)
    det_valid: np.ndarray  # (B, D) bool


def _match_bucket(groups: _Groups, iou_thr: np.ndarray, area_ranges: np.ndarray):
    """Greedy matching for a bucket of groups, all area ranges and thresholds at once.

    Returns matched (A, T, B, D) bool and matched_ignored (A, T, B, D) bool.
    """
    B, G = groups.gt_area.shape
    D = groups.det_box.shape[1]
    A, T = len(area_ranges), len(iou_thr)
    iou = _box_iou_pairs(
        groups.det_box[:, :, None, :], groups.gt_box[:, None, :, :], groups.gt_crowd[:, None, :]
    )
    area = groups.gt_area
    gt_ignore = (
        groups.gt_flagged[None]
        | (area[None] < area_ranges[:, 0, None, None])
        | (area[None] > area_ranges[:, 1, None, None])
    )
    taken = np.zeros((A, T, B, G), dtype=bool)
    matched = np.zeros((A, T, B, D), dtype=bool)
    matched_ignored = np.zeros((A, T, B, D), dtype=bool)
    thr = np.minimum(iou_thr, 1 - 1e-10)[None, :, None, None]
    reversed_index = G - 1
    ign = gt_ignore[:, None, :, :]  # (A, 1, B, G)
    usable_gt = groups.gt_valid[None, None]
    crowd = groups.gt_crowd[None, None]
    for r in range(D):
        active = groups.det_valid[:, r]
        if not active.any():
            continue
        iou_r = iou[:, r, :][None, None]  # (1, 1, B, G)
        ok = usable_gt & (~taken | crowd) & (iou_r >= thr) & active[None, None, :, None]
        choice = np.full((A, T, B), -1, dtype=np.int64)
        for subset in (~ign, ign):
            cand = ok & subset
            has = cand.any(axis=-1) & (choice < 0)
            if not has.any():
                continue
            value = np.where(cand, iou_r, -np.inf)
            # Highest IoU, ties to the later ground truth (pycocotools' `<` comparison).
            last = reversed_index - np.argmax(value[..., ::-1], axis=-1)
            choice = np.where(has, last, choice)
        hit = choice >= 0
        if not hit.any():
            continue
        a_idx, t_idx, b_idx = np.nonzero(hit)
        g_idx = choice[hit]
        taken[a_idx, t_idx, b_idx, g_idx] = True
        matched[a_idx, t_idx, b_idx, r] = True
        matched_ignored[a_idx, t_idx, b_idx, r] = gt_ignore[a_idx, b_idx, g_idx]
    return matched, matched_ignored


def _flat_positions(index_lists: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenated indices with their (group, position) in a padded array."""
    lengths = np.array([len(i) for i in index_lists], dtype=np.int64)
    flat = np.concatenate(index_lists) if index_lists else np.zeros(0, np.int64)
    group = np.repeat(np.arange(len(index_lists)), lengths)
    starts = np.repeat(np.cumsum(lengths) - lengths, lengths)
    return flat, group, np.arange(len(flat)) - starts


def _pad_groups(
    gt_index: list[np.ndarray], det_index: list[np.ndarray], gt: dict, det: dict
) -> _Groups:
    B = len(gt_index)
    G = max(1, max(len(g) for g in gt_index))
    D = max(1, max(len(d) for d in det_index))
    out = _Groups(
        gt_box=np.zeros((B, G, 4)),
        gt_area=np.zeros((B, G)),
        gt_crowd=np.zeros((B, G), bool),
        gt_flagged=np.zeros((B, G), bool),
        gt_valid=np.zeros((B, G), bool),
        det_box=np.zeros((B, D, 4)),
        det_valid=np.zeros((B, D), bool),
    )
    flat, b, pos = _flat_positions(gt_index)
    out.gt_box[b, pos] = gt["box"][flat]
    out.gt_area[b, pos] = gt["area"][flat]
    out.gt_crowd[b, pos] = gt["crowd"][flat]
    out.gt_flagged[b, pos] = gt["flagged"][flat]
    out.gt_valid[b, pos] = True
    flat, b, pos = _flat_positions(det_index)
    out.det_box[b, pos] = det["box"][flat]
    out.det_valid[b, pos] = True
    return out


def evaluate_coco(
    gt: CocoDataset, results: pd.DataFrame, config: CocoEvalConfig | None = None
) -> CocoEvalResult:
    """COCO bbox evaluation of ``results`` (image_id, category_id, x, y, w, h, score)."""
    config = config or CocoEvalConfig()
    iou_thr = np.asarray(config.iou_thresholds, dtype=np.float64)
    rec_thr = np.asarray(config.recall_thresholds, dtype=np.float64)
    area_ranges = np.asarray(config.area_ranges, dtype=np.float64)
    max_dets = list(config.max_dets)
    T, R, A, M = len(iou_thr), len(rec_thr), len(area_ranges), len(max_dets)

    image_ids = np.sort(gt.images["id"].to_numpy(np.int64))
    cats = gt.categories.sort_values("id", kind="stable")
    category_ids = cats["id"].to_numpy(np.int64)
    K = len(category_ids)
    image_pos = {int(i): n for n, i in enumerate(image_ids)}
    cat_pos = {int(c): n for n, c in enumerate(category_ids)}

    results = results.reset_index(drop=True)
    unknown_images = ~results["image_id"].isin(image_pos)
    if unknown_images.any():
        bad = int(results.loc[unknown_images, "image_id"].iloc[0])
        raise ValueError(f"detection for image_id {bad}, which the ground truth does not have")
    unknown_cats = ~results["category_id"].isin(cat_pos)
    if unknown_cats.any():
        if config.unknown_categories == "error":
            bad = int(results.loc[unknown_cats, "category_id"].iloc[0])
            raise ValueError(
                f"detection of category_id {bad}, which the ground truth does not have"
            )
        results = results[~unknown_cats].reset_index(drop=True)

    ann = gt.annotations.reset_index(drop=True)
    gt_img = ann["image_id"].map(image_pos).to_numpy(np.int64)
    gt_cat = ann["category_id"].map(cat_pos).to_numpy(np.int64)
    gt_arr = {
        "box": ann[["x", "y", "w", "h"]].to_numpy(np.float64),
        "area": ann["area"].to_numpy(np.float64),
        "crowd": ann["iscrowd"].to_numpy().astype(bool),
    }
    gt_arr["flagged"] = gt_arr["crowd"].copy()
    if config.use_ignore_flag and "ignore" in ann.columns:
        gt_arr["flagged"] |= ann["ignore"].to_numpy().astype(bool)
    det_img = results["image_id"].map(image_pos).to_numpy(np.int64)
    det_cat = results["category_id"].map(cat_pos).to_numpy(np.int64)
    det_score = results["score"].to_numpy(np.float64)
    det_arr = {"box": results[["x", "y", "w", "h"]].to_numpy(np.float64)}
    det_area = det_arr["box"][:, 2] * det_arr["box"][:, 3]

    # Ground truth grouped by (image, category) in file order.
    n_img = len(image_ids)
    gt_key = gt_cat * n_img + gt_img
    gt_order = np.argsort(gt_key, kind="stable")
    # Detections grouped likewise, by score (stable) within a group, capped at max_dets[-1].
    det_key = det_cat * n_img + det_img
    det_order = np.lexsort((-det_score, det_key))
    det_sorted_key = det_key[det_order]
    starts = np.searchsorted(det_sorted_key, det_sorted_key, side="left")
    det_rank_sorted = np.arange(len(det_order)) - starts
    keep = det_rank_sorted < max_dets[-1]
    det_order, det_rank_sorted, det_sorted_key = (
        det_order[keep],
        det_rank_sorted[keep],
        det_sorted_key[keep],
    )
    det_rank = np.full(len(det_score), -1, np.int64)
    det_rank[det_order] = det_rank_sorted

    # Groups as runs of the sorted orders: (key, first, count) per (category, image).
    g_keys, g_first, g_count = np.unique(gt_key[gt_order], return_index=True, return_counts=True)
    d_keys, d_first, d_count = np.unique(det_sorted_key, return_index=True, return_counts=True)
    _, g_at, d_at = np.intersect1d(g_keys, d_keys, assume_unique=True, return_indices=True)

    # Per detection, per area range and threshold: matched and matched-to-ignored.
    det_matched = np.zeros((A, T, len(det_score)), dtype=bool)
    det_matched_ignored = np.zeros((A, T, len(det_score)), dtype=bool)
    # Buckets of similar ground-truth and detection counts keep the padding small; the
    # groups of both kinds are matched bucket by bucket (each detection's flags are its own,
    # so the order of the buckets does not matter).
    g_bucket = np.where(g_count[g_at] > 1, np.ceil(np.log2(np.maximum(g_count[g_at], 1))), 0)
    d_bucket = np.where(d_count[d_at] > 1, np.ceil(np.log2(np.maximum(d_count[d_at], 1))), 0)
    bucket = g_bucket.astype(np.int64) * 64 + d_bucket.astype(np.int64)
    by_bucket = np.argsort(bucket, kind="stable")
    cuts = np.flatnonzero(np.diff(bucket[by_bucket])) + 1
    for members in np.split(by_bucket, cuts) if len(by_bucket) else []:
        for start in range(0, len(members), 4096):
            chunk = members[start : start + 4096]
            gs, gc = g_first[g_at[chunk]].tolist(), g_count[g_at[chunk]].tolist()
            ds, dc = d_first[d_at[chunk]].tolist(), d_count[d_at[chunk]].tolist()
            gi = [gt_order[a : a + n] for a, n in zip(gs, gc, strict=True)]
            di = [det_order[a : a + n] for a, n in zip(ds, dc, strict=True)]
            groups = _pad_groups(gi, di, gt_arr, det_arr)
            matched, matched_ignored = _match_bucket(groups, iou_thr, area_ranges)
            flat, b, pos = _flat_positions(di)
            det_matched[:, :, flat] = matched[:, :, b, pos]
            det_matched_ignored[:, :, flat] = matched_ignored[:, :, b, pos]

    out_of_range = (det_area[None] < area_ranges[:, 0, None]) | (
        det_area[None] > area_ranges[:, 1, None]
    )  # (A, N)
    det_ignored = det_matched_ignored | (~det_matched & out_of_range[:, None, :])
    gt_area_ignored = (gt_arr["area"][None] < area_ranges[:, 0, None]) | (
        gt_arr["area"][None] > area_ranges[:, 1, None]
    )
    gt_counted = ~(gt_arr["flagged"][None] | gt_area_ignored)  # (A, n_gt)

    precision = -np.ones((T, R, K, A, M))
    recall = -np.ones((T, K, A, M))
    scores = -np.ones((T, R, K, A, M))
    kept = det_rank >= 0
    categories_present = set((np.concatenate([g_keys, d_keys]) // n_img).tolist())
    for k in range(K):
        if k not in categories_present:
            continue
        gt_k = gt_cat == k
        det_k = np.flatnonzero(kept & (det_cat == k))
        # pycocotools concatenates images in id order, each by rank, then sorts stably by
        # score. Sorted once: the detections within a smaller max_det keep that order.
        ranked = det_k[np.lexsort((det_rank[det_k], det_img[det_k]))]
        ranked = ranked[np.argsort(-det_score[ranked], kind="mergesort")]
        selections = [ranked[det_rank[ranked] < max_det] for max_det in max_dets]
        for a in range(A):
            npig = int(np.count_nonzero(gt_counted[a, gt_k]))
            if npig == 0:
                continue
            for m, sel in enumerate(selections):
                score_sorted = det_score[sel]
                dtm = det_matched[a][:, sel]
                dtig = det_ignored[a][:, sel]
                tps = dtm & ~dtig
                fps = ~dtm & ~dtig
                tp_sum = np.cumsum(tps, axis=1).astype(dtype=float)
                fp_sum = np.cumsum(fps, axis=1).astype(dtype=float)
                nd = len(sel)
                for t in range(T):
                    tp, fp = tp_sum[t], fp_sum[t]
                    rc = tp / npig
                    pr = tp / (fp + tp + np.spacing(1))
                    recall[t, k, a, m] = rc[-1] if nd else 0
                    q = np.zeros(R)
                    ss = np.zeros(R)
                    if nd:
                        pr = np.maximum.accumulate(pr[::-1])[::-1]
                        inds = np.searchsorted(rc, rec_thr, side="left")
                        valid = inds < nd
                        q[valid] = pr[inds[valid]]
                        ss[valid] = score_sorted[inds[valid]]
                        # pycocotools stops at the first recall threshold beyond the curve.
                        if not valid.all():
                            stop = int(np.argmin(valid))
                            q[stop:] = 0
                            ss[stop:] = 0
                    precision[t, :, k, a, m] = q
                    scores[t, :, k, a, m] = ss
    stats = _summarize(precision, recall, config)
    return CocoEvalResult(
        stats,
        precision,
        recall,
        scores,
        tuple(int(c) for c in category_ids),
        tuple(cats["name"].astype(str)),
        config,
    )


def _summarize(
    precision: np.ndarray, recall: np.ndarray, config: CocoEvalConfig
) -> dict[str, float]:
    """pycocotools' summarize(): the 12 numbers."""
    iou_thr = np.asarray(config.iou_thresholds)
    labels = list(config.area_labels)
    max_dets = list(config.max_dets)

    def one(ap: bool, iou: float | None = None, area: str = "all", max_det: int = 100) -> float:
        aind = [i for i, lab in enumerate(labels) if lab == area]
        mind = [i for i, m in enumerate(max_dets) if m == max_det]
        if ap:
            s = precision
            if iou is not None:
                s = s[np.where(iou == iou_thr)[0]]
            s = s[:, :, :, aind, mind]
        else:
            s = recall
            if iou is not None:
                s = s[np.where(iou == iou_thr)[0]]
            s = s[:, :, aind, mind]
        return -1.0 if len(s[s > -1]) == 0 else float(np.mean(s[s > -1]))

    last = max_dets[-1]
    values = [
        one(True, max_det=last),
        one(True, 0.5, max_det=last),
        one(True, 0.75, max_det=last),
        one(True, area="small", max_det=last),
        one(True, area="medium", max_det=last),
        one(True, area="large", max_det=last),
        one(False, max_det=max_dets[0]),
        one(False, max_det=max_dets[1] if len(max_dets) > 1 else last),
        one(False, max_det=last),
        one(False, area="small", max_det=last),
        one(False, area="medium", max_det=last),
        one(False, area="large", max_det=last),
    ]
    return dict(zip(STAT_NAMES, values, strict=True))
