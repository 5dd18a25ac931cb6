"""Recording a worksite run: the corridor (the prior map) and the seen truth objects (blue),
and on the `frame` timeline the robot's camera with its image and 2D detections, the
frame's anchor cubes (grey) and lifted boxes (orange), the live tracks as 3D boxes labelled and coloured by track id
(the same colour every frame), the building model as it grows (bluish green), and counts.

Entities: /world/mesh, /world/truth (static), /world/trajectory (static),
/world/camera (+ image, detections), /world/anchors, /world/lifted, /world/tracks, /world/model,
/counts/{tracks,objects}, /about.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.box_table import boxes_from_table
from workbench.dataio.summary_json import measured
from workbench.lift.rgbd import upright_heading
from workbench.palette import KEPT, NEUTRAL, PREDICTED, TRUTH, track_color
from workbench.structs import Box3D
from workbench.viz.common import (
    _rr,
    box_centres,
    frustum_length,
    image_and_series_blueprint,
    log_about,
    log_boxes,
    log_camera,
    log_mesh,
    new_recording,
    scene_eye,
)


def worksite_blueprint(eye: dict | None = None):
    """The 3D corridor with tracks and model, the camera image, the counts."""
    return image_and_series_blueprint(eye, "/counts", "tracks and objects")


def track_colors(track_ids) -> np.ndarray:
    """(N, 3) uint8: one fixed colour per track id (``fuse.plots.track_color``), so the same
    id keeps its colour in every frame, recording and notebook picture."""
    return np.array([track_color(int(t)) for t in np.asarray(track_ids).reshape(-1)], np.uint8).reshape(-1, 3)  # fmt: skip


def _rows_as_boxes(rows: list[dict]) -> list[Box3D]:
    """Upright boxes of table rows (records with cx..sz, yaw)."""
    return [Box3D.from_upright([r["cx"], r["cy"], r["cz"]], [r["sx"], r["sy"], r["sz"]], r["yaw"]) for r in rows]  # fmt: skip


def log_worksite(rec, scene, result, images=None, truth=None, frame_step: int = 1) -> None:
    """Log a ``pipelines.worksite.WorksiteResult`` of ``scene`` into ``rec``;
    ``images(frame_id)`` gives a frame's RGB image, ``truth`` the seen truth objects."""
    rr = _rr()
    rec.send_blueprint(worksite_blueprint(scene_eye(scene, box_centres(truth))))
    s = result.summary
    lines = [
        f"lifting: {s['lifting']}, tracking {'on' if s['tracking'] else 'off'}, merging "
        f"{'on' if s['merging'] else 'off'}",
        f"lifted {s['n_lifted']} of {s['n_detections']} detections; {s['n_tracks']} tracks; "
        f"{s['n_objects']} objects in the model",
    ]
    if "precision" in s:
        lines.append(f"precision {measured(s['precision'], '.3f')}, recall {measured(s['recall'], '.3f')}, F1 {measured(s['f1'], '.3f')}")  # fmt: skip
    lines.append("blue: truth; orange: this frame's lifted boxes; bluish green: the model; "
                 "tracks: one colour per track id")  # fmt: skip
    log_about(rec, f"Worksite run on {scene.name}", lines)
    if scene.mesh is not None and scene.mesh.n_faces:
        log_mesh(rec, scene.mesh, scene.classes)
    if truth is not None and len(truth):
        log_boxes(rec, "world/truth", boxes_from_table(truth), truth["class"].tolist(),
                  colors=[TRUTH], static=True)  # fmt: skip
    frames = sorted((f for f in scene.frames if f.valid), key=lambda f: f.timestamp)
    if frames:
        path = np.array([f.camera.T_world_from_cam[:3, 3] for f in frames])
        rec.log("world/trajectory", rr.LineStrips3D([path], colors=[PREDICTED]), static=True)
    frustum = frustum_length(scene)
    lifted = result.lifted
    tracks = result.tracks
    events = result.events
    model_rows = events.sort_values("frame_id", kind="stable") if len(events) else events
    objects: dict[int, dict] = {}  # object id -> its latest event (the box after it)
    by_frame_lifted = dict(list(lifted.groupby("frame_id"))) if len(lifted) else {}
    by_frame_tracks = dict(list(tracks.groupby("frame_id"))) if len(tracks) else {}
    by_frame_events = dict(list(model_rows.groupby("frame_id"))) if len(model_rows) else {}
    for k, frame in enumerate(frames):
        fid = frame.frame_id
        for row in by_frame_events.get(fid, model_rows.iloc[:0]).to_dict("records"):
            objects[int(row["object_id"])] = row
        if k % frame_step:
            continue
        rec.set_time("frame", sequence=fid)
        log_camera(rec, frame.camera, frustum=frustum)
        heading = upright_heading(frame.camera.T_world_from_cam)
        if images is not None:
            rec.log("world/camera/image/rgb", rr.Image(images(fid)).compress(85))
        dets = by_frame_lifted.get(fid, lifted.iloc[:0])
        if len(dets):
            rec.log("world/camera/image/detections", rr.Boxes2D(
                array=dets[["x1", "y1", "x2", "y2"]].to_numpy(float), array_format=rr.Box2DFormat.XYXY,
                labels=[f"{c} ({r})" if r else c for c, r in zip(dets["class"], dets["reason"], strict=True)],
                colors=[PREDICTED]))  # fmt: skip
        else:
            rec.log("world/camera/image/detections", rr.Clear(recursive=False))
        good = dets[dets["reason"] == ""]
        log_boxes(rec, "world/lifted", _rows_as_boxes(good.to_dict("records")), good["class"].tolist(), colors=[PREDICTED])  # fmt: skip
        anchored = dets[np.isfinite(dets["anchor_side"].to_numpy(float))]
        cubes = [Box3D.from_upright([r.anchor_x, r.anchor_y, r.anchor_z], [r.anchor_side] * 3, heading)
                 for r in anchored.itertuples(index=False)]  # fmt: skip
        log_boxes(rec, "world/anchors", cubes, colors=[NEUTRAL], radius=0.005)
        live = by_frame_tracks.get(fid)
        if live is not None and len(live):
            shown = live[live["matched"]]
            log_boxes(
                rec, "world/tracks", _rows_as_boxes(shown.to_dict("records")),
                [f"{c} #{t}" + ("" if ok else " (tentative)") for c, t, ok in zip(shown["class"], shown["track_id"], shown["confirmed"], strict=True)],
                colors=track_colors(shown["track_id"]), radius=0.015,
            )  # fmt: skip
            rec.log("counts/tracks", rr.Scalars(float(len(live))))
        else:
            log_boxes(rec, "world/tracks", [])
        model = list(objects.values())
        log_boxes(rec, "world/model", _rows_as_boxes(model),
                  [f"{r['class']} {r['object_id']}" for r in model], colors=[KEPT], radius=0.02)  # fmt: skip
        rec.log("counts/objects", rr.Scalars(float(len(model))))


def record_worksite(scene, result, path, images=None, truth=None, frame_step: int = 1) -> Path:
    """A recording of a worksite run (``log_worksite``) in an .rrd file."""
    eye = scene_eye(scene, box_centres(truth))
    rec = new_recording("workbench_worksite", path, worksite_blueprint(eye))
    try:
        log_worksite(rec, scene, result, images, truth, frame_step)
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)
