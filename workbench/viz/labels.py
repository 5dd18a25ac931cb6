"""Recording the label stage: the scene's truth boxes, the fitted 3D boxes (kept and dropped
in their colours, the reason as the label), per frame the camera and its image with the
projected 9 control points and 2D boxes, counts per reason, the yaw sweeps on their own
timeline, and an "about" note saying which frames were recorded."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.box_table import boxes_from_table
from workbench.viz.common import (
    DROPPED,
    HIGHLIGHT,
    KEPT,
    TRUTH,
    _rr,
    box_centres,
    default_blueprint,
    describe_frames,
    frustum_length,
    legend,
    log_about,
    log_boxes,
    log_camera,
    log_count_styles,
    log_counts,
    log_images,
    new_recording,
    scene_eye,
)
from workbench.viz.scene import log_scene_static


def log_control_points(rec, frame_rows, entity: str = "world/camera/image") -> None:
    """The frame's labels: the 9 projected points of kept labels, and 2D boxes under
    boxes/kept and boxes/dropped (the reason as the label)."""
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
            rr.Points2D(np.vstack(points), colors=HIGHLIGHT, radii=3.0),
        )
    else:
        rec.log(f"{entity}/control_points", rr.Clear(recursive=False))
    for kept, name, color in ((True, "kept", KEPT), (False, "dropped", DROPPED)):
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
    return default_blueprint(scene_eye(scene, box_centres(result.objects)))


def log_labels(
    rec, scene, result, images=None, max_frames: int | None = None, frame_step: int = 1
) -> str:
    """Log the label stage on a scene into ``rec``: the scene (mesh parts and truth boxes),
    the fitted boxes (kept and dropped styled apart, the reason as the label), per frame the
    camera, images (``images(frame)``: log_images arguments, or None for none), projected
    control points and 2D boxes, counts per reason, the alignment sweeps, and an "about"
    note. Returns which frames were recorded (``describe_frames``)."""
    rec.send_blueprint(label_blueprint(scene, result))
    log_scene_static(rec, scene)
    objects = result.objects[result.objects["cx"].notna()]
    boxes = boxes_from_table(objects)
    for kept, entity, color in (
        (True, "world/labels/kept", KEPT),
        (False, "world/labels/dropped", DROPPED),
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
    log_count_styles(rec, reasons)
    frames = scene.frames[:max_frames:frame_step]
    recorded = describe_frames(len(frames), len(scene.frames), frame_step)
    log_about(
        rec,
        f"Labels of {scene.name}",
        [f"frames recorded: {recorded}",
         legend(("truth boxes", TRUTH), ("kept labels", KEPT), ("dropped labels (reason shown)", DROPPED),
                ("control points", HIGHLIGHT)),
         "the mesh is split into world/mesh/objects and world/mesh/structure (walls, floor, seabed): "
         "hide the structure in the viewer's entity tree to see through it"],
    )  # fmt: skip
    frustum = frustum_length(scene)
    for frame in frames:
        rec.set_time("frame", sequence=frame.frame_id)
        rows = labels_by_frame.get(frame.frame_id)
        if frame.valid:
            log_camera(rec, frame.camera, frustum=frustum)
            if images is not None:
                log_images(rec, **images(frame))
        if rows is not None:
            log_control_points(rec, rows)
            counts = rows["reason"].value_counts().to_dict()
            log_counts(rec, {reason: counts.get(reason, 0) for reason in reasons})
    return recorded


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
