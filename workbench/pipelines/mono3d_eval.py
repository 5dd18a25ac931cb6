"""Measuring ``pipelines.mono3d`` on a generated scene: each detection matched to the true
object whose instance-mask box it overlaps most (2D IoU >= ``min_iou``, one detection per
object and frame, the highest score first), then Table 4.2's metrics (OS, OE, MSE of the
dimensions and of the translation) and the ground-position error, per class and per source:
the camera alone, the lidar's choice among the camera's candidate translations (the thesis'
proposal, with the camera's yaw), the lidar's own box (fitted to its points, footprint yaw),
and the fusion.

Buoys are round: their yaw is not an orientation, so their OS / OE are left out (NaN).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from workbench.boxes import box2d_from_points, iou_2d
from workbench.camera import project_camera_points
from workbench.dataio.truth import with_moving_objects
from workbench.evaluate.metrics3d import (
    mse_dimensions,
    mse_translation,
    orientation_error,
    orientation_score,
    yaw_difference,
)
from workbench.lift import monocular as mono
from workbench.pipelines.scene_inputs import TruthBoxes, truth_boxes
from workbench.structs import Scene
from workbench.transforms import invert_pose

SYMMETRIC_CLASSES = ("buoy",)
SOURCES = {
    "camera": ("yaw", "cx", "cy", "cz"),
    "lidar_choice": ("yaw", "chosen_cx", "chosen_cy", "chosen_cz"),
    "lidar": ("lidar_yaw", "lidar_cx", "lidar_cy", "lidar_cz"),
    "fusion": ("fused_yaw", "fused_x", "fused_y", "cz"),
}


class TruthEstimator:
    """MultiBin's place taken by the truth (an ablation: the chain with a perfect orientation
    and dimension network): each detection's object is the true object its box overlaps
    most in that frame (``match_truth``'s rule), its local yaw and (h, w, l) the truth's.
    Detections matching nothing get the class-free guess (0, and 1 m cubes)."""

    def __init__(self, scene: Scene, min_iou: float = 0.5):
        self.scene, self.min_iou = scene, min_iou
        self.truth_2d = truth_boxes(with_moving_objects(scene))
        self.lookup = TruthBoxes(scene)

    def __call__(self, image, boxes, classes, frame=None):
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        rows = pd.DataFrame({"frame_id": frame.frame_id, "x1": boxes[:, 0], "y1": boxes[:, 1],
                             "x2": boxes[:, 2], "y2": boxes[:, 3], "score": 1.0})  # fmt: skip
        ids = _matched_ids(rows, self.truth_2d, self.min_iou)
        T = invert_pose(frame.camera.T_world_from_cam)
        P = mono.pinhole_projection(frame.camera.intrinsics.K)
        alpha, hwl = np.zeros(len(boxes)), np.ones((len(boxes), 3))
        for i, object_id in enumerate(ids):
            hit = self.lookup(int(frame.frame_id), int(object_id)) if object_id >= 0 else None
            if hit is not None:
                b = hit[0]
                dims, _, ry = mono.camera_boxes_from_upright(b.center, b.size, [b.yaw], T)
                alpha[i] = mono.local_yaw(ry, [(boxes[i, 0] + boxes[i, 2]) / 2], P)[0]
                hwl[i] = dims[0]
        return alpha, hwl, np.full((len(boxes), 2), 0.5)


def projected_truth_detections(scene: Scene, truth_2d=None) -> pd.DataFrame:
    """Detections whose 2D boxes are the projections of the true 3D boxes (clipped to the
    image) of the objects each frame shows, KITTI's kind of label: the correspondence
    constraint holds exactly for them, while an object's pixels (the instance-mask box, the
    oracle's and a detector's target) need not reach its box's corners (a ship's bow and
    superstructure do not fill its box). Columns as the oracle's, score 1."""
    if truth_2d is None:
        truth_2d = truth_boxes(with_moving_objects(scene))
    lookup = TruthBoxes(scene)
    frames = {f.frame_id: f for f in scene.frames}
    rows = []
    for r in truth_2d.itertuples(index=False):
        frame = frames[int(r.frame_id)]
        hit = lookup(int(r.frame_id), int(r.object_id))
        if hit is None:
            continue
        T = invert_pose(frame.camera.T_world_from_cam)
        corners = hit[0].corners() @ T[:3, :3].T + T[:3, 3]
        if corners[:, 2].min() <= 0.5:
            continue
        uv, _ = project_camera_points(frame.camera, corners)
        K = frame.camera.intrinsics
        b = np.clip(box2d_from_points(uv), 0.0, [K.width - 1, K.height - 1] * 2)
        rows.append((int(r.frame_id), r[2], 1.0, *b, int(r.object_id)))
    table = pd.DataFrame(rows, columns=["frame_id", "class", "score", "x1", "y1", "x2", "y2", "truth_object_id"])  # fmt: skip
    table.insert(0, "det_id", np.arange(len(table)))
    return table


