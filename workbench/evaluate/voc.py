"""PASCAL VOC average precision, as the VOC devkit's voc_eval.py computes it.

Per class, detections of all images sorted by score; each takes the ground truth of highest
IoU in its image; above the threshold (strictly) it is a true positive if that ground truth
is not yet taken, a false positive if it is (no fall-back to the second best), and neither
if the ground truth is "difficult"; at or below the threshold it is a false positive.
Precision is tp / max(tp + fp, eps), recall tp / (non-difficult ground truth).

AP variants: ``voc07`` (11-point: mean over recall 0, 0.1, ..., 1 of the highest precision
at recall >= r) and ``voc`` (all-point: area under the monotone precision envelope, VOC 2010+).
``mean_ap_over_thresholds`` gives the mAP over an IoU list, as the coral paper's 0.2..0.8.

Deviations, documented: score ties keep input order (a stable sort; the devkit's quicksort
order is unspecified); boxes are continuous (area = (x2 - x1)(y2 - y1)) unless
``plus_one=True`` reproduces the devkit's +1 pixel areas; a class without ground truth gets
AP NaN and note "no ground truth", and is left out of the mean; a detection on an image
without ground truth of its class is a false positive (the devkit would fail on it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

GT_COLUMNS = ("image_id", "class", "x1", "y1", "x2", "y2")
DET_COLUMNS = ("image_id", "class", "score", "x1", "y1", "x2", "y2")


def voc_ap(recall: np.ndarray, precision: np.ndarray, use_07_metric: bool = False) -> float:
    """The devkit's voc_ap: 11-point (VOC 2007) or all-point interpolated AP."""
    recall = np.asarray(recall, dtype=np.float64)
    precision = np.asarray(precision, dtype=np.float64)
    if use_07_metric:
        ap = 0.0
        for t in np.arange(0.0, 1.1, 0.1):
            p = 0.0 if np.sum(recall >= t) == 0 else float(np.max(precision[recall >= t]))
            ap += p / 11.0
        return ap
    mrec = np.concatenate(([0.0], recall, [1.0]))
    mpre = np.concatenate(([0.0], precision, [0.0]))
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    i = np.where(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[i + 1] - mrec[i]) * mpre[i + 1]))


def _check_table(table: pd.DataFrame, columns: tuple[str, ...], name: str) -> None:
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise ValueError(f"{name}: missing columns {missing}")
    boxes = table[["x1", "y1", "x2", "y2"]].to_numpy(np.float64)
    if not np.all(np.isfinite(boxes)):
        raise ValueError(
            f"{name}: row {int(np.flatnonzero(~np.isfinite(boxes).all(1))[0])} has a non-finite box"
        )
    bad = (boxes[:, 2] < boxes[:, 0]) | (boxes[:, 3] < boxes[:, 1])
    if bad.any():
        raise ValueError(f"{name}: row {int(np.flatnonzero(bad)[0])} has x2 < x1 or y2 < y1")
    if "score" in columns and not np.all(np.isfinite(table["score"].to_numpy(np.float64))):
        raise ValueError(
            f"{name}: non-finite score in row {int(np.flatnonzero(~np.isfinite(table['score'].to_numpy(float)))[0])}"
        )


