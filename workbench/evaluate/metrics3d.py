"""3D and pose metrics of the source papers.

- ``evaluate_3d``: AP at IoU_vol thresholds (0.25, 0.5) with the exact oriented 3D IoU,
  greedy VOC-style matching per scene and class (coral paper, section 5).
- ``scene_precision_recall``: one-to-one matching of reconstructed objects to the truth at
  IoU_vol > threshold (Hungarian, scipy), precision / recall / F1 per class and overall
  (worksite paper, Table 4).
- ``orientation_score`` OS = mean((1 + cos dtheta) / 2) and ``orientation_error`` =
  arccos(2 OS - 1); ``mse_dimensions`` / ``mse_translation`` = mean of the per-object mean
  squared component error (ship thesis, Eq. 4.8-4.9).
- ``keypoint_accuracy``: fraction of objects whose mean 2D error over their keypoints is
  below a threshold (5 px), and ``mean_reprojection_error`` (localisation thesis, section 5).
- ``pose_errors``: rotation angle and translation distance between poses.

Symmetry: a box as a set is unchanged by half turns, so IoU-based matching needs no
symmetry handling. Orientation and corner-order metrics take ``symmetry`` (1, 2, 4 or
"continuous") about the up axis: yaw differences are taken modulo 2 pi / n, and corner
errors are the minimum over the corner orders of the equivalent boxes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from workbench.box_table import boxes_from_table
from workbench.boxes import iou_3d_matrix
from workbench.evaluate.voc import voc_ap

# Corner permutations of the docs/architecture.md order under turns about the box's z axis.
_HALF_TURN = np.array([2, 3, 0, 1, 6, 7, 4, 5, 8])
_QUARTER_TURN = np.array([1, 2, 3, 0, 5, 6, 7, 4, 8])


def _symmetry_order(symmetry) -> int | None:
    if symmetry == "continuous":
        return None
    n = int(symmetry)
    if n not in (1, 2, 4):
        raise ValueError(f"symmetry must be 1, 2, 4 or 'continuous', got {symmetry!r}")
    return n


def yaw_difference(yaw_pred, yaw_gt, symmetry=1) -> np.ndarray:
    """Smallest absolute yaw difference in [0, pi / n] under n-fold symmetry (0 for continuous)."""
    diff = np.asarray(yaw_pred, dtype=np.float64) - np.asarray(yaw_gt, dtype=np.float64)
    n = _symmetry_order(symmetry)
    if n is None:
        return np.zeros_like(diff)
    period = 2.0 * math.pi / n
    wrapped = np.mod(diff + period / 2.0, period) - period / 2.0
    return np.abs(wrapped)


def orientation_score(yaw_pred, yaw_gt, symmetry=1) -> float:
    """OS = mean((1 + cos dtheta) / 2) over objects; 1 is perfect."""
    d = yaw_difference(yaw_pred, yaw_gt, symmetry)
    if d.size == 0:
        raise ValueError("orientation_score: no objects")
    return float(np.mean((1.0 + np.cos(d)) / 2.0))


def orientation_error(os_value: float) -> float:
    """The orientation error arccos(2 OS - 1), radians (the mean-cosine angle)."""
    return float(math.acos(min(1.0, max(-1.0, 2.0 * os_value - 1.0))))


def _paired(pred, gt, name: str) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim != 2 or pred.shape[1] != 3 or len(pred) == 0:
        raise ValueError(
            f"{name}: expected two (N >= 1, 3) arrays of equal shape, got {pred.shape} and {gt.shape}"
        )
    return pred, gt


def mse_dimensions(size_pred, size_gt) -> float:
    """MSE_d = mean_i (dw^2 + dh^2 + dl^2) / 3."""
    pred, gt = _paired(size_pred, size_gt, "mse_dimensions")
    return float(np.mean(np.mean((pred - gt) ** 2, axis=1)))


def mse_translation(t_pred, t_gt) -> float:
    """MSE_t = mean_i (dTx^2 + dTy^2 + dTz^2) / 3."""
    pred, gt = _paired(t_pred, t_gt, "mse_translation")
    return float(np.mean(np.mean((pred - gt) ** 2, axis=1)))


def mean_reprojection_error(pred_uv, gt_uv) -> np.ndarray:
    """(N, K, 2) predicted and true keypoints -> (N,) mean pixel distance per object."""
    pred = np.asarray(pred_uv, dtype=np.float64)
    gt = np.asarray(gt_uv, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim != 3 or pred.shape[2] != 2:
        raise ValueError(
            f"keypoints: expected two (N, K, 2) arrays of equal shape, got {pred.shape} and {gt.shape}"
        )
    if not (np.all(np.isfinite(pred)) and np.all(np.isfinite(gt))):
        raise ValueError("keypoints: non-finite coordinates")
    return np.linalg.norm(pred - gt, axis=2).mean(axis=1)


def keypoint_accuracy(pred_uv, gt_uv, threshold_px: float = 5.0, symmetry=1) -> float:
    """Fraction of objects whose mean keypoint error is below ``threshold_px``.

    With 9 control points (docs/architecture.md order) and symmetry n, each object's error is the
    minimum over the n equivalent corner orders.
    """
    errors = symmetric_control_point_error(pred_uv, gt_uv, symmetry)
    return float(np.mean(errors < threshold_px))


def symmetric_control_point_error(pred_uv, gt_uv, symmetry=1) -> np.ndarray:
    """(N,) mean keypoint error, minimised over the corner orders of equivalent boxes."""
    n = _symmetry_order(symmetry)
    if n is None:
        raise ValueError(
            "corner errors are undefined for continuous symmetry; compare centres and sizes instead"
        )
    pred = np.asarray(pred_uv, dtype=np.float64)
    best = mean_reprojection_error(pred, gt_uv)
    if n == 1:
        return best
    if pred.shape[1] != 9:
        raise ValueError(
            f"symmetry needs the 9 control points in docs/architecture.md order, got {pred.shape[1]} keypoints"
        )
    step = _HALF_TURN if n == 2 else _QUARTER_TURN
    perm = np.arange(9)
    for _ in range(n - 1):
        perm = perm[step]
        best = np.minimum(best, mean_reprojection_error(pred[:, perm], gt_uv))
    return best


def pose_errors(T_pred, T_gt) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4, 4) or (4, 4) poses -> rotation errors (radians) and translation errors (metres)."""
    P = np.asarray(T_pred, dtype=np.float64).reshape(-1, 4, 4)
    G = np.asarray(T_gt, dtype=np.float64).reshape(-1, 4, 4)
    if P.shape != G.shape:
        raise ValueError(f"pose_errors: {P.shape} vs {G.shape}")
    R = np.einsum("nji,njk->nik", P[:, :3, :3], G[:, :3, :3])
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return np.arccos(cos), np.linalg.norm(P[:, :3, 3] - G[:, :3, 3], axis=1)


