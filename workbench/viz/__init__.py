"""Rerun logging for every stage: the only package that imports rerun, one module per stage.

Reading, computing and logging are kept apart (as rerun's examples do): these functions
take parsed data and stage outputs and log them; images come from a caller's
``images(frame)`` (``dataio.scene_folder.read_frame_media``). Entity layout:

    /world/mesh/objects         the reconstruction's labelled surface (static), by class
    /world/mesh/structure       its unlabelled surface (walls, floor, seabed): hide it to see in
    /world/truth                true boxes (static)
    /about                      what the recording holds: stage, frames recorded, colours
    /world/labels/kept|dropped  the label stage's 3D boxes, the reason as the label
    /world/camera               the frame's camera: Transform3D + Pinhole, on timeline `frame`
    /world/camera/image         rgb, depth, instance images of the frame
    /world/camera/image/control_points, /boxes   projected 9 points and 2D boxes
    /counts/<reason>            per-frame label counts (scalars on `frame`)
    /sweeps/<object>            alignment sweeps: box volume against yaw offset (timeline `sweep_offset_deg`)
    /train/loss/<term>, /validation/AP/<metric>, /validation/samples/<k>
                                detector training (timeline `epoch`, ``viz.detection``)
    /camera/detections, /camera/missed, /ap
                                a detector run on a scene (timeline `frame`)

Blueprints, one per stage, open the 3D view at the first camera, looking at the objects
(``scene_eye``), with the camera's frustum drawn; depth images stay out of the 3D view.
Colours are ``workbench.palette`` (Okabe-Ito).
"""

from workbench.viz.backprojection import log_backprojection, record_backprojection
from workbench.viz.common import (
    default_blueprint,
    log_boxes,
    log_camera,
    log_counts,
    log_images,
    log_mesh,
    new_recording,
    scene_eye,
)
from workbench.viz.detection import TrainingRecorder, log_detections, record_detections
from workbench.viz.labels import (
    label_blueprint,
    log_control_points,
    log_labels,
    log_sweeps,
    record_labels,
)
from workbench.viz.scene import log_scene, log_scene_static, record_scene

__all__ = [
    "new_recording",
    "default_blueprint",
    "scene_eye",
    "label_blueprint",
    "log_mesh",
    "log_boxes",
    "log_camera",
    "log_images",
    "log_control_points",
    "log_counts",
    "log_sweeps",
    "log_scene_static",
    "record_scene",
    "record_labels",
    "log_labels",
    "record_backprojection",
    "log_backprojection",
    "log_scene",
    "record_detections",
    "log_detections",
    "TrainingRecorder",
]
