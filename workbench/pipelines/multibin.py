"""Training and using MultiBin (``models.multibin``) on generated scenes with a level camera
(the harbour recipe): every k-th frame's fully visible objects (their instance-mask box
agrees with their projected true box, and it does not touch the image border, as the thesis
trains on fully visible objects only) are cropped and resized; the targets are the local
yaw through the box centre's ray and the true (h, w, l).

    result = train_multibin([Path("scenes/harbour_s1")], [Path("scenes/harbour_s3")],
                            Path("models/harbour_multibin"), MultiBinConfig(epochs=30))
    estimator = load_multibin(Path("models/harbour_multibin"))
    alpha, hwl, _ = estimator(image, boxes_2d, classes)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from workbench.boxes import box2d_from_points, iou_2d
from workbench.camera import project_camera_points
from workbench.config import from_dict
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color
from workbench.dataio.scene_folder import read_scene
from workbench.dataio.truth import with_moving_objects
from workbench.evaluate.metrics3d import (
    mse_dimensions,
    orientation_error,
    orientation_score,
    yaw_difference,
)
from workbench.lift import monocular as mono
from workbench.models import multibin as mb
from workbench.models.train import (
    EpochReport,
    configure_torch,
    load_optimizer_tensors,
    make_optimizer,
    run_epochs,
)
from workbench.pipelines.detection import data_hashes
from workbench.pipelines.scene_inputs import TruthBoxes, truth_boxes
from workbench.pipelines.training import (
    Checkpointer,
    check_split,
    read_task_model,
    resume_state,
    sample_fields,
)
from workbench.transforms import invert_pose

TASK = "multibin"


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


def validation_metrics(model: mb.MultiBinNet, samples: mb.MultiBinSamples) -> dict:
    """Table 4.2's OS, OE (deg) and MSE_d over the samples, and the median |d alpha| (deg)."""
    alpha, hwl, _ = mb.predict(model, samples.crops, samples.labels, samples.boxes)
    os_ = orientation_score(alpha, samples.alpha)
    return {
        "OS": os_,
        "OE_deg": math.degrees(orientation_error(os_)),
        "median_error_deg": float(np.degrees(np.median(yaw_difference(alpha, samples.alpha)))),
        "MSE_d": mse_dimensions(hwl, samples.hwl),
    }


@dataclass(frozen=True)
class MultiBinTrainResult:
    """The trained model, the epochs' reports and the manifest written."""

    model: mb.MultiBinNet
    reports: list[EpochReport]
    manifest: dict


def train_multibin(
    train_paths: list[Path],
    validation_paths: list[Path],
    out_dir: Path,
    config: mb.MultiBinConfig | None = None,
    resume: bool = False,
    progress: bool = True,
    on_epoch=None,
) -> MultiBinTrainResult:
    """Train MultiBin on generated scenes; OUT is a model folder (task "multibin") written
    after every checkpoint epoch. The class means of (h, w, l) come from the training data."""
    config = config or mb.MultiBinConfig()
    inputs = check_split(train_paths, validation_paths, out_dir)
    device = configure_torch(config.threads, config.device)
    train = mb.MultiBinSamples.concat([multibin_samples(p, config, progress) for p in train_paths])
    if not len(train):
        raise ValueError(f"{train_paths[0]}: no fully visible objects to train on")
    validation = (
        mb.MultiBinSamples.concat([multibin_samples(p, config, progress) for p in validation_paths])
        if validation_paths else None
    )  # fmt: skip
    if not config.classes:
        classes = tuple(sorted(set(train.labels.tolist())))
        means = tuple(tuple(float(v) for v in train.hwl[train.labels == c].mean(axis=0)) for c in classes)  # fmt: skip
        config = replace(config, classes=classes, mean_dims=means)
    state, previous = resume_state(out_dir, config, TASK) if resume else ({}, None)
    torch.manual_seed(config.seed)
    model = mb.MultiBinNet(config)
    if state.get("model") is not None:
        model.load_state_dict(state["model"])
    model.to(device)
    optimizer = make_optimizer(model, config)
    if state.get("optimizer"):
        load_optimizer_tensors(optimizer, state["optimizer"])
    hot_all = mb.one_hot(train.labels, config.classes)
    residual_all = mb.dimension_residuals(config, train.labels, train.hwl)
    aspect_all = mb.log_aspect(train.boxes)

    def batch_loss(idx, generator):
        crops = torch.from_numpy(train.crops[idx]).permute(0, 3, 1, 2).float().div(255.0)
        alpha = train.alpha[idx].copy()
        if config.flip_augment:
            flip = (torch.rand(len(idx), generator=generator) < 0.5).numpy()
            if flip.any():
                crops[flip] = crops[flip].flip(3)
                alpha[flip] = mb.flip_alpha(alpha[flip])
        covering, offsets = mb.encode_angles(alpha, config.n_bins, config.overlap)
        out = model(crops.to(device), torch.from_numpy(hot_all[idx]).to(device), torch.from_numpy(aspect_all[idx]).to(device))  # fmt: skip
        return mb.multibin_loss(
            *out, torch.from_numpy(covering).to(device),
            torch.from_numpy(offsets.astype(np.float32)).to(device),
            torch.from_numpy(residual_all[idx].astype(np.float32)).to(device), config,
        )  # fmt: skip

    def validate(report: EpochReport):
        if validation is not None and len(validation):
            report.validation.update(validation_metrics(model, validation))

    def describe(report: EpochReport) -> str:
        v, losses = report.validation, report.losses
        val = f"  val OE {v['OE_deg']:.1f} deg, median {v['median_error_deg']:.1f} deg, MSE_d {v['MSE_d']:.3f}" if v else ""  # fmt: skip
        return f"epoch {report.epoch}: loss {losses['total']:.4f} (conf {losses['confidence']:.3f}, orientation {losses['orientation']:.4f}, dims {losses['dimensions']:.4f}) {report.images_per_second:.0f} crops/s{val}"  # fmt: skip

    n_validation = len(validation) if validation is not None else 0
    fields = sample_fields(config, train_paths, validation_paths, len(train), n_validation, data_hashes(inputs))  # fmt: skip
    checkpointer = Checkpointer(out_dir, TASK, config, fields, inputs, previous, on_epoch)
    run_epochs(
        config, model, optimizer, len(train), batch_loss, state.get("epoch", 0), validate,
        checkpointer, describe if progress else None,
    )  # fmt: skip
    return MultiBinTrainResult(model.eval(), checkpointer.reports, checkpointer.manifest)


def multibin_config_from_dict(data: dict) -> mb.MultiBinConfig:
    """A MultiBinConfig from a manifest's config."""
    return from_dict(mb.MultiBinConfig, data)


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
    weights, _, config = read_task_model(Path(model_dir), TASK, multibin_config_from_dict, "MultiBin model")  # fmt: skip
    torch_device = configure_torch(threads, device)
    model = mb.MultiBinNet(config)
    model.load_state_dict(weights)
    return MultiBinEstimator(model.to(torch_device))
