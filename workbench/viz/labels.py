"""Recording the label stage: fitted 3D boxes (kept green, dropped red with the reason),
per frame the projected 9 control points and 2D boxes, counts per reason, and the yaw
sweeps on their own timeline."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.box_table import boxes_from_table
from workbench.viz.common import (
    _rr,
    default_blueprint,
    log_boxes,
    log_camera,
    log_counts,
    log_images,
    log_mesh,
    new_recording,
    scene_eye,
)


def log_control_points(rec, frame_rows, entity: str = "world/camera/image") -> None:
    """The frame's labels: the 9 projected points of kept labels, and 2D boxes under
    boxes/kept (green) and boxes/dropped (red, the reason as the label)."""
    rr = _rr()
    points = []
    boxes = {True: [], False: []}
    labels = {True: [], False: []}
    for row in frame_rows.to_dict("records"):
        kept = bool(row["kept"])
        if kept:
            points.append(np.array([[row[f"u{k}"], row[f"v{k}"]] for k in range(9)]))
        if np.isfinite(row.get("x1", np.nan)):
            boxes[kept].append([row["x1"], row["y1"], row["x2"], row["y2"]])
            labels[kept].append(
                f"{row['class']} {row['object_id']}" + ("" if kept else f": {row['reason']}")
            )
    if points:
        rec.log(
            f"{entity}/control_points",
            rr.Points2D(np.vstack(points), colors=(255, 220, 0), radii=3.0),
        )
    else:
        rec.log(f"{entity}/control_points", rr.Clear(recursive=False))
    for kept, name, color in ((True, "kept", (0, 220, 90)), (False, "dropped", (230, 60, 60))):
        if boxes[kept]:
            rec.log(
                f"{entity}/boxes/{name}",
                rr.Boxes2D(
                    array=np.array(boxes[kept]),
                    array_format=rr.Box2DFormat.XYXY,
                    labels=labels[kept],
                    colors=color,
                ),
            )
        else:
            rec.log(f"{entity}/boxes/{name}", rr.Clear(recursive=False))


def log_sweeps(rec, sweeps, entity: str = "sweeps") -> None:
    """Each object's yaw sweep: volume against the offset from the PCA angle."""
    rr = _rr()
    for object_id, part in sweeps.groupby("object_id"):
        for row in part.itertuples(index=False):
            rec.set_time("sweep_offset_deg", sequence=int(round(row.offset_deg)))
            rec.log(f"{entity}/object_{int(object_id)}/volume", rr.Scalars(float(row.volume)))
    rec.reset_time()


def label_blueprint(scene, result):
    """The labels layout, its 3D view opening at the first camera and looking at the boxes."""
    objects = result.objects[result.objects["cx"].notna()]
    return default_blueprint(scene_eye(scene, objects[["cx", "cy", "cz"]].to_numpy(np.float64)))


def log_labels(
    rec, scene, result, images=None, max_frames: int | None = None, frame_step: int = 1
) -> None:
    """Log the label stage on a scene into ``rec``: the scene, the fitted boxes (kept and
    dropped styled apart, the reason as the label), per frame the camera, images
    (``images(frame)``: log_images arguments, or None for none), projected control points
    and 2D boxes, counts per reason, and the alignment sweeps."""
    rec.send_blueprint(label_blueprint(scene, result))
    if scene.mesh is not None and scene.mesh.n_faces:
        log_mesh(rec, scene.mesh, scene.classes)
    objects = result.objects[result.objects["cx"].notna()]
    boxes = boxes_from_table(objects)
    for kept, entity, color in (
        (True, "world/labels/kept", (0, 220, 90)),
        (False, "world/labels/dropped", (230, 60, 60)),
    ):
        sel = [i for i, k in enumerate(objects["kept"]) if bool(k) == kept]
        labels = [
            f"{objects['class'].iloc[i]} {objects['object_id'].iloc[i]}"
            + ("" if kept else f": {objects['reason'].iloc[i]}")
            for i in sel
        ]
        log_boxes(
            rec,
            entity,
            [boxes[i] for i in sel],
            labels=labels,
            colors=[color] * len(sel),
            static=True,
        )
    log_sweeps(rec, result.sweeps)
    labels_by_frame = dict(tuple(result.frame_labels.groupby("frame_id")))
    reasons = sorted(set(result.frame_labels["reason"]))
    for frame in scene.frames[:max_frames:frame_step]:
        rec.set_time("frame", sequence=frame.frame_id)
        rows = labels_by_frame.get(frame.frame_id)
        if frame.valid:
            log_camera(rec, frame.camera)
            if images is not None:
                log_images(rec, **images(frame))
        if rows is not None:
            log_control_points(rec, rows)
            counts = rows["reason"].value_counts().to_dict()
            log_counts(rec, {reason: counts.get(reason, 0) for reason in reasons})


def record_labels(
    scene,
    result,
    path,
    images=None,
    max_frames: int | None = None,
    frame_step: int = 1,
) -> Path:
    """``log_labels`` into an .rrd file (complete once this returns)."""
    rec = new_recording("workbench_labels", path, label_blueprint(scene, result))
    try:
        log_labels(rec, scene, result, images, max_frames, frame_step)
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)