# --------------------------------------------------------------------------- 3D AP


@dataclass(frozen=True)
class Eval3DResult:
    """3D AP per class and IoU_vol threshold (``per_class``) with the matched pairs."""

    per_class: pd.DataFrame  # class, iou_threshold, ap, n_gt, n_det, tp, fp
    matches: pd.DataFrame  # one row per detection and threshold: det_index, matched_gt, iou, tp

    def mean_ap(self, iou_threshold: float) -> float:
        """Mean AP over the classes with truth at one IoU_vol threshold."""
        rows = self.per_class[
            (self.per_class["iou_threshold"] == iou_threshold) & self.per_class["n_gt"].gt(0)
        ]
        return float(rows["ap"].mean()) if len(rows) else float("nan")


def evaluate_3d(
    gt: pd.DataFrame,
    det: pd.DataFrame,
    iou_thresholds: tuple[float, ...] = (0.25, 0.5),
    metric: str = "voc",
) -> Eval3DResult:
    """3D AP on box tables (workbench.box_table columns; det also has ``score``).

    Detections match within the same scene and class, greedily by score, to the truth box of
    highest 3D IoU; IoU >= threshold and not yet taken is a true positive.
    """
    if metric not in ("voc", "voc07"):
        raise ValueError(f"metric must be 'voc' or 'voc07', got {metric!r}")
    for table, name in ((gt, "ground truth"), (det, "detections")):
        missing = [c for c in ("scene", "class") if c not in table.columns]
        if missing:
            raise ValueError(f"{name}: missing columns {missing}")
    if "score" not in det.columns or not np.all(np.isfinite(det["score"].to_numpy(float))):
        raise ValueError("detections: need a finite 'score' column")
    gt = gt.reset_index(drop=True)
    det = det.reset_index(drop=True)
    gt_boxes = boxes_from_table(gt, "ground truth")
    det_boxes = boxes_from_table(det, "detections")
    rows, match_rows = [], []
    for name in sorted(set(gt["class"]) | set(det["class"]), key=str):
        g_idx = np.flatnonzero(gt["class"].to_numpy() == name)
        d_idx = np.flatnonzero(det["class"].to_numpy() == name)
        d_idx = d_idx[np.argsort(-det["score"].to_numpy(float)[d_idx], kind="mergesort")]
        ious_by_scene = {}
        for scene in set(det["scene"].to_numpy()[d_idx]):
            gs = g_idx[gt["scene"].to_numpy()[g_idx] == scene]
            ds = d_idx[det["scene"].to_numpy()[d_idx] == scene]
            ious_by_scene[scene] = (
                gs,
                ds,
                iou_3d_matrix([det_boxes[i] for i in ds], [gt_boxes[i] for i in gs]),
            )
        for t in iou_thresholds:
            taken = set()
            tp = np.zeros(len(d_idx))
            for rank, d in enumerate(d_idx):
                gs, ds, ious = ious_by_scene[det["scene"].iloc[d]]
                best, best_iou = -1, 0.0
                if len(gs):
                    row = ious[int(np.flatnonzero(ds == d)[0])]
                    j = int(np.argmax(row))
                    best, best_iou = int(gs[j]), float(row[j])
                hit = best >= 0 and best_iou >= t and best not in taken
                if hit:
                    taken.add(best)
                    tp[rank] = 1
                match_rows.append(
                    {
                        "det_index": int(d),
                        "class": name,
                        "iou_threshold": t,
                        "matched_gt": best if hit else -1,
                        "iou": best_iou,
                        "tp": bool(hit),
                    }
                )
            n_gt = len(g_idx)
            tp_sum = np.cumsum(tp)
            fp_sum = np.cumsum(1 - tp)
            if n_gt:
                recall = tp_sum / n_gt
                precision = tp_sum / np.maximum(tp_sum + fp_sum, np.finfo(np.float64).eps)
                ap = voc_ap(recall, precision, metric == "voc07")
            else:
                ap = float("nan")
            rows.append(
                {
                    "class": name,
                    "iou_threshold": t,
                    "ap": ap,
                    "n_gt": n_gt,
                    "n_det": len(d_idx),
                    "tp": int(tp.sum()),
                    "fp": int(len(d_idx) - tp.sum()),
                }
            )
    return Eval3DResult(pd.DataFrame(rows), pd.DataFrame(match_rows))


