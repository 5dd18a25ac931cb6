"""Training (``MULTIBIN``, the task that ``pipelines.train`` runs) and using MultiBin
(``models.multibin``) on generated scenes with a level camera
(the harbour recipe): every k-th frame's fully visible objects (their instance-mask box
agrees with their projected true box, and it does not touch the image border, as the thesis
trains on fully visible objects only) are cropped and resized; the targets are the local
yaw through the box centre's ray and the true (h, w, l).

    result = train.main("multibin", MultiBinConfig(epochs=30), [Path("scenes/harbour_s1")],
                        [Path("scenes/harbour_s3")], Path("models/harbour_multibin"))
    estimator = load_multibin(Path("models/harbour_multibin"))
    alpha, hwl, _ = estimator(image, boxes_2d, classes)
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from workbench.boxes import box2d_from_points, iou_2d
from workbench.camera import project_camera_points
from workbench.config import from_dict
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color
from workbench.dataio.scene_folder import read_scene
from workbench.dataio.truth import with_moving_objects
from workbench.lift import monocular as mono
from workbench.models import multibin as mb
from workbench.models.optimisation import configure_torch
from workbench.pipelines.scene_inputs import TruthBoxes, truth_boxes
from workbench.pipelines.training import TrainingTask, load_weights, read_task_model, sample_fields
from workbench.transforms import invert_pose


def multibin_samples(scene_dir: Path, config: mb.MultiBinConfig, progress: bool = False) -> mb.MultiBinSamples:  # fmt: skip
    """Crops and targets of the fully visible objects in every ``config.frame_step``-th frame
    of a generated scene (see the module docstring)."""
    scene = read_scene(scene_dir, load_mesh=False)
    if scene.truth is None:
        raise ValueError(f"{scene_dir}: no truth/objects.parquet; MultiBin trains on generated scenes")  # fmt: skip
    frames = [f for f in scene.frames if f.valid][:: config.frame_step]
    scene = replace(scene, frames=tuple(frames))
    truth_2d = truth_boxes(with_moving_objects(scene), progress=progress)
    lookup = TruthBoxes(scene)
    by_frame = dict(list(truth_2d.groupby("frame_id")))
    crops, labels, alphas, dims, kept_boxes, source = [], [], [], [], [], []
    for frame in frames:
        rows = by_frame.get(frame.frame_id)
        if rows is None:
            continue
        K = frame.camera.intrinsics
        T_cam = invert_pose(frame.camera.T_world_from_cam)
        boxes = rows[["x1", "y1", "x2", "y2"]].to_numpy(float)
        keep = []
        for i, object_id in enumerate(rows["object_id"].to_numpy()):
            hit = lookup(frame.frame_id, int(object_id))
            if hit is None:
                continue
            world, _ = hit
            corners = world.corners() @ T_cam[:3, :3].T + T_cam[:3, 3]
            if corners[:, 2].min() <= 0.5:
                continue
            uv, _ = project_camera_points(frame.camera, corners)
            projected = np.clip(box2d_from_points(uv), -0.5, [K.width - 0.5, K.height - 0.5] * 2)
            b = boxes[i]
            sides_ok = min(b[2] - b[0], b[3] - b[1]) >= config.min_box_px
            inside = b[0] > 1 and b[1] > 1 and b[2] < K.width - 2 and b[3] < K.height - 2
            if sides_ok and inside and iou_2d(projected, b)[0, 0] >= config.min_visible_iou:
                hwl, _, ry = mono.camera_boxes_from_upright(world.center, world.size, [world.yaw], T_cam)  # fmt: skip
                keep.append(i)
                labels.append(str(rows["class"].iloc[i]))
                alphas.append(mono.local_yaw(ry, mono.box_centre_columns(b), mono.pinhole_projection(K.K))[0])  # fmt: skip
                dims.append(hwl[0])
                kept_boxes.append(b)
                source.append((scene.name, int(frame.frame_id), int(object_id)))
        if keep:
            image = read_color(frame_image_path(scene, frame, "color"))
            crops.append(mb.crop_boxes(image, boxes[keep], config.crop_size))
    S = config.crop_size
    return mb.MultiBinSamples(
        np.concatenate(crops) if crops else np.zeros((0, S, S, 3), np.uint8),
        np.array(labels, dtype=object), np.array(alphas, dtype=np.float64),
        np.array(dims, dtype=np.float64).reshape(-1, 3),
        np.array(kept_boxes, dtype=np.float64).reshape(-1, 4), source,
    )  # fmt: skip


def training_samples(config: mb.MultiBinConfig, paths: list[Path], like=None, progress=None) -> mb.MultiBinSamples:  # fmt: skip
    """MultiBin's samples of the scenes ``paths`` (progress bars when ``progress``)."""
    return mb.MultiBinSamples.concat([multibin_samples(p, config, progress is not None) for p in paths])  # fmt: skip


def with_classes(config: mb.MultiBinConfig, samples: mb.MultiBinSamples) -> mb.MultiBinConfig:
    """``config`` with the training data's classes and their mean (h, w, l) when it names
    no classes."""
    if config.classes:
        return config
    classes = tuple(sorted(set(samples.labels.tolist())))
    means = tuple(tuple(float(v) for v in samples.hwl[samples.labels == c].mean(axis=0)) for c in classes)  # fmt: skip
    return replace(config, classes=classes, mean_dims=means)


def validation_summary(v: dict) -> str:
    """MultiBin's validation in one line."""
    return f"validation: OS {v['OS']:.4f} (OE {v['OE_deg']:.1f} deg), median yaw error {v['median_error_deg']:.1f} deg, MSE_d {v['MSE_d']:.4f}"  # fmt: skip


def multibin_config_from_dict(data: dict) -> mb.MultiBinConfig:
    """A MultiBinConfig from a manifest's config."""
    return from_dict(mb.MultiBinConfig, data)


MULTIBIN = TrainingTask(
    "multibin", mb.MultiBinConfig, training_samples, "no fully visible object to train on",
    sample_fields, mb.train_multibin_net, complete=with_classes, summary=validation_summary,
)  # fmt: skip


class MultiBinEstimator:
    """A trained MultiBin as a function: (image, boxes (N, 4), classes (N,)) -> local yaw
    (N,), (h, w, l) (N, 3) and bin confidences (N, n); ``frame`` is accepted and unused (the
    estimator protocol of ``pipelines.mono3d``)."""

    def __init__(self, model: mb.MultiBinNet):
        self.model = model.eval()

    def __call__(self, image: np.ndarray, boxes: np.ndarray, classes, frame=None):
        crops = mb.crop_boxes(image, boxes, self.model.config.crop_size)
        return mb.predict(self.model, crops, classes, boxes)


def load_multibin(model_dir: Path, device: str = "cpu", threads: int = 2) -> MultiBinEstimator:
    """The estimator of a model folder (task "multibin")."""
    weights, _, config = read_task_model(Path(model_dir), "multibin", multibin_config_from_dict, "MultiBin model")  # fmt: skip
    torch_device = configure_torch(threads, device)
    model = load_weights(mb.MultiBinNet(config), weights, model_dir)
    return MultiBinEstimator(model.to(torch_device))
