"""Pictures of labels for notebooks: sweep curves (plotly) and a frame with its projected
boxes drawn in (numpy image)."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd

from workbench.boxes import BOX_EDGES
from workbench.captions import Captions
from workbench.palette import DROPPED, HIGHLIGHT, KEPT


def plot_sweeps(sweeps: pd.DataFrame, title: str = "yaw sweep"):
    """Box volume against yaw offset from the PCA angle, one line per object (plotly)."""
    import plotly.graph_objects as go  # heavy: loaded on first use, so importing this module stays cheap

    figure = go.Figure()
    for (object_id, name), part in sweeps.groupby(["object_id", "class"]):
        figure.add_trace(
            go.Scatter(
                x=part["offset_deg"],
                y=part["volume"],
                mode="lines+markers",
                name=f"{name} {object_id}",
            )
        )
    figure.update_layout(
        title=title, xaxis_title="offset from PCA angle (deg)", yaxis_title="box volume (m^3)"
    )
    return figure


def draw_labels(frame, frame_labels: pd.DataFrame, image: np.ndarray | None = None) -> np.ndarray:
    """The frame's colour image ((H, W, 3) uint8 RGB; black when None) with each candidate's
    projected box: green kept, red dropped (its reason written), yellow control points."""

    K = frame.camera.intrinsics
    image = np.zeros((K.height, K.width, 3), np.uint8) if image is None else image
    image = np.ascontiguousarray(image).copy()  # drawn on: never the caller's array
    rows = frame_labels[frame_labels["frame_id"] == frame.frame_id]
    captions = Captions(image)
    for row in rows.to_dict("records"):
        uv = np.array([[row[f"u{k}"], row[f"v{k}"]] for k in range(9)])
        if not np.all(np.isfinite(uv[8])):
            continue
        color = KEPT if row["kept"] else DROPPED
        for a, b in BOX_EDGES:
            if np.all(np.isfinite(uv[[a, b]])):
                cv2.line(
                    image,
                    tuple(int(round(x)) for x in uv[a]),
                    tuple(int(round(x)) for x in uv[b]),
                    color,
                    1,
                    cv2.LINE_AA,
                )
        if row["kept"]:
            for p in uv:
                cv2.circle(image, (int(round(p[0])), int(round(p[1]))), 2, HIGHLIGHT, -1)
        text = f"{row['class']} {row['object_id']}" + ("" if row["kept"] else f": {row['reason']}")
        centre = (int(uv[8, 0]), int(uv[8, 1]))
        captions.put(text, centre, centre, color)
    return image
