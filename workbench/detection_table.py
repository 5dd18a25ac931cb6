"""The detection table every stage after ``detect`` reads: one row per 2D detection with
det_id, frame_id, class, score, x1, y1, x2, y2 (pixels; pixel (0, 0) the centre of the
top-left pixel, OpenCV's convention), and its check. Beside ``box_table`` (the 3D box table):
the contract between the detectors, the lifting stages and the evaluation, so that none of
them imports another for it."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pandas as pd

DETECTION_COLUMNS = ("det_id", "frame_id", "class", "score", "x1", "y1", "x2", "y2")


class DetectionArrays(NamedTuple):
    """The numeric columns of a checked detections table, each pulled out once."""

    det_id: np.ndarray  # (N,)
    frame_id: np.ndarray  # (N,)
    score: np.ndarray  # (N,) float64
    boxes: np.ndarray  # (N, 4) float64 x1, y1, x2, y2


def check_detections(detections: pd.DataFrame, source: str = "detections") -> DetectionArrays:
    """Raise ValueError naming the column and the first offending det_id when a detections
    table lacks a column, has non-finite boxes or scores, inverted boxes or repeated ids;
    otherwise return its numeric columns."""
    missing = [c for c in DETECTION_COLUMNS if c not in detections.columns]
    if missing:
        raise ValueError(f"{source}: missing columns {missing} (need {list(DETECTION_COLUMNS)})")
    ids = detections["det_id"].to_numpy()
    columns = {}
    for column in ("x1", "y1", "x2", "y2", "score"):
        try:
            values = detections[column].to_numpy(np.float64)
        except (TypeError, ValueError):
            values = pd.to_numeric(detections[column], errors="coerce").to_numpy(np.float64)
        bad = ~np.isfinite(values)
        if bad.any():
            raise ValueError(
                f"{source}: column {column!r} has {int(bad.sum())} non-finite values "
                f"(first at det_id {ids[np.flatnonzero(bad)[0]]})"
            )
        columns[column] = values
    for lo, hi in (("x1", "x2"), ("y1", "y2")):
        bad = columns[hi] < columns[lo]
        if bad.any():
            raise ValueError(
                f"{source}: {int(bad.sum())} boxes have {hi} < {lo} "
                f"(first at det_id {ids[np.flatnonzero(bad)[0]]})"
            )
    unique, first = np.unique(ids, return_index=True)
    if len(unique) < len(ids):
        again = np.setdiff1d(np.arange(len(ids)), first)[0]
        raise ValueError(f"{source}: det_id {ids[again]} appears more than once")
    boxes = np.column_stack([columns[c] for c in ("x1", "y1", "x2", "y2")])
    return DetectionArrays(ids, detections["frame_id"].to_numpy(), columns["score"], boxes)
