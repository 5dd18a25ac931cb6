"""Training (``REFINE3D``, the task that ``pipelines.train`` runs) and using the learned 3D
refinement (``models.refine3d``) from generated RGB-D scenes: every k-th frame's noisy-oracle detections of true objects are anchored and carved
with the frame's true pose (so grid and target agree; at run time the stored, drifting pose
places the result in the world), and the targets are the Eq. 4-5 encodings of the object's
true box.

    result = train.main("refine3d", Refine3DConfig(epochs=30), [Path("scenes/worksite_rgbd_s1")],
                        [Path("scenes/..._s2")], Path("models/worksite_refine3d"))
    refiner = load_refiner(Path("models/worksite_refine3d"))
    run_worksite(scene, detections, WorksiteConfig(lifting="learned"), refiner)
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from workbench.boxes import iou_3d
from workbench.config import from_dict
from workbench.dataio.frame_images import frame_image_path, read_frame_images
from workbench.dataio.images import read_color
from workbench.dataio.scene_folder import read_scene
from workbench.dataio.truth import read_truth_poses
from workbench.lift import rgbd
from workbench.lift.anchor_coding import decode_box, encode_box
from workbench.models.optimisation import configure_torch
from workbench.models.refine3d import (
    Refine3DConfig,
    RefineSamples,
    VoxelRefiner,
    apply_corrections,
    n_encoding,
    predict_refinement,
    quality_target,
    train_voxel_refiner,
)
from workbench.pipelines.scene_inputs import TruthBoxes, oracle_detections, priors_from_scenes
from workbench.pipelines.training import TrainingTask, load_weights, read_task_model, sample_fields
from workbench.pipelines.worksite_truth import measurable_by, measurable_truth_2d
from workbench.structs import Box3D, Camera, ClassSize, SizePriors

# The pixels a truth object needs in a frame for the box quality to count it as measurable:
# ``WorksiteConfig.min_truth_pixels``, the benchmark's rule.
MIN_TRUTH_PIXELS = 50


def priors_config(priors: SizePriors) -> tuple:
    """Size priors as ``Refine3DConfig.size_priors`` holds them."""
    return tuple((name, *map(float, size.mean), *map(float, size.std), int(size.count))
                 for name, size in sorted(priors.classes.items()))  # fmt: skip


def config_priors(config: Refine3DConfig) -> SizePriors | None:
    """The size priors of a config (None when it holds none)."""
    if not config.size_priors:
        return None
    return SizePriors({row[0]: ClassSize(np.array(row[1:4]), np.array(row[4:7]), int(row[7])) for row in config.size_priors})  # fmt: skip


def refine_samples(
    scene_dir: Path,
    config: Refine3DConfig,
    lift: rgbd.RgbdLiftConfig | None = None,
    oracle: str = "default",
    progress: bool = False,
    priors: SizePriors | None = None,
) -> RefineSamples:
    """Carved grids and Eq. 4-5 targets of the noisy oracle's true detections in every
    ``config.frame_step``-th frame of a generated scene (truth objects and true poses), on
    the frustum cubes or (``config.anchors`` "geometric") on cubes around the geometric
    lifting's boxes with ``priors`` (detections it refuses are left out). With
    ``config.predict_quality`` the oracle's detections of no object are kept too, with no
    box to regress, and every row's box-quality target is that of its geometric box's
    IoU_vol with its object where the frame's sensor measures the object
    (``worksite_truth.measurable_by``), else 0."""
    lift = replace(lift or rgbd.RgbdLiftConfig(), grid_size=config.grid_size)
    scene = read_scene(scene_dir, load_mesh=False)
    if scene.truth is None:
        raise ValueError(f"{scene_dir}: no truth/objects.parquet; refine3d trains on generated scenes")  # fmt: skip
    poses = read_truth_poses(scene_dir) or {}
    truth_box = TruthBoxes(scene)
    frames = [f for f in scene.frames if f.valid and f.depth_path][:: config.frame_step]
    keep_ids = {f.frame_id for f in frames}
    kept_frames = replace(scene, frames=tuple(frames))
    detections = oracle_detections(kept_frames, oracle)
    detections = detections[detections["frame_id"].isin(keep_ids) & (config.predict_quality | (detections["truth_object_id"] >= 0))]  # fmt: skip
    measured = set()
    if config.predict_quality:
        truth_2d = measurable_by(measurable_truth_2d(kept_frames), kept_frames, lift.border_px, MIN_TRUTH_PIXELS)  # fmt: skip
        measured = set(zip(truth_2d["frame_id"].tolist(), truth_2d["object_id"].tolist(), strict=True))  # fmt: skip
    by_frame = dict(list(detections.groupby("frame_id")))
    states, rgbs, labels, targets, anchors, truths, source, starts = [], [], [], [], [], [], [], []
    quality, regress = [], []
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
        candidates = np.flatnonzero(a.valid)
        geometric = {}
        if config.anchors == "geometric":
            labels_here, reason = dets["class"].to_numpy(), a.reason.copy()
            rgbd.geometric_lift(camera, depth, b2, labels_here, candidates, lift, priors, cubes, reason)  # fmt: skip
            candidates = [i for i in candidates if cubes[i] is not None]
            for i in candidates:
                geometric[i] = cubes[i]
                cubes[i] = rgbd.cube_around(cubes[i], config.anchor_margin)
        truth_ids = dets["truth_object_id"].to_numpy()
        hits = {i: truth_box(frame.frame_id, int(truth_ids[i])) if truth_ids[i] >= 0 else None for i in candidates}  # fmt: skip
        ok = [i for i, hit in hits.items() if hit is not None or config.predict_quality]
        if not ok:
            continue
        valid = [cubes[i] for i in ok]
        carving = rgbd.carve(valid, depth, camera, color, b2[ok], None, lift.grid_size, lift.surface_band_voxels)  # fmt: skip
        states.append(carving.state)
        rgbs.append(carving.rgb)
        for k, i in enumerate(ok):
            box = hits[i][0] if hits[i] is not None else None
            labels.append(str(dets["class"].iloc[i]))
            target = encode_box(valid[k], box, config.predict_yaw) if box is not None else None
            if config.anchors == "geometric":  # a correction of the geometric box
                starts.append(encode_box(valid[k], geometric[i], config.predict_yaw))
                target = target - starts[-1] if box is not None else np.zeros_like(starts[-1])
            if config.predict_quality:
                regress.append(box is not None)
                counts = box is not None and (frame.frame_id, int(truth_ids[i])) in measured
                quality.append(float(quality_target(iou_3d(geometric[i], box))) if counts else 0.0)
            targets.append(target)
            anchors.append([*valid[k].center, valid[k].size[0], valid[k].yaw])
            truths.append([*box.center, *box.size, box.yaw] if box is not None else [0.0] * 7)
            source.append((scene.name, int(frame.frame_id), int(dets["det_id"].iloc[i])))
    G = lift.grid_size
    return RefineSamples(
        np.concatenate(states) if states else np.zeros((0, G, G, G), np.uint8),
        np.concatenate(rgbs) if rgbs else np.zeros((0, G, G, G, 3), np.uint8),
        np.array(labels, dtype=object),
        np.array(targets, dtype=np.float64).reshape(-1, n_encoding(config)),
        np.array(anchors, dtype=np.float64).reshape(-1, 5),
        np.array(truths, dtype=np.float64).reshape(-1, 7),
        source,
        priors,
        np.array(starts, dtype=np.float64).reshape(-1, n_encoding(config)) if config.anchors == "geometric" else None,
        np.array(quality, dtype=np.float64) if config.predict_quality else None,
        np.array(regress, dtype=bool) if config.predict_quality else None,
    )  # fmt: skip


def training_samples(config: Refine3DConfig, paths: list[Path], like=None, progress=None) -> RefineSamples:  # fmt: skip
    """The refinement's samples of the scenes ``paths`` (a progress bar per scene when
    ``progress``). Geometric anchors are completed with the config's size priors, else with
    the training scenes' (``like``'s, for the validation scenes), measured on their truth."""
    priors = None
    if config.anchors == "geometric":
        priors = config_priors(config) or (like.priors if like is not None else priors_from_scenes(paths))  # fmt: skip
    samples = RefineSamples.concat([refine_samples(p, config, progress=progress is not None, priors=priors) for p in paths])  # fmt: skip
    samples.priors = priors
    return samples


def with_classes(config: Refine3DConfig, samples: RefineSamples) -> Refine3DConfig:
    """``config`` with the training data's classes when it names none, and the size priors
    its geometric anchors were completed with."""
    if not config.classes:
        config = replace(config, classes=tuple(sorted(set(samples.labels.tolist()))))
    if config.anchors == "geometric" and not config.size_priors:
        config = replace(config, size_priors=priors_config(samples.priors))
    return config


def validation_summary(v: dict) -> str:
    """The refinement's validation in one line."""
    quality = f", box-quality AP {v['quality_ap']:.4f}" if "quality_ap" in v else ""
    return (
        f"validation: mean IoU_vol {v['mean_iou']:.4f}, share above 0.5 {v['iou50']:.4f}{quality}"
    )


