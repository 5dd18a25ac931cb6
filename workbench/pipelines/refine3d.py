"""Training and using the learned 3D refinement (``models.refine3d``) from generated RGB-D
scenes: every k-th frame's noisy-oracle detections of true objects are anchored and carved
with the frame's true pose (so grid and target agree; at run time the stored, drifting pose
places the result in the world), and the targets are the Eq. 4-5 encodings of the object's
true box.

    result = train_refiner([Path("scenes/worksite_rgbd_s1")], [Path("scenes/..._s2")],
                           Path("models/worksite_refine3d"), Refine3DConfig(epochs=30))
    refiner = load_refiner(Path("models/worksite_refine3d"))
    run_worksite(scene, detections, WorksiteConfig(lifting="learned"), refiner)
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from workbench.config import from_dict
from workbench.dataio.frame_images import frame_image_path, read_frame_images
from workbench.dataio.images import read_color
from workbench.dataio.scene_folder import read_scene
from workbench.dataio.truth import read_truth_poses
from workbench.lift import rgbd
from workbench.models.refine3d import (
    Refine3DConfig,
    RefineSamples,
    VoxelRefiner,
    decoded_iou,
    flip_left_right,
    grid_channels,
    one_hot,
    predict_encodings,
    refine_loss,
)
from workbench.models.train import (
    EpochReport,
    configure_torch,
    load_optimizer_tensors,
    make_optimizer,
    run_epochs,
)
from workbench.pipelines.detection import data_hashes
from workbench.pipelines.scene_inputs import TruthBoxes, oracle_detections
from workbench.pipelines.training import (
    Checkpointer,
    check_split,
    read_task_model,
    resume_state,
    sample_fields,
)
from workbench.structs import Box3D, Camera

TASK = "refine3d"


def refine_samples(
    scene_dir: Path,
    config: Refine3DConfig,
    lift: rgbd.RgbdLiftConfig | None = None,
    oracle: str = "default",
    progress: bool = False,
) -> RefineSamples:
    """Carved grids and Eq. 4-5 targets of the noisy oracle's true detections in every
    ``config.frame_step``-th frame of a generated scene (truth objects and true poses)."""
    lift = replace(lift or rgbd.RgbdLiftConfig(), grid_size=config.grid_size)
    scene = read_scene(scene_dir, load_mesh=False)
    if scene.truth is None:
        raise ValueError(f"{scene_dir}: no truth/objects.parquet; refine3d trains on generated scenes")  # fmt: skip
    poses = read_truth_poses(scene_dir) or {}
    truth_box = TruthBoxes(scene)
    frames = [f for f in scene.frames if f.valid and f.depth_path][:: config.frame_step]
    keep_ids = {f.frame_id for f in frames}
    detections = oracle_detections(replace(scene, frames=tuple(frames)), oracle)
    detections = detections[detections["frame_id"].isin(keep_ids) & (detections["truth_object_id"] >= 0)]  # fmt: skip
    by_frame = dict(list(detections.groupby("frame_id")))
    states, rgbs, labels, targets, anchors, truths, source = [], [], [], [], [], [], []
    iterator = frames
    if progress:
        iterator = tqdm(frames, desc=f"{scene.name}: carving", unit="frame", leave=False)
    for frame in iterator:
        dets = by_frame.get(frame.frame_id)
        if dets is None:
            continue
        camera = Camera(frame.camera.intrinsics, frame.camera.distortion, poses.get(frame.frame_id, frame.camera.T_world_from_cam))  # fmt: skip
        depth, _ = read_frame_images(scene, frame)
        color = read_color(frame_image_path(scene, frame, "color"))
        b2 = dets[["x1", "y1", "x2", "y2"]].to_numpy(float)
        a = rgbd.frustum_anchors(b2, depth, camera, None, lift.min_depth_pixels, lift.border_px)
        cubes = rgbd.anchor_boxes_world(a, camera.T_world_from_cam)
        truth_ids = dets["truth_object_id"].to_numpy()
        hits = {i: truth_box(frame.frame_id, int(truth_ids[i])) for i in np.flatnonzero(a.valid)}
        ok = [i for i, hit in hits.items() if hit is not None]
        if not ok:
            continue
        valid = [cubes[i] for i in ok]
        carving = rgbd.carve(valid, depth, camera, color, b2[ok], None, lift.grid_size, lift.surface_band_voxels)  # fmt: skip
        states.append(carving.state)
        rgbs.append(carving.rgb)
        for k, i in enumerate(ok):
            box = hits[i][0]
            labels.append(str(dets["class"].iloc[i]))
            targets.append(rgbd.encode_box(valid[k], box))
            anchors.append([*valid[k].center, valid[k].size[0], valid[k].yaw])
            truths.append([*box.center, *box.size, box.yaw])
            source.append((scene.name, int(frame.frame_id), int(dets["det_id"].iloc[i])))
    G = lift.grid_size
    return RefineSamples(
        np.concatenate(states) if states else np.zeros((0, G, G, G), np.uint8),
        np.concatenate(rgbs) if rgbs else np.zeros((0, G, G, G, 3), np.uint8),
        np.array(labels, dtype=object),
        np.array(targets, dtype=np.float64).reshape(-1, 6),
        np.array(anchors, dtype=np.float64).reshape(-1, 5),
        np.array(truths, dtype=np.float64).reshape(-1, 7),
        source,
    )


@dataclass(frozen=True)
class RefineTrainResult:
    """The trained model, the epochs' reports and the manifest written."""

    model: VoxelRefiner
    reports: list[EpochReport]
    manifest: dict


