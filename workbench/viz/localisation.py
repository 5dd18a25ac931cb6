"""Recording a localisation run: the room's boxes, the stored camera trajectory (blue) and
the localised one (orange) as lines, and on the `frame` timeline both cameras, the image
with the predicted control points and box edges (orange) beside the labelled ones (blue),
and the rotation and translation errors as scalars.

Entities: /world/boxes (static), /world/trajectory/{stored,localised} (static),
/world/camera (the stored camera, its image and the points), /world/localised (the
estimated camera's position), /errors/{rotation_deg,translation_cm}, /about.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.box_table import boxes_from_table
from workbench.boxes import BOX_EDGES
from workbench.dataio.summary_json import measured
from workbench.palette import PREDICTED, TRUTH
from workbench.viz.common import (
    _rr,
    frustum_length,
    image_and_series_blueprint,
    log_about,
    log_boxes,
    log_camera,
    log_mesh,
    new_recording,
    scene_eye,
)

EDGES = np.array(BOX_EDGES)  # the 12 edges of a box as corner indices


def localisation_blueprint(eye: dict | None = None):
    """The 3D room with both trajectories, the image with the points, the error curves."""
    return image_and_series_blueprint(eye, "/errors", "camera error")


def box_edges(points: np.ndarray) -> np.ndarray:
    """(K, 9, 2) control points -> (K * 12, 2, 2) segments of each box's edges."""
    points = np.asarray(points, np.float64).reshape(-1, 9, 2)
    return points[:, EDGES].reshape(-1, 2, 2)


def _points_of(table, frame_id: int) -> np.ndarray:
    rows = table[table["frame_id"] == frame_id]
    columns = [f"{a}{k}" for k in range(9) for a in ("u", "v")]
    return rows[columns].to_numpy(np.float64).reshape(-1, 9, 2)


def log_localisation(rec, scene, labels, result, images=None) -> None:
    """Log a ``pipelines.localisation.LocalisationResult`` of ``scene`` (with its label
    dataset ``labels``) into ``rec``; ``images(frame)`` gives a frame's RGB image."""
    rr = _rr()
    rec.send_blueprint(localisation_blueprint(scene_eye(scene)))
    summary = result.summary
    log_about(
        rec,
        f"Localisation of {scene.name}",
        [
            f"frames localised: {summary['n_localised']} of {summary['n_frames']}",
            f"median camera error: {measured(summary['median_rotation_error_deg'], '.2f', ' deg')}, "
            f"{measured(summary['median_translation_error_cm'], '.1f', ' cm')}",
            f"5-px accuracy: {measured(summary['acc5_mesh'], '.3f')} (mesh), "
            f"{measured(summary['acc5_points'], '.3f')} (9 points)",
            "blue: stored cameras and labelled points; orange: localised cameras and "
            "predicted points",
        ],
    )
    if scene.mesh is not None and scene.mesh.n_faces:
        log_mesh(rec, scene.mesh, scene.classes)
    kept = labels.objects[labels.objects["kept"]]
    log_boxes(rec, "world/boxes", boxes_from_table(kept), kept["class"].tolist(), static=True)
    stored = {f.frame_id: f.camera for f in scene.frames}
    poses = result.poses
    located = poses[poses["status"] == ""]
    centres = {
        int(fid): np.asarray(T, np.float64).reshape(4, 4)[:3, 3]
        for fid, T in zip(located["frame_id"], located["T_world_from_cam"], strict=True)
    }
    track = np.array([stored[f].T_world_from_cam[:3, 3] for f in poses["frame_id"]])
    if len(track):
        rec.log("world/trajectory/stored", rr.LineStrips3D([track], colors=[TRUTH]), static=True)
    if centres:
        line = np.array(list(centres.values()))
        rec.log(
            "world/trajectory/localised",
            rr.Points3D(line, colors=[PREDICTED], radii=rr.Radius.ui_points(3.0)),
            static=True,
        )
    frustum = frustum_length(scene)
    kept_labels = labels.frame_labels[labels.frame_labels["kept"]]
    for row in poses.itertuples(index=False):
        frame_id = int(row.frame_id)
        rec.set_time("frame", sequence=frame_id)
        camera = stored[frame_id]
        log_camera(rec, camera, frustum=frustum)
        if images is not None:
            rec.log("world/camera/image/rgb", rr.Image(images(frame_id)).compress(85))
        truth = _points_of(kept_labels, frame_id)
        predicted = _points_of(result.keypoints, frame_id)
        for name, points, color in (
            ("labelled", truth, TRUTH),
            ("predicted", predicted, PREDICTED),
        ):
            entity = f"world/camera/image/{name}"
            if len(points):
                rec.log(f"{entity}/points", rr.Points2D(points.reshape(-1, 2), colors=[color]))
                rec.log(f"{entity}/edges", rr.LineStrips2D(box_edges(points), colors=[color]))
            else:
                rec.log(entity, rr.Clear(recursive=True))
        if frame_id in centres:
            rec.log("world/localised", rr.Points3D([centres[frame_id]], colors=[PREDICTED],
                                                    radii=rr.Radius.ui_points(8.0)))  # fmt: skip
            rec.log("errors/rotation_deg", rr.Scalars(float(row.rotation_error_deg)))
            rec.log("errors/translation_cm", rr.Scalars(float(row.translation_error_cm)))
        else:
            rec.log("world/localised", rr.Clear(recursive=False))


def record_localisation(scene, labels, result, path, images=None) -> Path:
    """A recording of a localisation run (``log_localisation``) in an .rrd file."""
    rec = new_recording("workbench_localisation", path, localisation_blueprint(scene_eye(scene)))
    try:
        log_localisation(rec, scene, labels, result, images)
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)
