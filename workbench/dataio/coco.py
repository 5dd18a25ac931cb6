"""COCO detection JSON: ground-truth files (images, annotations, categories) and result
files (a list of detections), read into pandas tables and written back.

Tables read keep COCO's numbers (x, y, w, h from the top-left pixel's corner);
``results_to_detections`` converts to the workbench's x1..y2 pixel-centre boxes, the one
shift both ways being ``image_boxes.boxes_to_coco`` / ``image_boxes.boxes_from_coco``.

Rules for bad input (each raises DataFormatError naming the file and the entry):
missing keys, a bbox that is not 4 finite numbers or has negative width / height, an
annotation whose image or category is not declared, duplicate ids; in results, a non-finite
score, and (when the ground truth is given) an image_id or category_id it does not have.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from workbench.dataio.atomic import write_text_atomic
from workbench.dataio.checks import as_float, as_int, as_list, as_str
from workbench.dataio.errors import DataFormatError, read_json
from workbench.image_boxes import boxes_from_coco
from workbench.structs import CocoDataset  # re-exported: the reader returns it


def _bbox(path: Path, entry: dict, where: str) -> tuple[float, float, float, float]:
    box = entry.get("bbox")
    if not isinstance(box, list | tuple) or len(box) != 4:
        raise DataFormatError(
            path, "bbox must be a list of 4 numbers [x, y, w, h]", key=f"{where}.bbox"
        )
    if any(isinstance(v, bool) or not isinstance(v, int | float) for v in box):
        raise DataFormatError(path, f"bbox is not numeric: {box}", key=f"{where}.bbox")
    x, y, w, h = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x, y, w, h)):
        raise DataFormatError(path, f"bbox is not finite: {box}", key=f"{where}.bbox")
    if w < 0 or h < 0:
        raise DataFormatError(
            path, f"bbox has negative width or height: {box}", key=f"{where}.bbox"
        )
    return x, y, w, h


def _require(path: Path, entry: Any, keys: tuple[str, ...], where: str) -> None:
    if not isinstance(entry, dict):
        raise DataFormatError(path, "expected a JSON object", key=where or None)
    for key in keys:
        if key not in entry:
            raise DataFormatError(path, "missing key", key=f"{where}.{key}" if where else key)


def _entries(path: Path, data: dict, key: str) -> list:
    return as_list(path, data[key], key)


def read_coco(path: str | Path) -> CocoDataset:
    """Read a COCO ground-truth file, every field checked (ids integral, sizes integral,
    areas finite, names strings)."""
    path = Path(path)
    data = read_json(path)
    _require(path, data, ("images", "annotations", "categories"), "")
    images = []
    for i, img in enumerate(_entries(path, data, "images")):
        where = f"images[{i}]"
        _require(path, img, ("id",), where)
        images.append(
            {
                "id": as_int(path, img["id"], f"{where}.id"),
                "file_name": as_str(path, img.get("file_name", ""), f"{where}.file_name"),
                "width": as_int(path, img.get("width", 0), f"{where}.width", minimum=0),
                "height": as_int(path, img.get("height", 0), f"{where}.height", minimum=0),
            }
        )
    categories = []
    for i, cat in enumerate(_entries(path, data, "categories")):
        where = f"categories[{i}]"
        _require(path, cat, ("id", "name"), where)
        categories.append(
            {
                "id": as_int(path, cat["id"], f"{where}.id"),
                "name": as_str(path, cat["name"], f"{where}.name"),
                "supercategory": str(cat.get("supercategory", "") or ""),
            }
        )
    image_ids = {img["id"] for img in images}
    category_ids = {cat["id"] for cat in categories}
    if len(image_ids) != len(images):
        raise DataFormatError(path, "duplicate image ids", key="images")
    if len(category_ids) != len(categories):
        raise DataFormatError(path, "duplicate category ids", key="categories")
    annotations = []
    for i, ann in enumerate(_entries(path, data, "annotations")):
        where = f"annotations[{i}]"
        _require(path, ann, ("id", "image_id", "category_id", "bbox"), where)
        x, y, w, h = _bbox(path, ann, where)
        image_id = as_int(path, ann["image_id"], f"{where}.image_id")
        category_id = as_int(path, ann["category_id"], f"{where}.category_id")
        if image_id not in image_ids:
            raise DataFormatError(path, f"image_id {image_id} is not in images", key=where)
        if category_id not in category_ids:
            raise DataFormatError(
                path, f"category_id {category_id} is not in categories", key=where
            )
        row = {
            "id": as_int(path, ann["id"], f"{where}.id"),
            "image_id": image_id,
            "category_id": category_id,
            "x": x, "y": y, "w": w, "h": h,
            "area": as_float(path, ann.get("area", w * h), f"{where}.area", minimum=0.0),
            "iscrowd": as_int(path, ann.get("iscrowd", 0), f"{where}.iscrowd", minimum=0, maximum=1),
            "ignore": as_int(path, ann.get("ignore", 0), f"{where}.ignore", minimum=0, maximum=1),
        }  # fmt: skip
        annotations.append(row)
    ann_df = pd.DataFrame(
        annotations,
        columns=["id", "image_id", "category_id", "x", "y", "w", "h", "area", "iscrowd", "ignore"],
    )
    if ann_df["id"].duplicated().any():
        raise DataFormatError(
            path,
            f"duplicate annotation id {int(ann_df['id'][ann_df['id'].duplicated()].iloc[0])}",
            key="annotations",
        )
    return CocoDataset(
        pd.DataFrame(images, columns=["id", "file_name", "width", "height"]),
        ann_df,
        pd.DataFrame(categories, columns=["id", "name", "supercategory"]),
    )


def read_coco_results(path: str | Path, gt: CocoDataset | None = None) -> pd.DataFrame:
    """Read a COCO result file (list of {image_id, category_id, bbox, score}) -> DataFrame with
    image_id, category_id, x, y, w, h, score. With ``gt``, unknown images / categories are errors."""
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, list):
        raise DataFormatError(path, "a COCO result file is a JSON list of detections")
    image_ids = set(gt.images["id"]) if gt is not None else None
    category_ids = set(gt.categories["id"]) if gt is not None else None
    rows = []
    for i, det in enumerate(data):
        where = f"[{i}]"
        _require(path, det, ("image_id", "category_id", "bbox", "score"), where)
        x, y, w, h = _bbox(path, det, where)
        score = det["score"]
        if isinstance(score, bool) or not isinstance(score, int | float):
            raise DataFormatError(path, f"score is not a number: {score!r}", key=f"{where}.score")
        score = float(score)
        if not math.isfinite(score):
            raise DataFormatError(path, f"score is not finite: {score}", key=f"{where}.score")
        image_id = as_int(path, det["image_id"], f"{where}.image_id")
        category_id = as_int(path, det["category_id"], f"{where}.category_id")
        if image_ids is not None and image_id not in image_ids:
            raise DataFormatError(
                path, f"image_id {image_id} is not in the ground truth", key=where
            )
        if category_ids is not None and category_id not in category_ids:
            raise DataFormatError(
                path, f"category_id {category_id} is not in the ground truth", key=where
            )
        rows.append((image_id, category_id, x, y, w, h, score))
    return pd.DataFrame(rows, columns=["image_id", "category_id", "x", "y", "w", "h", "score"])


def coco_to_dict(dataset: CocoDataset) -> dict:
    """The COCO JSON structure of a dataset (bbox back to [x, y, w, h])."""
    annotations = []
    for row in dataset.annotations.itertuples(index=False):
        annotations.append(
            {
                "id": int(row.id),
                "image_id": int(row.image_id),
                "category_id": int(row.category_id),
                "bbox": [float(row.x), float(row.y), float(row.w), float(row.h)],
                "area": float(row.area),
                "iscrowd": int(row.iscrowd),
                **({"ignore": int(row.ignore)} if int(getattr(row, "ignore", 0)) else {}),
            }
        )
    return {
        "images": [
            {
                "id": int(r.id),
                "file_name": r.file_name,
                "width": int(r.width),
                "height": int(r.height),
            }
            for r in dataset.images.itertuples(index=False)
        ],
        "annotations": annotations,
        "categories": [
            {"id": int(r.id), "name": r.name, "supercategory": r.supercategory}
            for r in dataset.categories.itertuples(index=False)
        ],
    }


def write_coco(path: str | Path, dataset: CocoDataset) -> Path:
    """Write a COCO ground-truth file atomically."""
    return write_text_atomic(path, json.dumps(coco_to_dict(dataset)))


def write_coco_results(path: str | Path, results: pd.DataFrame) -> Path:
    """Write a COCO result file (columns image_id, category_id, x, y, w, h, score)."""
    entries = [
        {
            "image_id": int(r.image_id),
            "category_id": int(r.category_id),
            "bbox": [float(r.x), float(r.y), float(r.w), float(r.h)],
            "score": float(r.score),
        }
        for r in results.itertuples(index=False)
    ]
    return write_text_atomic(path, json.dumps(entries))


def results_to_detections(
    results: pd.DataFrame, categories: pd.DataFrame, source: str | Path = "results"
) -> pd.DataFrame:
    """COCO results -> the detections table (``detection_table.DETECTION_COLUMNS``; det_id = the row),
    boxes from COCO's corner convention to the workbench's pixel centres
    (``boxes.boxes_from_coco``), classes named by ``categories`` (id, name); a category
    without a name is an error."""
    names = dict(zip(categories["id"], categories["name"], strict=True))
    missing = set(results["category_id"]) - set(names)
    if missing:
        raise DataFormatError(
            source,
            f"category ids {sorted(missing)} are not among the classes {sorted(names)}",
            key="category_id",
        )
    xyxy = boxes_from_coco(results[["x", "y", "w", "h"]].to_numpy(np.float64))
    return pd.DataFrame(
        {
            "det_id": np.arange(len(results), dtype=np.int64),
            "frame_id": results["image_id"].astype(np.int64),
            "class": results["category_id"].map(names),
            "score": results["score"].astype(np.float64),
            "x1": xyxy[:, 0],
            "y1": xyxy[:, 1],
            "x2": xyxy[:, 2],
            "y2": xyxy[:, 3],
        }
    )


def detections_from_results(
    results: pd.DataFrame, classes, source: str | Path = "results"
) -> pd.DataFrame:
    """COCO results of a scene's detector -> the detections table: category k is the scene's
    class k - 1 (the label datasets' numbering)."""
    categories = pd.DataFrame({"id": range(1, len(classes) + 1), "name": list(classes)})
    return results_to_detections(results, categories, source)


def coco_to_voc_tables(gt: CocoDataset, results: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """COCO ground truth and results -> the VOC tables of ``evaluate.voc`` (image_id, class,
    boxes x1..y2; the truth with ``difficult`` = crowd, the results with ``score``)."""
    names = dict(zip(gt.categories["id"], gt.categories["name"], strict=True))
    ann = gt.annotations
    truth = boxes_from_coco(ann[["x", "y", "w", "h"]].to_numpy(np.float64))
    found = boxes_from_coco(results[["x", "y", "w", "h"]].to_numpy(np.float64))
    gt_table = pd.DataFrame(
        {
            "image_id": ann["image_id"],
            "class": ann["category_id"].map(names),
            "x1": truth[:, 0],
            "y1": truth[:, 1],
            "x2": truth[:, 2],
            "y2": truth[:, 3],
            "difficult": ann["iscrowd"].astype(bool),
        }
    )
    det_table = pd.DataFrame(
        {
            "image_id": results["image_id"],
            "class": results["category_id"].map(names),
            "score": results["score"],
            "x1": found[:, 0],
            "y1": found[:, 1],
            "x2": found[:, 2],
            "y2": found[:, 3],
        }
    )
    return gt_table, det_table


def is_coco_results(path: str | Path) -> bool:
    """Whether ``path`` holds a COCO result list (what ``write_coco_results`` writes)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError, RecursionError):
        return False
    keys = {"image_id", "category_id", "bbox", "score"}
    return isinstance(data, list) and all(isinstance(d, dict) and keys <= set(d) for d in data)
