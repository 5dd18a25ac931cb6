"""Recording a scene: its mesh and true boxes (static), and per frame its camera (a frustum
in the 3D view) and images."""

from __future__ import annotations

from pathlib import Path

from workbench.box_table import boxes_from_table
from workbench.viz.common import (
    TRUTH,
    box_centres,
    default_blueprint,
    describe_frames,
    frustum_length,
    log_about,
    log_boxes,
    log_camera,
    log_images,
    log_mesh,
    new_recording,
    scene_eye,
)


def log_scene_static(rec, scene) -> None:
    """The parts of a scene that do not change over time: its mesh and its true boxes."""
    if scene.mesh is not None and scene.mesh.n_faces:
        log_mesh(rec, scene.mesh, scene.classes)
    if scene.truth is not None:
        labels = [
            f"{c} {i}" for c, i in zip(scene.truth["class"], scene.truth["object_id"], strict=True)
        ]
        colors = [TRUTH] * len(scene.truth)
        log_boxes(
            rec,
            "world/truth",
            boxes_from_table(scene.truth),
            labels=labels,
            colors=colors,
            static=True,
        )


def log_scene(rec, scene, images=None, max_frames: int | None = None, frame_step: int = 1) -> str:
    """Log a scene into ``rec``: mesh parts, truth boxes, an "about" note, and per frame its
    camera and images (``images(frame)``: log_images arguments). Returns which frames were
    recorded."""
    rec.send_blueprint(default_blueprint(scene_eye(scene, box_centres(scene.truth))))
    log_scene_static(rec, scene)
    frames = scene.frames[:max_frames:frame_step]
    recorded = describe_frames(len(frames), len(scene.frames), frame_step)
    log_about(rec, f"Scene {scene.name}", [f"frames recorded: {recorded}", "truth boxes blue"])
    frustum = frustum_length(scene)
    for frame in frames:
        rec.set_time("frame", sequence=frame.frame_id)
        if frame.valid:
            log_camera(rec, frame.camera, frustum=frustum)
            if images is not None:
                log_images(rec, **images(frame))
    return recorded


def record_scene(
    scene, path, images=None, max_frames: int | None = None, frame_step: int = 1
) -> Path:
    """A recording of a scene (``log_scene``) in an .rrd file. The 3D view opens at the
    first camera, looking at the objects."""
    rec = new_recording(
        "workbench_scene", path, default_blueprint(scene_eye(scene, box_centres(scene.truth)))
    )
    try:
        log_scene(rec, scene, images, max_frames, frame_step)
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)
