"""2D detections: the Detector protocol, a noisy-oracle detector, trained torch detectors
(``torch_detector``) and external results.

A detections table (pandas) has one row per detection: det_id, frame_id, class, score,
x1, y1, x2, y2 (pixels, OpenCV convention)."""

from __future__ import annotations

from typing import Protocol

import pandas as pd

from workbench.detection_table import DETECTION_COLUMNS, DetectionArrays, check_detections
from workbench.structs import Scene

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
