"""Recording a reconstruction: every registered camera as a frustum (static), the sparse
points coloured by reprojection error (the dropped ones apart, their reason as the label),
the mesh, and per frame the image on the `frame` timeline.

Entities: /world/cameras/<frame_id> (static frustums), /world/camera (the current frame's
camera and image), /world/points/kept, /world/points/dropped, /world/mesh/structure,
/about.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.palette import DROPPED, KEPT, PREDICTED
from workbench.viz.common import (
    _rr,
    frame_time_panel,
    frustum_length,
    log_about,
    log_camera,
    log_mesh,
    new_recording,
    scene_eye,
    spatial_3d_view,
)

ERROR_SCALE_PX = 2.0  # error at which a point's colour reaches the far end of the ramp


def error_colors(errors: np.ndarray, scale_px: float = ERROR_SCALE_PX) -> np.ndarray:
    """(N, 3) uint8: bluish green at 0 px to orange at ``scale_px`` and beyond."""
    t = np.clip(np.nan_to_num(np.asarray(errors, np.float64), nan=scale_px) / scale_px, 0, 1)
    low, high = np.array(KEPT, np.float64), np.array(PREDICTED, np.float64)
    return np.rint(low + t[:, None] * (high - low)).astype(np.uint8)


def sfm_blueprint(eye: dict | None = None):
    """3D view (cameras, points, mesh) beside the current image and the about note."""
    import rerun.blueprint as rrb  # heavy: loaded on first use, so importing this module stays cheap

    return rrb.Blueprint(
        rrb.Horizontal(
            spatial_3d_view(eye),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/world/camera/image", name="image"),
                rrb.TextDocumentView(origin="/about", name="about"),
                row_shares=[3, 1],
            ),
            column_shares=[3, 2],
        ),
        frame_time_panel(),
        collapse_panels=True,
    )


def log_reconstruction(rec, result, images=None) -> None:
    """Log a ``pipelines.reconstruct.Reconstruction`` into ``rec``; ``images`` are the input
    images (RGB, input order) logged on their frame."""
    rr = _rr()
    scene = result.scene
    rec.send_blueprint(sfm_blueprint(scene_eye(scene)))
    points = result.points
    kept = points[points["reason"] == ""]
    dropped = points[points["reason"] != ""]
    log_about(
        rec,
        f"Reconstruction {scene.name} ({result.report['backend']})",
        [
            f"registered frames: {len(scene.frames)} of {len(result.images)} images",
            f"points: {len(kept)} kept, {len(dropped)} dropped (label: the reason)",
            f"scale: {result.report['scale']}",
            f"kept points coloured by reprojection error: bluish green 0 px to orange "
            f">= {ERROR_SCALE_PX:g} px; dropped points vermillion; cameras as frustums",
        ],
    )
    if scene.mesh is not None and scene.mesh.n_faces:
        log_mesh(rec, scene.mesh)
    if len(kept):
        rec.log(
            "world/points/kept",
            rr.Points3D(kept[["x", "y", "z"]].to_numpy(np.float32),
                        colors=error_colors(kept["error_px"].to_numpy()), radii=rr.Radius.ui_points(3.0)),
            static=True,
        )  # fmt: skip
    if len(dropped):
        finite = np.all(np.isfinite(dropped[["x", "y", "z"]].to_numpy()), axis=1)
        part = dropped[finite]
        rec.log(
            "world/points/dropped",
            rr.Points3D(part[["x", "y", "z"]].to_numpy(np.float32), colors=[DROPPED],
                        labels=part["reason"].tolist(), show_labels=False,
                        radii=rr.Radius.ui_points(2.0)),
            static=True,
        )  # fmt: skip
    frustum = frustum_length(scene)
    for frame in scene.frames:
        rec.set_time("frame", sequence=frame.frame_id)
        log_camera(rec, frame.camera, entity=f"world/cameras/{frame.frame_id:06d}", frustum=frustum)
        log_camera(rec, frame.camera, frustum=frustum)
        if images is not None:
            rec.log("world/camera/image/rgb", rr.Image(images[frame.frame_id]).compress(85))


def record_reconstruction(result, images, path) -> Path:
    """A recording of a reconstruction (``log_reconstruction``) in an .rrd file; the 3D view
    opens at the first camera looking at the points."""
    blueprint = sfm_blueprint(scene_eye(result.scene))
    rec = new_recording("workbench_reconstruction", path, blueprint)
    try:
        log_reconstruction(rec, result, images)
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)