def scene_precision_recall(
    gt: pd.DataFrame,
    pred: pd.DataFrame,
    iou_threshold: float = 0.5,
    ignore: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """Per class and overall: TP / FP / FN, precision, recall, F1 of reconstructed objects.

    Within each scene and class, predictions and truth are paired one-to-one to maximise the
    summed IoU over pairs with IoU > threshold (Hungarian assignment). Undefined ratios
    (no predictions, no truth) are NaN with counts that show why.

    ``ignore``: truth boxes that do not count (objects the data shows too little of to be
    required, as KITTI's DontCare): a prediction left unpaired that pairs with one of them
    (the same rule) is neither a TP nor an FP, and is counted in ``ignored``.
    """

    gt = gt.reset_index(drop=True)
    pred = pred.reset_index(drop=True)
    gt_boxes = boxes_from_table(gt, "ground truth")
    pred_boxes = boxes_from_table(pred, "predictions")
    rows = []
    ignore_boxes = []
    if ignore is not None and len(ignore):
        ignore = ignore.reset_index(drop=True)
        boxes = boxes_from_table(ignore, "ignored truth")
        ignore_boxes = list(zip(boxes, ignore["class"], ignore["scene"], strict=True))
    for name in sorted(set(gt["class"]) | set(pred["class"]), key=str):
        tp, ignored = 0, 0
        n_gt = int((gt["class"] == name).sum())
        n_pred = int((pred["class"] == name).sum())
        scenes = set(gt.loc[gt["class"] == name, "scene"]) | set(
            pred.loc[pred["class"] == name, "scene"]
        )
        for scene in scenes:
            gs = np.flatnonzero(
                (gt["class"] == name).to_numpy() & (gt["scene"] == scene).to_numpy()
            )
            ps = np.flatnonzero(
                (pred["class"] == name).to_numpy() & (pred["scene"] == scene).to_numpy()
            )
            if not len(ps):
                continue
            left = ps
            if len(gs):
                ious = iou_3d_matrix([pred_boxes[i] for i in ps], [gt_boxes[i] for i in gs])
                weights = np.where(ious > iou_threshold, ious, 0.0)
                r, c = linear_sum_assignment(-weights)
                paired = weights[r, c] > 0
                tp += int(np.sum(paired))
                left = np.setdiff1d(ps, ps[r[paired]])
            if ignore_boxes and len(left):
                ig = [b for b, c_, s_ in ignore_boxes if c_ == name and s_ == scene]
                if ig:
                    ious = iou_3d_matrix([pred_boxes[i] for i in left], ig)
                    weights = np.where(ious > iou_threshold, ious, 0.0)
                    r, c = linear_sum_assignment(-weights)
                    ignored += int(np.sum(weights[r, c] > 0))
        rows.append({**_prf(name, tp, n_pred - tp - ignored, n_gt - tp), "ignored": ignored})
    total = pd.DataFrame(rows)
    if len(total):
        rows.append(
            {
                **_prf(
                    "all", int(total["tp"].sum()), int(total["fp"].sum()), int(total["fn"].sum())
                ),
                "ignored": int(total["ignored"].sum()),
            }  # fmt: skip
        )
    return pd.DataFrame(rows, columns=["class", "tp", "fp", "fn", "precision", "recall", "f1", "ignored"])  # fmt: skip


def _prf(name: str, tp: int, fp: int, fn: int) -> dict:
    precision = tp / (tp + fp) if tp + fp else float("nan")
    recall = tp / (tp + fn) if tp + fn else float("nan")
    f1 = (
        2 * precision * recall / (precision + recall)
        if (precision + recall) > 0
        else (0.0 if tp + fp and tp + fn else float("nan"))
    )
    return {
        "class": name,
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "precision": precision,
        "recall": recall,
        "f1": f1,
    }
