"""Rerun logging for every stage: the only package that imports rerun, one module per stage.

Reading, computing and logging are kept apart (as rerun's examples do): these functions
take parsed data and stage outputs and log them; images come from a caller's
``images(frame)`` (``dataio.scene_folder.read_frame_media``). Entity layout:

    /world/mesh                 the reconstruction (static), coloured by class or instance
    /world/truth                true boxes (static)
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

Blueprints open the 3D view at the first camera, looking at the objects (``scene_eye``).
"""

from workbench.viz.backprojection import record_backprojection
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
from workbench.viz.detection import TrainingRecorder, record_detections
from workbench.viz.labels import (
    label_blueprint,
    log_control_points,
    log_labels,
    log_sweeps,
    record_labels,
)
from workbench.viz.scene import log_scene_static, record_scene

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
    "record_detections",
    "TrainingRecorder",
]