def train_refiner(
    train_paths: list[Path],
    validation_paths: list[Path],
    out_dir: Path,
    config: Refine3DConfig | None = None,
    resume: bool = False,
    progress: bool = True,
    on_epoch=None,
) -> RefineTrainResult:
    """Train the 3D refinement on generated scenes; OUT is a model folder (task "refine3d")
    written after every checkpoint epoch. Validation reports the decoded boxes' mean IoU_vol
    with the truth and the share above 0.5."""
    config = config or Refine3DConfig()
    inputs = check_split(train_paths, validation_paths, out_dir)
    device = configure_torch(config.threads, config.device)
    train = RefineSamples.concat(
        [refine_samples(p, config, progress=progress) for p in train_paths]
    )
    if not len(train):
        raise ValueError(f"{train_paths[0]}: no detections with depth to train on")
    validation = (
        RefineSamples.concat([refine_samples(p, config, progress=progress) for p in validation_paths])
        if validation_paths else None
    )  # fmt: skip
    if not config.classes:
        config = replace(config, classes=tuple(sorted(set(train.labels.tolist()))))
    state, previous = resume_state(out_dir, config, TASK) if resume else ({}, None)
    torch.manual_seed(config.seed)
    model = VoxelRefiner(config)
    if state.get("model") is not None:
        model.load_state_dict(state["model"])
    model.to(device)
    optimizer = make_optimizer(model, config)
    if state.get("optimizer"):
        load_optimizer_tensors(optimizer, state["optimizer"])
    hot_all = one_hot(train.labels, config.classes)

    def batch_loss(idx, generator):
        grids = torch.from_numpy(grid_channels(train.state[idx], train.rgb[idx]))
        target = torch.from_numpy(train.targets[idx].astype(np.float32))
        if config.flip_augment:
            flip = torch.rand(len(idx), generator=generator) < 0.5
            if flip.any():
                g, t = flip_left_right(grids[flip], target[flip])
                grids, target = grids.clone(), target.clone()
                grids[flip], target[flip] = g, t
        hot = torch.from_numpy(hot_all[idx])
        return refine_loss(model(grids.to(device), hot.to(device)), target.to(device), config)

    def validate(report: EpochReport):
        if validation is None or not len(validation):
            return
        iou = decoded_iou(validation, predict_encodings(model, validation.state, validation.rgb, validation.labels))  # fmt: skip
        report.validation.update({"mean_iou": float(iou.mean()), "iou50": float((iou > 0.5).mean())})  # fmt: skip

    def describe(report: EpochReport) -> str:
        v = report.validation
        val = f"  val mean IoU {v['mean_iou']:.3f}, > 0.5 {v['iou50']:.3f}" if v else ""
        return f"epoch {report.epoch}: loss {report.losses['total']:.4f} (position {report.losses['position']:.4f}, size {report.losses['size']:.4f}) {report.images_per_second:.0f} grids/s{val}"  # fmt: skip

    n_validation = len(validation) if validation is not None else 0
    fields = sample_fields(config, train_paths, validation_paths, len(train), n_validation, data_hashes(inputs))  # fmt: skip
    checkpointer = Checkpointer(out_dir, TASK, config, fields, inputs, previous, on_epoch)
    run_epochs(
        config, model, optimizer, len(train), batch_loss, state.get("epoch", 0), validate,
        checkpointer, describe if progress else None,
    )  # fmt: skip
    return RefineTrainResult(model.eval(), checkpointer.reports, checkpointer.manifest)


def refine_config_from_dict(data: dict) -> Refine3DConfig:
    """A Refine3DConfig from a manifest's config."""
    return from_dict(Refine3DConfig, data)


class Refiner:
    """A trained refinement as ``lift_frame``'s refiner: (carving, anchor cubes, labels) ->
    boxes decoded from the predicted encodings."""

    def __init__(self, model: VoxelRefiner):
        self.model = model.eval()
        self.grid_size = model.config.grid_size

    def __call__(self, carving: rgbd.Carving, cubes: list[Box3D], labels) -> list[Box3D]:
        encodings = predict_encodings(self.model, carving.state, carving.rgb, np.asarray(labels))
        return [rgbd.decode_box(cube, e) for cube, e in zip(cubes, encodings, strict=True)]


def load_refiner(model_dir: Path, device: str = "cpu", threads: int = 2) -> Refiner:
    """The refiner of a model folder (task "refine3d")."""
    weights, _, config = read_task_model(Path(model_dir), TASK, refine_config_from_dict, "3D refinement")  # fmt: skip
    torch_device = configure_torch(threads, device)
    model = VoxelRefiner(config)
    model.load_state_dict(weights)
    return Refiner(model.to(torch_device))
