"""Pictures of a monocular 3D run for notebooks: a frame with its 2D boxes and the camera's
3D boxes projected into it (truth in blue), one object's candidate translations (plotly,
bird's-eye, coloured by the reprojection fit), and the bird's-eye view of the camera's,
the fused and the true ground positions over time (plotly)."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd

from workbench.boxes import BOX_EDGES
from workbench.camera import project
from workbench.captions import Captions
from workbench.palette import NEUTRAL, PREDICTED, TRUTH, track_color
from workbench.structs import Box3D


def _css(color) -> str:
    return "rgb({},{},{})".format(*color)


def _draw_box(out, camera, box: Box3D, color, thickness: int) -> None:

    corners = box.corners()
    cam = (corners - camera.T_world_from_cam[:3, 3]) @ camera.T_world_from_cam[:3, :3]
    if cam[:, 2].min() <= 0.5:
        return
    uv, _ = project(camera, corners)
    for a, b in BOX_EDGES:
        p, q = tuple(int(round(v)) for v in uv[a]), tuple(int(round(v)) for v in uv[b])
        cv2.line(out, p, q, color, thickness, cv2.LINE_AA)


def draw_frame(image: np.ndarray, camera, boxes: pd.DataFrame, frame_id: int, truth: pd.DataFrame | None = None) -> np.ndarray:  # fmt: skip
    """(H, W, 3) uint8 RGB copy of ``image`` with the frame's 2D boxes (grey), the camera's
    3D boxes projected (orange, labelled) and the true boxes (blue)."""

    out = np.ascontiguousarray(image).copy()
    captions = Captions(out, scale=0.35)
    if truth is not None:
        for r in truth[truth["frame_id"] == frame_id].to_dict("records"):
            _draw_box(out, camera, Box3D.from_upright([r["cx"], r["cy"], r["cz"]], [r["sx"], r["sy"], r["sz"]], r["yaw"]), TRUTH, 1)  # fmt: skip
    for r in boxes[boxes["frame_id"] == frame_id].to_dict("records"):
        p1, p2 = (int(r["x1"]), int(r["y1"])), (int(r["x2"]), int(r["y2"]))
        cv2.rectangle(out, p1, p2, NEUTRAL, 1, cv2.LINE_AA)
        if r["reason"]:
            captions.put(r["reason"].split(" (")[0], p1, p2, NEUTRAL)
            continue
        _draw_box(out, camera, Box3D.from_upright([r["cx"], r["cy"], r["cz"]], [r["sx"], r["sy"], r["sz"]], r["yaw"]), PREDICTED, 1)  # fmt: skip
        captions.put(f"{r['class']} #{r.get('track_id', -1)}", p1, p2, PREDICTED)
    return out


def candidates_figure(candidates: np.ndarray, fit_error: np.ndarray, chosen: int, truth=None, title: str = ""):  # fmt: skip
    """One object's candidate translations (C, 3) in the camera frame, bird's-eye (x right,
    z forward), coloured by log10 of the fit error (px^2); the chosen one and the truth
    (bottom centre (3,)) marked."""
    import plotly.graph_objects as go  # heavy: loaded on first use, so importing this module stays cheap

    finite = np.isfinite(fit_error)
    fig = go.Figure()
    fig.add_trace(go.Scatter(
        x=candidates[finite, 0], y=candidates[finite, 2], mode="markers", name="candidates",
        marker={"size": 6, "color": np.log10(fit_error[finite] + 1e-3), "colorscale": "Viridis",
                "colorbar": {"title": "log10 fit (px^2)"}},
    ))  # fmt: skip
    if chosen >= 0:
        fig.add_trace(go.Scatter(x=[candidates[chosen, 0]], y=[candidates[chosen, 2]], mode="markers", name="chosen",
                                 marker={"size": 14, "symbol": "x", "color": _css(PREDICTED)}))  # fmt: skip
    if truth is not None:
        fig.add_trace(go.Scatter(x=[truth[0]], y=[truth[2]], mode="markers", name="truth",
                                 marker={"size": 14, "symbol": "star", "color": _css(TRUTH)}))  # fmt: skip
    fig.update_layout(title=title, xaxis_title="x right (m)", yaxis_title="z forward (m)", height=420,
                      yaxis={"scaleanchor": "x"}, margin={"l": 40, "r": 20, "t": 40, "b": 40})  # fmt: skip
    return fig


def birdseye_figure(boxes: pd.DataFrame, truth: pd.DataFrame | None = None, title: str = ""):
    """The ground positions over time (world x, y): the camera's boxes (orange dots), the
    fused tracks (lines, one per track) and the truth (blue lines, one per object)."""
    import plotly.graph_objects as go  # heavy: loaded on first use, so importing this module stays cheap

    fig = go.Figure()
    if truth is not None and len(truth):
        for object_id, g in truth.groupby("object_id"):
            fig.add_trace(go.Scatter(x=g["cx"], y=g["cy"], mode="lines", name=f"truth {object_id}",
                                     line={"color": _css(TRUTH), "width": 4}, legendgroup="truth",
                                     showlegend=bool(object_id == truth["object_id"].min())))  # fmt: skip
    ok = boxes[boxes["reason"] == ""]
    fig.add_trace(go.Scatter(x=ok["cx"], y=ok["cy"], mode="markers", name="camera",
                             marker={"size": 4, "color": _css(PREDICTED)}))  # fmt: skip
    if "fused_x" in ok.columns:
        tracked = ok[ok["track_id"] >= 0]
        for track_id, g in tracked.groupby("track_id"):
            if len(g) < 3:
                continue
            fig.add_trace(go.Scatter(x=g["fused_x"], y=g["fused_y"], mode="lines", name=f"fused #{track_id}",
                                     line={"color": _css(track_color(int(track_id))), "width": 2}))  # fmt: skip
    fig.update_layout(title=title, xaxis_title="world x (m)", yaxis_title="world y (m)", height=480,
                      yaxis={"scaleanchor": "x"}, margin={"l": 40, "r": 20, "t": 40, "b": 40})  # fmt: skip
    return fig