def _overlaps(box: np.ndarray, gts: np.ndarray, plus_one: bool) -> np.ndarray:
    one = 1.0 if plus_one else 0.0
    iw = np.maximum(np.minimum(gts[:, 2], box[2]) - np.maximum(gts[:, 0], box[0]) + one, 0.0)
    ih = np.maximum(np.minimum(gts[:, 3], box[3]) - np.maximum(gts[:, 1], box[1]) + one, 0.0)
    inter = iw * ih
    union = (
        (box[2] - box[0] + one) * (box[3] - box[1] + one)
        + (gts[:, 2] - gts[:, 0] + one) * (gts[:, 3] - gts[:, 1] + one)
        - inter
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


@dataclass(frozen=True)
class ClassCurve:
    """Per-detection outcome in score order, with the cumulative curve."""

    score: np.ndarray
    tp: np.ndarray
    fp: np.ndarray
    recall: np.ndarray
    precision: np.ndarray
    n_gt: int


def match_class(
    gt: pd.DataFrame, det: pd.DataFrame, iou_threshold: float, plus_one: bool = False
) -> ClassCurve:
    """Greedy VOC matching of one class's detections; both tables hold one class only."""
    gt_by_image: dict = {}
    difficult = (
        gt["difficult"].to_numpy(bool) if "difficult" in gt.columns else np.zeros(len(gt), bool)
    )
    boxes = gt[["x1", "y1", "x2", "y2"]].to_numpy(np.float64)
    for image, idx in gt.groupby("image_id", sort=False).indices.items():
        gt_by_image[image] = (boxes[idx], difficult[idx], np.zeros(len(idx), bool))
    n_gt = int((~difficult).sum())
    order = np.argsort(-det["score"].to_numpy(np.float64), kind="mergesort")
    det_boxes = det[["x1", "y1", "x2", "y2"]].to_numpy(np.float64)[order]
    det_images = det["image_id"].to_numpy()[order]
    scores = det["score"].to_numpy(np.float64)[order]
    tp = np.zeros(len(order))
    fp = np.zeros(len(order))
    for d in range(len(order)):
        entry = gt_by_image.get(det_images[d])
        if entry is None or len(entry[0]) == 0:
            fp[d] = 1
            continue
        g_boxes, g_difficult, taken = entry
        overlaps = _overlaps(det_boxes[d], g_boxes, plus_one)
        j = int(np.argmax(overlaps))
        if overlaps[j] > iou_threshold:
            if not g_difficult[j]:
                if not taken[j]:
                    tp[d] = 1
                    taken[j] = True
                else:
                    fp[d] = 1
        else:
            fp[d] = 1
    tp_sum, fp_sum = np.cumsum(tp), np.cumsum(fp)
    recall = tp_sum / n_gt if n_gt else np.full(len(tp), np.nan)
    precision = tp_sum / np.maximum(tp_sum + fp_sum, np.finfo(np.float64).eps)
    return ClassCurve(scores, tp, fp, recall, precision, n_gt)


@dataclass(frozen=True)
class VocResult:
    """VOC AP per class (``per_class``) with the precision-recall points."""

    per_class: pd.DataFrame  # class, ap, n_gt, n_det, tp, fp, note
    curves: dict[str, ClassCurve]
    metric: str
    iou_threshold: float

    @property
    def mean_ap(self) -> float:
        values = self.per_class["ap"].dropna()
        return float(values.mean()) if len(values) else float("nan")

    def pr_curves(self) -> pd.DataFrame:
        """The precision-recall curve of each class as one long table (class, recall, precision)."""
        frames = [
            pd.DataFrame(
                {
                    "class": name,
                    "iou_threshold": self.iou_threshold,
                    "recall": c.recall,
                    "precision": c.precision,
                }
            )
            for name, c in self.curves.items()
            if c.n_gt
        ]
        return (
            pd.concat(frames, ignore_index=True)
            if frames
            else pd.DataFrame(columns=["class", "iou_threshold", "recall", "precision"])
        )


def evaluate_voc(
    gt: pd.DataFrame,
    det: pd.DataFrame,
    iou_threshold: float = 0.5,
    metric: str = "voc07",
    plus_one: bool = False,
) -> VocResult:
    """VOC AP per class. gt: GT_COLUMNS (+ optional bool ``difficult``); det: DET_COLUMNS."""
    if metric not in ("voc07", "voc"):
        raise ValueError(f"metric must be 'voc07' or 'voc', got {metric!r}")
    _check_table(gt, GT_COLUMNS, "ground truth")
    _check_table(det, DET_COLUMNS, "detections")
    classes = sorted(set(gt["class"]) | set(det["class"]), key=str)
    rows, curves = [], {}
    for name in classes:
        curve = match_class(
            gt[gt["class"] == name], det[det["class"] == name], iou_threshold, plus_one
        )
        curves[name] = curve
        if curve.n_gt == 0:
            ap, note = float("nan"), "no ground truth"
        else:
            ap, note = voc_ap(curve.recall, curve.precision, metric == "voc07"), ""
        rows.append(
            {
                "class": name,
                "ap": ap,
                "n_gt": curve.n_gt,
                "n_det": len(curve.tp),
                "tp": int(curve.tp.sum()),
                "fp": int(curve.fp.sum()),
                "note": note,
            }
        )
    return VocResult(
        pd.DataFrame(rows, columns=["class", "ap", "n_gt", "n_det", "tp", "fp", "note"]),
        curves,
        metric,
        iou_threshold,
    )


def mean_ap_over_thresholds(
    gt: pd.DataFrame,
    det: pd.DataFrame,
    thresholds: tuple[float, ...] = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8),
    metric: str = "voc07",
    plus_one: bool = False,
) -> pd.DataFrame:
    """AP per class at each IoU threshold plus their mean: a table with one row per class
    (and a final "mAP" row), columns AP@t for each threshold and "mean"."""
    table = None
    for t in thresholds:
        result = evaluate_voc(gt, det, t, metric, plus_one)
        col = result.per_class.set_index("class")["ap"].rename(f"AP@{t:g}")
        table = col.to_frame() if table is None else table.join(col)
    table["mean"] = table.mean(axis=1, skipna=False)
    overall = table.mean(axis=0, skipna=True).rename("mAP")
    return pd.concat([table, overall.to_frame().T]).rename_axis("class").reset_index()


def mark_ignored(
    gt: pd.DataFrame,
    min_visibility: float | None = None,
    area_range: tuple[float, float] | None = None,
    visibility_column: str = "visibility",
) -> pd.DataFrame:
    """Flag ground truth that evaluation should ignore (``difficult`` = neither TP nor FP)
    rather than drop, with the reason in ``ignore_reason``: already difficult, visibility
    below ``min_visibility`` (a fraction in [0, 1]), or box area outside ``area_range``."""
    out = gt.copy()
    difficult = (
        out["difficult"].to_numpy(bool) if "difficult" in out.columns else np.zeros(len(out), bool)
    )
    reason = np.where(difficult, "difficult", "")
    if min_visibility is not None:
        if visibility_column not in out.columns:
            raise ValueError(f"mark_ignored: no {visibility_column!r} column for min_visibility")
        low = out[visibility_column].to_numpy(np.float64) < min_visibility
        reason = np.where(low & (reason == ""), f"visibility < {min_visibility:g}", reason)
        difficult = difficult | low
    if area_range is not None:
        area = (out["x2"] - out["x1"]).to_numpy(np.float64) * (out["y2"] - out["y1"]).to_numpy(
            np.float64
        )
        outside = (area < area_range[0]) | (area > area_range[1])
        reason = np.where(
            outside & (reason == ""), f"area outside [{area_range[0]:g}, {area_range[1]:g}]", reason
        )
        difficult = difficult | outside
    out["difficult"] = difficult
    out["ignore_reason"] = reason
    return out