def refine_config_from_dict(data: dict) -> Refine3DConfig:
    """A Refine3DConfig from a manifest's config; a manifest without ``predict_yaw`` was
    written before the yaw output existed, by a model of 6 outputs, one without ``anchors``
    by a model of the frustum anchors, and one without ``predict_quality`` by a model with
    no box-quality output."""
    return from_dict(Refine3DConfig, {"predict_yaw": False, "anchors": "frustum", "predict_quality": False, **data})  # fmt: skip


REFINE3D = TrainingTask(
    "refine3d", Refine3DConfig, training_samples, "no detection with depth to train on",
    sample_fields, train_voxel_refiner, complete=with_classes, summary=validation_summary,
)  # fmt: skip


class Refiner:
    """A trained refinement as ``lift_frame``'s refiner: (carving, anchor cubes, labels) ->
    boxes decoded from the predicted encodings. ``corrections`` ({class: [part, ...]}, its
    last validation's ``models.refine3d.choose_corrections``): for geometric anchors, the
    parts of the correction each class gets (a class it does not name keeps its geometric
    box); None corrects every class wholly."""

    def __init__(self, model: VoxelRefiner, corrections: dict | None = None):
        self.model = model.eval()
        self.corrections = corrections
        self.grid_size = model.config.grid_size
        # What ``lift.rgbd.lift_detections`` builds its anchors from.
        self.anchors, self.anchor_margin = model.config.anchors, model.config.anchor_margin
        self.priors = config_priors(model.config)
        self.gives_quality = model.config.predict_quality  # ``refine`` scores its boxes

    def __call__(self, carving: rgbd.Carving, cubes: list[Box3D], labels, start_boxes=None) -> list[Box3D]:  # fmt: skip
        """The refined boxes of the carved ``cubes``; for geometric anchors, the corrections
        of ``start_boxes`` (the geometric boxes the cubes are around)."""
        return self.refine(carving, cubes, labels, start_boxes)[0]

    def refine(self, carving: rgbd.Carving, cubes: list[Box3D], labels, start_boxes=None) -> tuple[list[Box3D], np.ndarray | None]:  # fmt: skip
        """``__call__``'s boxes and, for a network with ``predict_quality``, their (N,)
        box-quality scores in [0, 1] (else None)."""
        encodings, quality = predict_refinement(self.model, carving.state, carving.rgb, np.asarray(labels))  # fmt: skip
        if self.anchors == "geometric":
            if start_boxes is None:
                raise ValueError("a refinement of geometric anchors needs the geometric boxes (start_boxes)")  # fmt: skip
            with_yaw = self.model.config.predict_yaw
            starts = np.array([encode_box(c, b, with_yaw) for c, b in zip(cubes, start_boxes, strict=True)]).reshape(encodings.shape)  # fmt: skip
            encodings = apply_corrections(starts, encodings, np.asarray(labels), self.corrections)
        return [decode_box(cube, e) for cube, e in zip(cubes, encodings, strict=True)], quality


def load_refiner(model_dir: Path, device: str = "cpu", threads: int = 2) -> Refiner:
    """The refiner of a model folder (task "refine3d"), with the corrections per class of
    its last validation that chose them (``Refiner``; none chosen: every part)."""
    weights, manifest, config = read_task_model(Path(model_dir), "refine3d", refine_config_from_dict, "3D refinement")  # fmt: skip
    torch_device = configure_torch(threads, device)
    model = load_weights(VoxelRefiner(config), weights, model_dir)
    return Refiner(model.to(torch_device), validated_corrections(manifest))


def validated_corrections(manifest: dict) -> dict[str, list[str]] | None:
    """The corrections per class of a refinement manifest's last validation that chose
    them; None when none did (frustum anchors, no validation, an older model)."""
    for entry in reversed(manifest.get("history", [])):
        chosen = (entry.get("validation") or {}).get("corrections")
        if chosen is not None:
            return {str(name): [str(p) for p in parts] for name, parts in chosen.items()}
    return None
