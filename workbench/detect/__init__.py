"""2D detections: the Detector protocol, a noisy-oracle detector and external results.

A detections table (pandas) has one row per detection: det_id, frame_id, class, score,
x1, y1, x2, y2 (pixels, OpenCV convention)."""

from __future__ import annotations

from typing import Protocol

import pandas as pd

from workbench.structs import Scene

DETECTION_COLUMNS = ("det_id", "frame_id", "class", "score", "x1", "y1", "x2", "y2")


class Detector(Protocol):
    def __call__(self, scene: Scene) -> pd.DataFrame:
        """Detections for every frame of the scene (DETECTION_COLUMNS)."""
        ...
