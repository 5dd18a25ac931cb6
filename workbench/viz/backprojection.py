"""Recording a back-projection run: detections, sampled rays and their hits, per-view and
merged 3D boxes, the merged boxes reprojected into each frame, the mesh's per-face classes
(a segmenter's) and their errors where the scene has both, and an "about" note with the
frames recorded and the colours."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.box_table import boxes_from_table
from workbench.structs import Box3D
from workbench.viz.common import (
    DROPPED,
    HIGHLIGHT,
    KEPT,
    MISSED,
    NEUTRAL,
    PREDICTED,
    REPROJECTED,
    TRUTH,
    _palette,
    _rr,
    box_centres,
    describe_frames,
    frame_time_panel,
    frustum_length,
    legend,
    log_about,
    log_boxes,
    log_camera,
    log_images,
    new_recording,
    scene_eye,
    spatial_3d_view,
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


# What a per-face label error looks like in the recording (``log_face_labels``).
LABEL_ERROR_COLORS = {
    "coral labelled another class": DROPPED,
    "coral labelled seabed (missed)": MISSED,
    "seabed labelled coral (bleeding)": PREDICTED,
}


def face_label_errors(predicted: np.ndarray, true: np.ndarray) -> np.ndarray:
    """(F,) index into ``LABEL_ERROR_COLORS`` of each face's error, -1 where the label is
    right; ``predicted`` and ``true`` are (F,) class ids, -1 unlabelled (seabed)."""
    kind = np.full(len(true), -1, np.int8)
    kind[(true >= 0) & (predicted >= 0) & (predicted != true)] = 0
    kind[(true >= 0) & (predicted < 0)] = 1
    kind[(true < 0) & (predicted >= 0)] = 2
    return kind


def log_face_labels(rec, mesh, predicted: np.ndarray, true: np.ndarray | None = None) -> None:
    """The mesh's per-face classes (``predicted``, (F,) ids, -1 none) as static triangles on
    world/segmentation/classes, in the class palette of ``log_mesh``; with the true classes,
    the faces whose label is wrong on world/segmentation/errors, coloured by the kind of
    error (``LABEL_ERROR_COLORS``). Each layer floats a few millimetres above the mesh
    (along the face normals) so that it is not hidden in it."""
    rr = _rr()
    tri = mesh.vertices[mesh.faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    palette = _palette(int(max(predicted.max(initial=-1), -1)) + 2)
    layers = [("classes", predicted >= 0, palette[np.clip(predicted, -1, None) + 1], 0.002)]
    if true is not None:
        kind = face_label_errors(predicted, true)
        colours = np.array(list(LABEL_ERROR_COLORS.values()), np.uint8)
        layers.append(("errors", kind >= 0, colours[np.maximum(kind, 0)], 0.004))
    for name, keep, colour, lift in layers:
        if not keep.any():
            rec.log(f"world/segmentation/{name}", rr.Clear(recursive=False), static=True)
            continue
        positions = (tri[keep] + lift * normal[keep, None, :]).reshape(-1, 3)
        rec.log(
            f"world/segmentation/{name}",
            rr.Mesh3D(
                vertex_positions=positions.astype(np.float32),
                triangle_indices=np.arange(len(positions), dtype=np.uint32).reshape(-1, 3),
                vertex_colors=np.repeat(colour[keep], 3, axis=0),
            ),
            static=True,
        )


def backprojection_blueprint(scene, centres):
    """3D view opening at the first camera, looking at the merged boxes, beside the camera's
    2D view (detections and reprojected boxes) and the recording's note."""
    import rerun.blueprint as rrb  # heavy: loaded on first use, so importing this module stays cheap

    return rrb.Blueprint(
        rrb.Horizontal(
            spatial_3d_view(scene_eye(scene, centres)),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/world/camera/image", name="camera"),
                rrb.TextDocumentView(origin="/about", name="about"),
                row_shares=[3, 1],
            ),
            column_shares=[3, 2],
        ),
        frame_time_panel(),
        collapse_panels=True,
    )


