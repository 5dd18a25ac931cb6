"""Pictures of detections for notebooks: drawn with OpenCV on the frame's image."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd

from workbench.captions import Captions
from workbench.palette import DROPPED, KEPT, MISSED, PREDICTED, REPROJECTED, TRUTH

TRUE_POSITIVE, FALSE_POSITIVE, UNMATCHED = KEPT, DROPPED, PREDICTED


def _corners(row) -> tuple[tuple[int, int], tuple[int, int]]:
    # Box edges sit half a pixel outside the outermost pixel centres.
    return (
        (int(round(row["x1"] + 0.5)), int(round(row["y1"] + 0.5))),
        (int(round(row["x2"] - 0.5)), int(round(row["y2"] - 0.5))),
    )


def draw_detections(
    image: np.ndarray, detections: pd.DataFrame, truth: pd.DataFrame | None = None
) -> np.ndarray:
    """The (H, W, 3) uint8 image with its detections: bluish-green true positives,
    vermillion false positives (``outcome`` from ``evaluate.boxes2d.match_detections``;
    orange without one), class and score written; thick reddish-purple outlines for missed
    truth boxes (``found == False``). Returns a new image."""

    out = np.ascontiguousarray(image).copy()
    captions = Captions(out)
    if truth is not None and "found" in truth:
        for row in truth[~truth["found"]].to_dict("records"):
            a, b = _corners(row)
            cv2.rectangle(out, a, b, MISSED, 2)
            captions.put(f"missed {row['class']}", a, b, MISSED)
    for row in detections.to_dict("records"):
        outcome = row.get("outcome")
        color = {"true_positive": TRUE_POSITIVE, "false_positive": FALSE_POSITIVE}.get(
            outcome, UNMATCHED
        )
        a, b = _corners(row)
        cv2.rectangle(out, a, b, color, 1)
        captions.put(f"{row['class']} {row['score']:.2f}", a, b, color)
    return out


def draw_boxes(image: np.ndarray, layers) -> np.ndarray:
    """The (H, W, 3) uint8 image with layers of boxes drawn in order: ``layers`` is a list of
    (table with x1, y1, x2, y2 and class, colour, line width, caption(row) -> str or None).
    Returns a new image."""

    out = np.ascontiguousarray(image).copy()
    captions = Captions(out)
    for table, color, width, caption in layers:
        if table is None:
            continue
        for row in table.to_dict("records"):
            a, b = _corners(row)
            cv2.rectangle(out, a, b, color, width)
            text = caption(row) if caption else None
            if text:
                captions.put(text, a, b, color)
    return out


def draw_backprojection(image, truth=None, detections=None, reprojected=None) -> np.ndarray:
    """A back-projection frame: truth boxes (blue), the detections (orange, with scores) and
    the merged 3D boxes reprojected into the frame (sky blue, thick)."""
    return draw_boxes(
        image,
        [
            (truth, TRUTH, 1, None),
            (detections, PREDICTED, 1, lambda r: f"{r['class']} {r['score']:.2f}"),
            (reprojected, REPROJECTED, 2, lambda r: f"merged {r['class']}"),
        ],
    )
