"""Recording a back-projection run: detections, sampled rays and their hits, per-view and
merged 3D boxes, and the merged boxes reprojected into each frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.box_table import boxes_from_table
from workbench.structs import Box3D
from workbench.viz.common import (
    _rr,
    eye_controls,
    log_boxes,
    log_camera,
    log_images,
    new_recording,
    scene_eye,
)
from workbench.viz.scene import log_scene_static


def _log_boxes_2d(rec, entity: str, table, labels, color) -> None:
    """A table's x1, y1, x2, y2 boxes (pixels) as Boxes2D on ``entity``."""
    rr = _rr()
    rec.log(
        entity,
        rr.Boxes2D(
            array=table[["x1", "y1", "x2", "y2"]].to_numpy(),
            array_format=rr.Box2DFormat.XYXY,
            labels=labels,
            colors=color,
        ),
    )


def backprojection_blueprint(scene, centres):
    """3D view opening at the first camera, looking at the merged boxes, beside the camera's
    2D view (detections and reprojected boxes)."""
    import rerun.blueprint as rrb  # heavy: loaded on first use, so importing this module stays cheap

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                origin="/world", name="3D", eye_controls=eye_controls(scene_eye(scene, centres))
            ),
            rrb.Spatial2DView(origin="/world/camera/image", name="camera"),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def record_backprojection(
    scene,
    detections,
    view_boxes,
    objects,
    path,
    review: dict | None = None,
    images=None,
    max_frames: int | None = 40,
) -> Path:
    """Back-projection review: the mesh and truth; merged boxes (static); per frame the
    camera, colour image (``images(frame)``), detections, sampled rays with their hits
    (``review["rays"]``), per-view boxes, and the merged boxes reprojected into the frame
    (``review["reprojected"]``). The 3D view opens at the first camera, looking at the
    merged boxes."""
    rr = _rr()
    review = review or {}
    rays = review.get("rays", {})
    reprojected = review.get("reprojected")
    reprojected_by_frame = (
        dict(tuple(reprojected.groupby("image_id")))
        if reprojected is not None and len(reprojected)
        else {}
    )
    centres = objects[["cx", "cy", "cz"]].to_numpy(np.float64) if len(objects) else None
    rec = new_recording("workbench_backprojection", path, backprojection_blueprint(scene, centres))
    try:
        log_scene_static(rec, scene)
        if len(objects):
            log_boxes(
                rec,
                "world/merged",
                boxes_from_table(objects),
                labels=[
                    f"{c} ({n} views)"
                    for c, n in zip(objects["class"], objects["n_views"], strict=True)
                ],
                colors=[(0, 220, 90)] * len(objects),
                static=True,
            )
        by_frame = dict(tuple(detections.groupby("frame_id")))
        boxes_by_frame = dict(tuple(view_boxes.groupby("frame_id")))
        for frame in scene.frames[:max_frames]:
            if not frame.valid:
                continue
            rec.set_time("frame", sequence=frame.frame_id)
            log_camera(rec, frame.camera)
            if images is not None:
                media = images(frame)
                log_images(rec, rgb_encoded=media.get("rgb_encoded"), rgb=media.get("rgb"))
            dets = by_frame.get(frame.frame_id)
            if dets is not None:
                labels = [f"{c} {s:.2f}" for c, s in zip(dets["class"], dets["score"], strict=True)]
                _log_boxes_2d(rec, "world/camera/image/detections", dets, labels, (255, 200, 0))
            if frame.frame_id in rays:
                origins, ends, hit = rays[frame.frame_id]
                rec.log(
                    "world/rays",
                    rr.LineStrips3D(
                        np.stack([origins, ends], axis=1),
                        radii=0.002,
                        colors=np.where(hit[:, None], [[255, 200, 0]], [[160, 160, 160]]).astype(
                            np.uint8
                        ),
                    ),
                )
                rec.log("world/hits", rr.Points3D(ends[hit], radii=0.01, colors=(255, 80, 0)))
            rp = reprojected_by_frame.get(frame.frame_id)
            if rp is not None:
                _log_boxes_2d(
                    rec, "world/camera/image/reprojected", rp, list(rp["class"]), (0, 220, 90)
                )
            vb = boxes_by_frame.get(frame.frame_id)
            if vb is not None:
                vb = vb[vb["cx"].notna()]
                boxes = [Box3D([r.cx, r.cy, r.cz], [r.sx, r.sy, r.sz]) for r in vb.itertuples()]
                log_boxes(
                    rec,
                    "world/view_boxes",
                    boxes,
                    labels=list(vb["class"]),
                    colors=[(255, 140, 0)] * len(boxes),
                )
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)