def log_backprojection(
    rec,
    scene,
    detections,
    view_boxes,
    objects,
    review: dict | None = None,
    images=None,
    max_frames: int | None = None,
    frame_step: int = 1,
) -> str:
    """Log a back-projection run into ``rec``: the mesh and truth; merged boxes (static); per
    frame the camera, colour image (``images(frame)``), detections, sampled rays with their
    hits (``review["rays"]``), per-view boxes, and the merged boxes reprojected into the
    frame (``review["reprojected"]``), for every ``frame_step``-th frame (the first
    ``max_frames``); the per-face classes and their errors (``log_face_labels`` of
    ``review["face_labels"]``: predicted and true ids); an "about" note. Returns which frames were recorded."""
    rr = _rr()
    review = review or {}
    rays = review.get("rays", {})
    reprojected = review.get("reprojected")
    reprojected_by_frame = (
        dict(tuple(reprojected.groupby("image_id")))
        if reprojected is not None and len(reprojected)
        else {}
    )
    centres = box_centres(objects)
    rec.send_blueprint(backprojection_blueprint(scene, centres))
    log_scene_static(rec, scene)
    predicted, true = review.get("face_labels", (None, None))
    if predicted is not None:
        log_face_labels(rec, scene.mesh, predicted, true)
    if len(objects):
        log_boxes(
            rec,
            "world/merged",
            boxes_from_table(objects),
            labels=[
                f"{c} ({n} views)"
                for c, n in zip(objects["class"], objects["n_views"], strict=True)
            ],
            colors=[KEPT] * len(objects),
            static=True,
        )
    frames = scene.frames[:max_frames:frame_step]
    log_about(
        rec,
        f"Back-projection on {scene.name}",
        [f"frames recorded: {describe_frames(len(frames), len(scene.frames), frame_step)}",
         f"{len(detections)} detections, {len(objects)} merged objects",
         legend(("truth", TRUTH), ("merged boxes", KEPT), ("detections and per-view boxes", PREDICTED),
                ("merged boxes reprojected", REPROJECTED), ("ray hits", HIGHLIGHT), ("rays that missed", NEUTRAL)),
         *([f"world/segmentation: the mesh's per-face classes; errors: {legend(*LABEL_ERROR_COLORS.items())}"]
           if predicted is not None else [])],
    )  # fmt: skip
    by_frame = dict(tuple(detections.groupby("frame_id")))
    boxes_by_frame = dict(tuple(view_boxes.groupby("frame_id")))
    frustum = frustum_length(scene)
    for frame in frames:
        if not frame.valid:
            continue
        rec.set_time("frame", sequence=frame.frame_id)
        log_camera(rec, frame.camera, frustum=frustum)
        if images is not None:
            media = images(frame)
            log_images(rec, rgb_encoded=media.get("rgb_encoded"), rgb=media.get("rgb"))
        dets = by_frame.get(frame.frame_id)
        if dets is not None:
            labels = [f"{c} {s:.2f}" for c, s in zip(dets["class"], dets["score"], strict=True)]
            _log_boxes_2d(rec, "world/camera/image/detections", dets, labels, PREDICTED)
        if frame.frame_id in rays:
            origins, ends, hit = rays[frame.frame_id]
            rec.log(
                "world/rays",
                rr.LineStrips3D(
                    np.stack([origins, ends], axis=1),
                    radii=0.002,
                    colors=np.where(hit[:, None], [HIGHLIGHT], [NEUTRAL]).astype(np.uint8),
                ),
            )
            rec.log("world/hits", rr.Points3D(ends[hit], radii=0.01, colors=HIGHLIGHT))
        rp = reprojected_by_frame.get(frame.frame_id)
        if rp is not None:
            _log_boxes_2d(rec, "world/camera/image/reprojected", rp, list(rp["class"]), REPROJECTED)
        vb = boxes_by_frame.get(frame.frame_id)
        if vb is not None:
            vb = vb[vb["cx"].notna()]
            boxes = [Box3D([r.cx, r.cy, r.cz], [r.sx, r.sy, r.sz]) for r in vb.itertuples()]
            log_boxes(
                rec,
                "world/view_boxes",
                boxes,
                labels=list(vb["class"]),
                colors=[PREDICTED] * len(boxes),
            )
    return describe_frames(len(frames), len(scene.frames), frame_step)


def record_backprojection(
    scene,
    detections,
    view_boxes,
    objects,
    path,
    review: dict | None = None,
    images=None,
    max_frames: int | None = None,
    frame_step: int = 1,
) -> Path:
    """``log_backprojection`` into an .rrd file (complete once this returns). The 3D view
    opens at the first camera, looking at the merged boxes."""
    centres = box_centres(objects)
    rec = new_recording("workbench_backprojection", path, backprojection_blueprint(scene, centres))
    try:
        log_backprojection(
            rec, scene, detections, view_boxes, objects, review, images, max_frames, frame_step
        )
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)
