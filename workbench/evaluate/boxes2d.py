"""COCO AP of a detections table against a truth-box table, through ``evaluate.coco``.

Both tables use the workbench's columns (frame_id, class, x1, y1, x2, y2; detections add
score): they become a COCO ground truth (one image per listed frame id, so frames without
objects count, category k + 1 for class k) and COCO results, boxes converted to COCO's
corner convention by ``image_boxes.boxes_to_coco`` (so what is written is what pycocotools and
FiftyOne expect); areas are w * h.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from workbench.boxes import iou_2d
from workbench.evaluate.coco import CocoEvalConfig, CocoEvalResult, evaluate_coco
from workbench.image_boxes import boxes_to_coco
from workbench.structs import CocoDataset


def coco_from_tables(
    truth: pd.DataFrame,
    detections: pd.DataFrame,
    classes,
    frame_ids,
    sizes: tuple[int, int] | dict = (0, 0),
) -> tuple[CocoDataset, pd.DataFrame]:
    """(truth boxes, detections) -> (COCO ground truth, COCO results).

    Args:
        truth: frame_id, class, x1, y1, x2, y2.
        detections: frame_id, class, score, x1, y1, x2, y2.
        classes: class names in category order.
        frame_ids: every frame evaluated (frames without truth boxes included).
        sizes: (width, height) of every frame, or frame_id -> (width, height).
    """
    names = list(classes)
    category = {name: k + 1 for k, name in enumerate(names)}
    for table, what in ((truth, "truth"), (detections, "detections")):
        unknown = set(table["class"]) - set(category)
        if unknown:
            raise ValueError(f"{what}: classes {sorted(unknown)} are not among {names}")
    frame_ids = np.asarray(list(frame_ids), dtype=np.int64)
    if len(np.unique(frame_ids)) != len(frame_ids):
        raise ValueError("frame_ids: repeated frame ids")
    for table, what in ((truth, "truth"), (detections, "detections")):
        outside = ~np.isin(table["frame_id"].to_numpy(np.int64), frame_ids)
        if outside.any():
            bad = int(table["frame_id"].to_numpy()[outside][0])
            raise ValueError(f"{what}: frame_id {bad} is not among the frames evaluated")
    size_of = sizes if isinstance(sizes, dict) else dict.fromkeys(frame_ids.tolist(), sizes)
    images = pd.DataFrame(
        {
            "id": frame_ids,
            "file_name": [""] * len(frame_ids),
            "width": [int(size_of[int(i)][0]) for i in frame_ids],
            "height": [int(size_of[int(i)][1]) for i in frame_ids],
        }
    )
    xywh = boxes_to_coco(truth[["x1", "y1", "x2", "y2"]].to_numpy(np.float64).reshape(-1, 4))
    annotations = pd.DataFrame(
        {
            "id": np.arange(1, len(truth) + 1, dtype=np.int64),
            "image_id": truth["frame_id"].to_numpy(np.int64),
            "category_id": truth["class"].map(category).to_numpy(np.int64),
            "x": xywh[:, 0],
            "y": xywh[:, 1],
            "w": xywh[:, 2],
            "h": xywh[:, 3],
            "area": xywh[:, 2] * xywh[:, 3],
            "iscrowd": np.zeros(len(truth), dtype=np.int64),
            "ignore": np.zeros(len(truth), dtype=np.int64),
        }
    )
    categories = pd.DataFrame(
        {"id": range(1, len(names) + 1), "name": names, "supercategory": [""] * len(names)}
    )
    results = coco_results(detections, names)
    return CocoDataset(images, annotations, categories), results


def coco_results(detections: pd.DataFrame, classes) -> pd.DataFrame:
    """The detections table -> COCO results (image_id = frame_id, category k + 1 for class
    k, x, y, w, h in COCO's corner convention, score): what ``dataio.coco``'s
    ``write_coco_results`` writes and ``detections_from_results`` reads back."""
    category = {name: k + 1 for k, name in enumerate(classes)}
    unknown = set(detections["class"]) - set(category)
    if unknown:
        raise ValueError(f"detections: classes {sorted(unknown)} are not among {list(classes)}")
    xywh = boxes_to_coco(detections[["x1", "y1", "x2", "y2"]].to_numpy(np.float64).reshape(-1, 4))
    return pd.DataFrame(
        {
            "image_id": detections["frame_id"].to_numpy(np.int64),
            "category_id": detections["class"].map(category).to_numpy(np.int64),
            "x": xywh[:, 0],
            "y": xywh[:, 1],
            "w": xywh[:, 2],
            "h": xywh[:, 3],
            "score": detections["score"].to_numpy(np.float64),
        }
    )


def evaluate_boxes(
    truth: pd.DataFrame,
    detections: pd.DataFrame,
    classes,
    frame_ids,
    sizes: tuple[int, int] | dict = (0, 0),
    config: CocoEvalConfig | None = None,
) -> CocoEvalResult:
    """COCO AP (``evaluate.coco``) of ``detections`` against ``truth`` over ``frame_ids``."""
    gt, results = coco_from_tables(truth, detections, classes, frame_ids, sizes)
    return evaluate_coco(gt, results, config)


def match_detections(
    truth: pd.DataFrame, detections: pd.DataFrame, iou_threshold: float = 0.5
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Mark each detection true or false positive and each truth box found or missed, per
    frame and class, greedily in score order (the COCO / VOC rule at one IoU threshold).

    Returns:
        detections with ``outcome`` ("true_positive" / "false_positive") and ``iou`` (with
        its matched truth box, 0 without), truth with ``found`` (bool).
    """
    outcome = np.full(len(detections), "false_positive", dtype=object)
    best = np.zeros(len(detections))
    found = np.zeros(len(truth), dtype=bool)
    det = detections.reset_index(drop=True)
    gt = truth.reset_index(drop=True)
    gt_groups = gt.groupby(["frame_id", "class"]).indices
    for key, rows in det.groupby(["frame_id", "class"]).indices.items():
        gt_rows = gt_groups.get(key)
        if gt_rows is None:
            continue
        order = rows[np.argsort(-det["score"].to_numpy()[rows], kind="stable")]
        ious = iou_2d(
            det.loc[order, ["x1", "y1", "x2", "y2"]].to_numpy(np.float64),
            gt.loc[gt_rows, ["x1", "y1", "x2", "y2"]].to_numpy(np.float64),
        )
        taken = np.zeros(len(gt_rows), dtype=bool)
        for i, row in enumerate(order):
            candidates = np.where(taken, -1.0, ious[i])
            j = int(np.argmax(candidates))
            if candidates[j] >= iou_threshold:
                taken[j] = True
                outcome[row], best[row] = "true_positive", candidates[j]
        found[gt_rows[taken]] = True
    return det.assign(outcome=outcome, iou=best), gt.assign(found=found)
