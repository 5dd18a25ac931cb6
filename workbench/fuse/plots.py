"""Pictures of a worksite run for notebooks: a frame with its detections (coloured by the
track they joined, refused ones grey with the reason), the carved voxel grid of one
detection and the object points with the geometric box (plotly, 3D), and the tracks and
model objects over the frames (plotly)."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd

from workbench.captions import Captions
from workbench.lift.rgbd import OCCLUDED, OCCUPIED
from workbench.palette import DROPPED, KEPT, NEUTRAL, PREDICTED, TRUTH, track_color


def _css(color: tuple[int, int, int]) -> str:
    return "rgb({},{},{})".format(*color)


def draw_detections(image: np.ndarray, lifted: pd.DataFrame, frame_id: int) -> np.ndarray:
    """(H, W, 3) uint8 RGB copy of ``image`` with the frame's detections: lifted ones in
    their track's colour with class and track id, refused ones grey with the reason."""

    out = np.ascontiguousarray(image).copy()
    captions = Captions(out)
    for row in lifted[lifted["frame_id"] == frame_id].to_dict("records"):
        p1 = (int(round(row["x1"])), int(round(row["y1"])))
        p2 = (int(round(row["x2"])), int(round(row["y2"])))
        refused = bool(row["reason"])
        color = NEUTRAL if refused else track_color(int(row.get("track_id", 0)))
        text = (
            row["reason"].split(" (")[0]
            if refused
            else f"{row['class']} #{row.get('track_id', -1)}"
        )
        cv2.rectangle(out, p1, p2, color, 2 if not refused else 1, cv2.LINE_AA)
        captions.put(text, p1, p2, color)
    return out


def voxel_figure(state: np.ndarray, rgb: np.ndarray, centres: np.ndarray, title: str = ""):
    """One carved grid as a plotly 3D scatter: occupied voxels in the pixel's colour,
    occluded ones faint orange, free and unknown ones left out.

    Args: state (G, G, G), rgb (G, G, G, 3), centres (G, G, G, 3) world coordinates."""
    import plotly.graph_objects as go  # heavy: loaded on first use, so importing this module stays cheap

    fig = go.Figure()
    occupied = state == OCCUPIED
    if occupied.any():
        p = centres[occupied]
        colours = [f"rgb({r},{g},{b})" for r, g, b in rgb[occupied]]
        fig.add_trace(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="markers",
                                   marker={"size": 3, "color": colours}, name="occupied"))  # fmt: skip
    occluded = state == OCCLUDED
    if occluded.any():
        p = centres[occluded]
        fig.add_trace(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="markers", opacity=0.08,
                                   marker={"size": 2, "color": _css(PREDICTED)},
                                   name="occluded (behind the surface)"))  # fmt: skip
    fig.update_layout(title=title, height=420, margin={"l": 0, "r": 0, "t": 40, "b": 0},
                      scene={"aspectmode": "data"})  # fmt: skip
    return fig


def object_points_figure(points: np.ndarray, box, truth=None, title: str = ""):
    """A detection's object points (``lift.object_points``, floor removed) as a plotly 3D
    scatter with the fitted box's edges (and the true box's, when given).

    Args: points (N, 3) world; box, truth: ``Box3D`` or None."""
    import plotly.graph_objects as go  # heavy: loaded on first use

    fig = go.Figure()
    if len(points):
        fig.add_trace(go.Scatter3d(x=points[:, 0], y=points[:, 1], z=points[:, 2], mode="markers",
                                   marker={"size": 2, "color": _css(NEUTRAL)}, name="object points"))  # fmt: skip
    for name, b, colour in (("geometric box", box, KEPT), ("truth", truth, TRUTH)):
        if b is None:
            continue
        corners = b.corners()
        # The 12 edges of Box3D.corners' order: the bottom face, the top face, the uprights.
        edges = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]  # fmt: skip
        xyz = np.full((len(edges) * 3, 3), np.nan)
        for k, (i, j) in enumerate(edges):
            xyz[3 * k], xyz[3 * k + 1] = corners[i], corners[j]
        fig.add_trace(go.Scatter3d(x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], mode="lines",
                                   line={"color": _css(colour), "width": 4}, name=name))  # fmt: skip
    fig.update_layout(title=title, height=420, margin={"l": 0, "r": 0, "t": 40, "b": 0},
                      scene={"aspectmode": "data"})  # fmt: skip
    return fig


def growth_figure(tracks: pd.DataFrame, events: pd.DataFrame):
    """Live tracks (all and confirmed) and model objects per frame, plotly lines."""
    import plotly.graph_objects as go  # heavy: loaded on first use, so importing this module stays cheap

    fig = go.Figure()
    if len(tracks):
        per_frame = tracks.groupby("frame_id").agg(live=("track_id", "size"), confirmed=("confirmed", "sum"))  # fmt: skip
        fig.add_trace(go.Scatter(x=per_frame.index, y=per_frame["live"], name="live tracks",
                                 line={"color": _css(PREDICTED)}))  # fmt: skip
        fig.add_trace(go.Scatter(x=per_frame.index, y=per_frame["confirmed"], name="confirmed tracks",
                                 line={"color": _css(DROPPED)}))  # fmt: skip
    if len(events):
        new = events[events["event"] == "spawned"].groupby("frame_id").size().cumsum()
        fig.add_trace(go.Scatter(x=new.index, y=new.values, name="model objects", line_shape="hv",
                                 line={"color": _css(KEPT)}))  # fmt: skip
    fig.update_layout(height=300, xaxis_title="frame", yaxis_title="count",
                      margin={"l": 40, "r": 10, "t": 10, "b": 40})  # fmt: skip
    return fig
