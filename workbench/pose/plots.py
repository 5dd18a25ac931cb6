"""Pictures of a localisation run for notebooks: an image with the labelled and predicted
control points and box edges (OpenCV), and histograms of the errors (plotly)."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd

from workbench.boxes import BOX_EDGES
from workbench.captions import Captions
from workbench.palette import PREDICTED, TRUTH

POINTS = [f"{axis}{k}" for k in range(9) for axis in ("u", "v")]


def draw_keypoints(
    image: np.ndarray, frame_labels: pd.DataFrame, keypoints: pd.DataFrame, frame_id: int
) -> np.ndarray:
    """(H, W, 3) uint8 RGB copy of ``image`` with the frame's kept labels (blue) and
    predictions (orange, their class and score written) as points and box edges."""

    out = np.ascontiguousarray(image).copy()
    captions = Captions(out, scale=0.45)
    labelled = frame_labels[(frame_labels["frame_id"] == frame_id) & frame_labels["kept"]]
    predicted = keypoints[keypoints["frame_id"] == frame_id]
    for table, color in ((labelled, TRUTH), (predicted, PREDICTED)):
        for row in table.to_dict("records"):
            uv = np.array([row[c] for c in POINTS], np.float64).reshape(9, 2)
            if not np.all(np.isfinite(uv)):
                continue
            pixel = [tuple(int(round(v)) for v in p) for p in uv]
            for a, b in BOX_EDGES:
                cv2.line(out, pixel[a], pixel[b], color, 1, cv2.LINE_AA)
            for p in pixel:
                cv2.circle(out, p, 3, color, -1, cv2.LINE_AA)
            if "score" in row:
                captions.put(f"{row['class']} {row['score']:.2f}", pixel[8], pixel[8], color)
    return out


def error_histograms(poses: pd.DataFrame, objects: pd.DataFrame):
    """Three histograms side by side: the camera's rotation (deg) and translation (cm)
    errors over localised frames, and the objects' mesh reprojection errors (px)."""
    # heavy: loaded on first use, so importing this module stays cheap
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    figure = make_subplots(
        rows=1, cols=3,
        subplot_titles=("camera rotation error (deg)", "camera translation error (cm)",
                        "object reprojection error (px)"),
    )  # fmt: skip
    located = poses[poses["status"] == ""]
    columns = (
        (located["rotation_error_deg"], TRUTH),
        (located["translation_error_cm"], TRUTH),
        (objects["error_mesh_px"].dropna(), PREDICTED),
    )
    for k, (values, color) in enumerate(columns):
        figure.add_trace(
            go.Histogram(x=values, marker_color=f"rgb{color}", showlegend=False), row=1, col=k + 1
        )
    figure.update_layout(height=320, bargap=0.05)
    return figure