def _matched_ids(boxes: pd.DataFrame, truth_2d: pd.DataFrame, min_iou: float) -> np.ndarray:
    """Per row of ``boxes`` (frame_id, x1..y2, score) the true object id it matches, -1 none."""
    truth_by_frame = dict(list(truth_2d.groupby("frame_id")))
    matched = np.full(len(boxes), -1, np.int64)
    positions = {label: k for k, label in enumerate(boxes.index)}
    for frame_id, rows in boxes.groupby("frame_id"):
        truth = truth_by_frame.get(frame_id)
        if truth is None or not len(rows):
            continue
        iou = iou_2d(rows[["x1", "y1", "x2", "y2"]].to_numpy(float), truth[["x1", "y1", "x2", "y2"]].to_numpy(float))  # fmt: skip
        taken = set()
        for k in np.argsort(-rows["score"].to_numpy(), kind="stable"):
            for j in np.argsort(-iou[k], kind="stable"):
                if iou[k, j] < min_iou:
                    break
                if j not in taken:
                    taken.add(j)
                    matched[positions[rows.index[k]]] = int(truth["object_id"].iloc[j])
                    break
    return matched


def match_truth(scene: Scene, boxes: pd.DataFrame, min_iou: float = 0.5, truth_2d=None) -> pd.DataFrame:  # fmt: skip
    """``boxes`` with truth_object_id (-1: no match), true_class and the true box (true_cx,
    true_cy, true_cz, true_sx, true_sy, true_sz, true_yaw; NaN without a match)."""
    if truth_2d is None:
        truth_2d = truth_boxes(with_moving_objects(scene))
    matched = _matched_ids(boxes, truth_2d, min_iou)
    lookup = TruthBoxes(scene)
    true = np.full((len(boxes), 7), np.nan)
    true_class = np.full(len(boxes), "", dtype=object)
    for i, (frame_id, object_id) in enumerate(zip(boxes["frame_id"], matched, strict=True)):
        hit = lookup(int(frame_id), int(object_id)) if object_id >= 0 else None
        if hit is not None:
            b, true_class[i] = hit
            true[i] = [*b.center, *b.size, b.yaw]
    out = boxes.copy()
    out["truth_object_id"] = matched
    out["true_class"] = true_class
    for k, name in enumerate(("cx", "cy", "cz", "sx", "sy", "sz", "yaw")):
        out[f"true_{name}"] = true[:, k]
    return out


def evaluation_table(matched: pd.DataFrame) -> pd.DataFrame:
    """Per true class (a detection's own label may be wrong; the estimate is measured
    against the object it found) and source: n, OS, OE (deg), median |d yaw| (deg), median
    axis error (|d yaw| modulo a half turn, deg), MSE_d (m^2), MSE_t (m^2, the centre's 3
    axes, Eq. 4.9), median ground-position error (m)."""
    rows = []
    m = matched[matched["truth_object_id"] >= 0]
    for source, (yaw_col, *centre_cols) in SOURCES.items():
        if not set([yaw_col, *centre_cols]) <= set(m.columns):
            continue
        for name, g in m.groupby("true_class", sort=True):
            g = g[g[centre_cols].notna().all(axis=1)]
            if not len(g):
                continue
            centre = g[centre_cols].to_numpy(float)
            true_centre = g[["true_cx", "true_cy", "true_cz"]].to_numpy(float)
            dims = g[["sx", "sy", "sz"]].to_numpy(float)
            true_dims = g[["true_sx", "true_sy", "true_sz"]].to_numpy(float)
            yaw = g[yaw_col].to_numpy(float)
            has_yaw = np.isfinite(yaw) & (name not in SYMMETRIC_CLASSES)
            yaw, true_yaw = yaw[has_yaw], g["true_yaw"].to_numpy(float)[has_yaw]
            os_ = orientation_score(yaw, true_yaw) if len(yaw) else math.nan
            rows.append(
                {
                    "class": name, "source": source, "n": len(g),
                    "OS": os_,
                    "OE_deg": math.degrees(orientation_error(os_)) if len(yaw) else math.nan,
                    "median_yaw_error_deg": float(np.degrees(np.median(yaw_difference(yaw, true_yaw)))) if len(yaw) else math.nan,  # fmt: skip
                    # The box's axis whichever way it points: bow for stern is no error here.
                    "median_axis_error_deg": float(np.degrees(np.median(yaw_difference(yaw, true_yaw, symmetry=2)))) if len(yaw) else math.nan,  # fmt: skip
                    "MSE_d": mse_dimensions(dims, true_dims),
                    "MSE_t": mse_translation(centre, true_centre),
                    "median_ground_error_m": float(np.median(np.linalg.norm(centre[:, :2] - true_centre[:, :2], axis=1))),  # fmt: skip
                }
            )  # fmt: skip
    return pd.DataFrame(rows)
