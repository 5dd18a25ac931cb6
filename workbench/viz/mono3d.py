"""Recording a monocular 3D run (the ship thesis): on the `frame` timeline the own vessel's
camera with its image and 2D detections, the lidar scan, the camera's 3D boxes (orange),
the lidar's boxes (reddish purple), the fused tracks as boxes labelled and coloured by
track id, and the truth (blue); counts of detections and lidar points.

Entities: /world/mesh (static), /world/trajectory (static), /world/camera (+ image,
detections), /world/lidar, /world/camera_boxes, /world/lidar_boxes, /world/fused,
/world/truth, /counts/{detections,lidar_points}, /about.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.palette import MISSED, NEUTRAL, PREDICTED, TRUTH
from workbench.structs import Box3D
from workbench.viz.common import (
    _rr,
    box_centres,
    image_and_series_blueprint,
    log_about,
    log_boxes,
    log_camera,
    new_recording,
    scene_eye,
)
from workbench.viz.worksite import track_colors


def mono3d_blueprint(eye: dict | None = None):
    """The 3D scene with boxes and lidar (opening at ``eye``, see ``scene_eye``), the camera
    image, the counts."""
    return image_and_series_blueprint(eye, "/counts", "detections and lidar points")


def _boxes(rows, columns) -> list[Box3D]:
    cx, cy, cz, yaw = columns
    return [Box3D.from_upright([r[cx], r[cy], r[cz]], [r["sx"], r["sy"], r["sz"]], r[yaw]) for r in rows]  # fmt: skip


def log_mono3d(rec, scene, result, frame_step: int = 1, images=None, scans=None, truth=None) -> None:  # fmt: skip
    """Log a ``pipelines.mono3d.Mono3DResult`` of ``scene`` into ``rec``; ``images(frame_id)``
    gives a frame's RGB image, ``scans(frame_id)`` its lidar points (world, (k, 3)) or None,
    ``truth`` the true boxes per frame (frame_id, class, cx..sz, yaw)."""
    rr = _rr()
    rec.send_blueprint(mono3d_blueprint(scene_eye(scene, box_centres(truth if truth is not None else result.boxes))))  # fmt: skip
    boxes = result.boxes
    n_lifted = int((boxes["reason"] == "").sum()) if len(boxes) else 0
    lines = [
        f"lifted {n_lifted} of {len(boxes)} detections",
        "orange: camera boxes (MultiBin + correspondence constraint); reddish purple: the lidar's "
        "boxes; tracks: the fused yaw and position, one colour per track id; blue: truth",
    ]
    log_about(rec, f"Monocular 3D run on {scene.name}", lines)
    frames = sorted((f for f in scene.frames if f.valid), key=lambda f: f.timestamp)
    if frames:
        path = np.array([f.camera.T_world_from_cam[:3, 3] for f in frames])
        rec.log("world/trajectory", rr.LineStrips3D([path], colors=[PREDICTED]), static=True)
    by_frame = dict(list(boxes.groupby("frame_id"))) if len(boxes) else {}
    truth_by_frame = dict(list(truth.groupby("frame_id"))) if truth is not None and len(truth) else {}  # fmt: skip
    for k, frame in enumerate(frames):
        if k % frame_step:
            continue
        fid = frame.frame_id
        rec.set_time("frame", sequence=fid)
        log_camera(rec, frame.camera, frustum=20.0)
        if images is not None:
            rec.log("world/camera/image/rgb", rr.Image(images(fid)).compress(85))
        dets = by_frame.get(fid, boxes.iloc[:0])
        if len(dets):
            rec.log("world/camera/image/detections", rr.Boxes2D(
                array=dets[["x1", "y1", "x2", "y2"]].to_numpy(float), array_format=rr.Box2DFormat.XYXY,
                labels=[f"{c} ({r})" if r else c for c, r in zip(dets["class"], dets["reason"], strict=True)],
                colors=[PREDICTED]))  # fmt: skip
        else:
            rec.log("world/camera/image/detections", rr.Clear(recursive=False))
        rec.log("counts/detections", rr.Scalars(float(len(dets))))
        good = dets[dets["reason"] == ""].to_dict("records")
        log_boxes(rec, "world/camera_boxes", _boxes(good, ("cx", "cy", "cz", "yaw")), [r["class"] for r in good], colors=[PREDICTED], radius=0.1)  # fmt: skip
        if "lidar_cx" in dets.columns:
            seen = [r for r in good if np.isfinite(r["lidar_cx"]) and np.isfinite(r["lidar_yaw"])]
            log_boxes(rec, "world/lidar_boxes", _boxes(seen, ("lidar_cx", "lidar_cy", "lidar_cz", "lidar_yaw")), colors=[MISSED], radius=0.1)  # fmt: skip
        fused = [r for r in good if r["track_id"] >= 0 and np.isfinite(r["fused_x"])]
        log_boxes(
            rec, "world/fused", _boxes(fused, ("fused_x", "fused_y", "cz", "fused_yaw")),
            [f"{r['class']} #{r['track_id']}" for r in fused],
            colors=track_colors([r["track_id"] for r in fused]), radius=0.15,
        )  # fmt: skip
        true = truth_by_frame.get(fid)
        if true is not None:
            rows = true.to_dict("records")
            log_boxes(rec, "world/truth", _boxes(rows, ("cx", "cy", "cz", "yaw")), [r["class"] for r in rows], colors=[TRUTH], radius=0.08)  # fmt: skip
        if scans is not None:
            points = scans(fid)
            if points is not None:
                rec.log("world/lidar", rr.Points3D(points.astype(np.float32), colors=[NEUTRAL], radii=0.15))  # fmt: skip
                rec.log("counts/lidar_points", rr.Scalars(float(len(points))))


def record_mono3d(scene, result, path, frame_step: int = 1, images=None, scans=None, truth=None) -> Path:  # fmt: skip
    """A recording of a monocular 3D run (``log_mono3d``) in an .rrd file."""
    eye = scene_eye(scene, box_centres(truth if truth is not None else result.boxes))
    rec = new_recording("workbench_mono3d", path, mono3d_blueprint(eye))
    try:
        log_mono3d(rec, scene, result, frame_step, images, scans, truth)
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)
