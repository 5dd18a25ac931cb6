"""2D detections: the Detector protocol, a noisy-oracle detector, trained torch detectors
(``torch_detector``) and external results.

A detections table (pandas) has one row per detection: det_id, frame_id, class, score,
x1, y1, x2, y2 (pixels, OpenCV convention)."""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np
import pandas as pd

from workbench.structs import DETECTION_COLUMNS, Scene

__all__ = ["DETECTION_COLUMNS", "DetectionArrays", "Detector", "check_detections"]


class Detector(Protocol):
    """Anything that turns a scene, and what it reads of its frames, into a detections table
    (``DETECTION_COLUMNS``). Stages read no files, so the frame data comes in as an
    argument: the truth boxes for ``oracle.NoisyOracle``, a ``frame -> (H, W, 3) uint8``
    callable for ``torch_detector.TorchDetector`` (``pipelines.detection.detect_scene``
    passes one that reads the scene folder)."""

    def __call__(self, scene: Scene, frame_data) -> pd.DataFrame:
        """Detections for every valid frame of the scene (DETECTION_COLUMNS)."""
        ...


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
