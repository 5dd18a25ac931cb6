"""One frame of the ship thesis' monocular lifting: 2D detections -> MultiBin's local yaw
and dimensions (any estimator) -> Eq. 3.13's global yaw -> the translation from the
correspondence constraint (``lift.monocular``) -> upright world boxes; with lidar points,
the lidar's own box (``lift.lidar_cluster``) and the constraint's candidate the lidar picks."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pandas as pd

from workbench.camera import undistort_pixels
from workbench.lift import lidar_cluster
from workbench.lift import monocular as mono
from workbench.transforms import invert_pose

BOX = ["cx", "cy", "cz", "sx", "sy", "sz", "yaw"]


def undistorted_boxes(camera, boxes: np.ndarray) -> np.ndarray:
    """2D boxes in a distorted image -> the enclosing boxes of their undistorted corners and
    side midpoints (exact for a pinhole camera; an approximation under distortion)."""
    if camera.distortion.is_zero or not len(boxes):
        return np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    xm, ym = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
    pts = np.stack([b[:, [0, 1]], b[:, [2, 1]], b[:, [2, 3]], b[:, [0, 3]],
                    np.c_[xm, b[:, 1]], np.c_[b[:, 2], ym], np.c_[xm, b[:, 3]], np.c_[b[:, 0], ym]], axis=1)  # fmt: skip
    xy = undistort_pixels(camera, pts.reshape(-1, 2))  # ideal normalised coordinates
    K = camera.intrinsics
    und = np.c_[K.fx * xy[:, 0] + K.cx, K.fy * xy[:, 1] + K.cy].reshape(-1, 8, 2)
    return np.concatenate([und.min(axis=1), und.max(axis=1)], axis=1)


def lift_frame(
    frame, image: np.ndarray, detections: pd.DataFrame, estimator: Callable, monocular: mono.MonocularConfig,
    lidar_config: lidar_cluster.LidarClusterConfig, min_score: float,
    points_world: np.ndarray | None = None,
) -> pd.DataFrame:  # fmt: skip
    """One frame's detections -> one row each: the MultiBin estimate, the camera's world box
    (``cx``.. ``yaw``, NaN where the translation was refused, with ``reason``), the chosen
    configuration; with lidar points (world frame), the lidar's box (``lidar_cx``..), its
    footprint yaw and point count (``lidar_reason`` when it gives nothing). ``estimator(image,
    boxes, classes, frame=) -> (alpha, hwl, bin confidences)`` is MultiBin (or the truth);
    detections scoring under ``min_score`` are left out."""
    dets = detections[detections["score"] >= min_score].reset_index(drop=True)
    K = frame.camera.intrinsics
    P = mono.pinhole_projection(K.K)
    T_world_from_cam = frame.camera.T_world_from_cam
    boxes = dets[["x1", "y1", "x2", "y2"]].to_numpy(float)
    classes = dets["class"].to_numpy(object)
    alpha, hwl, confidence = estimator(image, boxes, classes, frame=frame)
    solver_boxes = undistorted_boxes(frame.camera, boxes)
    rotation_y = mono.global_yaw(alpha, (solver_boxes[:, 0] + solver_boxes[:, 2]) / 2, P)
    image_size = (K.width, K.height)
    camera = mono.solve_translation(solver_boxes, hwl, rotation_y, P, monocular, image_size)
    out = dets[["det_id", "class", "score", "x1", "y1", "x2", "y2"]].copy()
    out.insert(0, "frame_id", int(frame.frame_id))
    out["alpha"], out["rotation_y"] = alpha, rotation_y
    out["h"], out["w"], out["l"] = hwl[:, 0], hwl[:, 1], hwl[:, 2]
    out["bin_confidence"] = confidence.max(axis=1) if len(confidence) else np.zeros(0)
    centre, size, yaw = mono.upright_from_camera_boxes(hwl, camera.location, rotation_y, T_world_from_cam)  # fmt: skip
    out[BOX] = np.c_[centre, size, yaw]
    out["configuration"], out["reason"] = camera.chosen, camera.reason
    if points_world is None:
        return out
    camera_range = np.linalg.norm(camera.location, axis=1)
    lidar = lidar_cluster.measure(points_world, invert_pose(T_world_from_cam), solver_boxes, P, yaw, size[:, :2], camera_range, lidar_config)  # fmt: skip
    T_cam_from_world = invert_pose(T_world_from_cam)
    cam = [points_world[idx] @ T_cam_from_world[:3, :3].T + T_cam_from_world[:3, 3] for idx in lidar.points]  # fmt: skip
    has = np.array([r == "" or r.startswith("footprint") for r in lidar.reason], dtype=bool)
    chosen = mono.solve_translation(
        solver_boxes, hwl, rotation_y, P, replace(monocular, criterion="lidar"), image_size,
        points=[c if ok else None for c, ok in zip(cam, has, strict=True)],
    )  # fmt: skip
    lidar_centre, _, _ = mono.upright_from_camera_boxes(hwl, chosen.location, rotation_y, T_world_from_cam)  # fmt: skip
    out["lidar_points"] = [len(p) for p in lidar.points]
    # The lidar's measurement: the box fitted to its points (yaw from the footprint) ...
    out["lidar_cx"], out["lidar_cy"] = lidar.centre[:, 0], lidar.centre[:, 1]
    out["lidar_cz"] = np.where(np.isfinite(lidar.centre[:, 0]), size[:, 2] / 2, np.nan)
    out["lidar_yaw"] = lidar.yaw
    # ... and, for comparison, the thesis' proposal: the lidar choosing among the candidates.
    out["chosen_cx"] = np.where(has, lidar_centre[:, 0], np.nan)
    out["chosen_cy"] = np.where(has, lidar_centre[:, 1], np.nan)
    out["chosen_cz"] = np.where(has, lidar_centre[:, 2], np.nan)
    out["lidar_configuration"] = np.where(has, chosen.chosen, -1)
    out["lidar_reason"] = lidar.reason
    return out
