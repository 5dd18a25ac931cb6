"""Training the crop stage of the 9-keypoint localisation on label datasets
(``KEYPOINT_CROPS``, the task that ``pipelines.train`` runs as ``keypoint-crops``) and
loading it back.

    result = train.main("keypoint-crops", CropTrainConfig(), [...], [...], Path("models/kp_crops"))
    crops, config = load_crop_model(Path("models/kp_crops"))

The data are the first stage's (``pipelines.keypoints``: every kept label's 9 points, the
objects' classes and symmetries), read at full resolution, since a crop is cut from the
frame as the camera saw it. With ``first_stage`` set (a keypoint model's folder), that
model predicts the validation frames once and every validation measures the two stages
together; the manifest then names the first stage and the hash of its weights, and
``crop_stage_classes`` gives the localisation the classes the crop stage improved, only
after that same first stage. With ``init_backbone`` set (a keypoint model's folder, usually
the first stage), the crop network's backbone starts from that model's, trained on the
same labels' whole frames, and the manifest names it and its weights' hash too.

``pair_crop_stage`` gives a crop stage trained alone that same pairing afterwards: the
first stage on the validation frames, the last validation again, the two stages together.
Training never reads ``first_stage`` but for its validation, so the pairing is the one a
training with ``first_stage`` set would have recorded, and the two stages can train side
by side (``make models``, one thread each) instead of one after the other.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from workbench.config import from_dict, to_dict
from workbench.dataio.atomic import output_kind, run_lock
from workbench.dataio.errors import DataFormatError
from workbench.dataio.label_dataset import hash_file
from workbench.dataio.models import read_model, read_model_manifest, write_model
from workbench.models.backbone import BackboneConfig
from workbench.models.data import resize_for_network
from workbench.models.keypoint_crop_train import (
    CropTrainConfig,
    build_crop_model,
    crop_validation,
    object_index,
    train_crop_keypoints,
)
from workbench.models.keypoint_crops import CropKeypointNet
from workbench.models.keypoint_train import KeypointSamples, predict_keypoints
from workbench.models.optimisation import configure_torch
from workbench.pipelines.keypoints import load_keypoint_model, load_keypoint_samples
from workbench.pipelines.training import (
    TrainingTask,
    data_hashes,
    image_fields,
    load_weights,
    read_task_model,
)


def crop_samples(config: CropTrainConfig, paths: list[Path], like: KeypointSamples | None, progress=None) -> KeypointSamples:  # fmt: skip
    """The label datasets' frames at full resolution with their kept objects' points
    (``like``: the training samples, whose class names the validation samples keep); the
    validation samples carry ``config.first_stage``'s predictions when it is set."""
    samples = load_keypoint_samples(paths, 1.0, like.class_names if like else None, progress)
    if like is None or config.first_stage is None:
        return samples
    found = first_stage_predictions(Path(config.first_stage), samples, config)
    return replace(samples, first_stage=found)


def first_stage_predictions(model_dir: Path, samples: KeypointSamples, config) -> list[list[dict]]:  # fmt: skip
    """The keypoint model in ``model_dir`` on the samples' full-resolution frames, as the
    localisation runs it (its input scale and score threshold), its classes renumbered to
    the samples' (predictions of other classes left out)."""
    model, train_config = load_keypoint_model(model_dir, config.device, config.threads)
    small = [resize_for_network(im, train_config.input_scale) for im in samples.images]
    sizes = [(im.shape[1], im.shape[0]) for im in samples.images]
    found = predict_keypoints(model, small, sizes, train_config.min_score)
    index = {name: k for k, name in enumerate(samples.class_names)}
    names = model.config.classes
    return [[{**d, "class": index[names[d["class"]]]} for d in frame if names[d["class"]] in index]
            for frame in found]  # fmt: skip


def crop_fields(config, train_paths, validation_paths, samples, validation) -> dict:
    """The manifest's counts: the frames' and the objects' (a crop is one object); with a
    first stage, its folder and the SHA-256 of its weights."""
    fields = {
        **image_fields(config, train_paths, validation_paths, samples, validation),
        "n_train_objects": len(object_index(samples)),
        "n_validation_objects": len(object_index(validation)) if validation is not None else 0,
    }
    for name in ("first_stage", "init_backbone"):
        folder = getattr(config, name)
        if folder is not None:
            fields[name] = model_reference(folder)
    return fields


def model_reference(folder) -> dict:
    """How a manifest names another model folder: the folder and its weights' SHA-256."""
    return {"model": str(folder), "weights_sha256": hash_file(Path(folder) / "model.safetensors")}


def keypoint_backbone(model_dir: Path, backbone: BackboneConfig, threads: int = 2) -> dict:
    """The backbone weights of the keypoint model in ``model_dir`` (keys without the
    ``backbone.`` prefix, on the CPU), refused when its ``BackboneConfig`` is not
    ``backbone``."""
    model, _ = load_keypoint_model(model_dir, "cpu", threads)
    if model.config.backbone != backbone:
        raise DataFormatError(
            Path(model_dir) / "manifest.json",
            f"its backbone {model.config.backbone} is not the crop network's {backbone}: "
            "init_backbone needs the same widths, blocks and channels",
            key="config.keypoints.backbone",
        )  # fmt: skip
    return {k: v.clone() for k, v in model.backbone.state_dict().items()}


def train_crops(config: CropTrainConfig, samples, validation, resume, on_epoch, progress):
    """``train_crop_keypoints``, its backbone started from ``config.init_backbone``'s
    (unless resuming, when the checkpoint has every weight)."""
    backbone = None
    if config.init_backbone is not None and resume is None:
        backbone = keypoint_backbone(
            Path(config.init_backbone), config.crops.backbone, config.threads
        )
    return train_crop_keypoints(config, samples, validation, resume, on_epoch, progress, backbone)


def crop_validation_summary(v: dict) -> str:
    """The crop stage's validation in one line."""
    if "refine_classes" in v and not v.get("found", 1) > 0:
        return (f"validation after the first stage: it found none of the {int(v['n_objects'])} "
                f"objects; from jittered windows {v['window_mean_px']:.2f} px")  # fmt: skip
    if "refine_classes" in v:
        return (f"validation after the first stage: mean 9-point error {v['mean_px']:.2f} px, "
                f"refining {', '.join(v['refine_classes']) or 'no class'}; from jittered windows "
                f"{v['window_mean_px']:.2f} px, {int(v['n_objects'])} objects")  # fmt: skip
    return (f"validation: mean 9-point error {v['mean_px']:.2f} px from jittered windows "
            f"{v['start_mean_px']:.2f} px, 5-px accuracy {v['acc5_points']:.4f}, "
            f"{int(v['n_objects'])} objects")  # fmt: skip


def crop_stage_classes(crops_dir: Path, first_stage_dir: Path) -> tuple[str, ...] | None:
    """The classes the crop stage in ``crops_dir`` refines after the keypoint model in
    ``first_stage_dir``: those whose error it lowered in its last two-stage validation
    (``refine_classes``); None (every class) when it was validated alone. Refused when it
    was validated after another first stage (the weights' hashes differ)."""
    manifest = read_model_manifest(crops_dir)
    paired = manifest.get("first_stage")
    if not paired:
        return None
    if hash_file(Path(first_stage_dir) / "model.safetensors") != paired.get("weights_sha256"):
        raise DataFormatError(
            Path(crops_dir) / "manifest.json",
            f"the crop stage was validated after the first stage {paired.get('model')!r}, whose "
            f"weights differ from {str(first_stage_dir)!r}'s: the classes it refines and its "
            "error hold for that pairing; run it after that model, or pair it with this one "
            f"(workbench pair-crops {crops_dir} --first-stage {first_stage_dir})",
            key="first_stage",
        )  # fmt: skip
    for entry in reversed(manifest.get("history", [])):
        classes = (entry.get("validation") or {}).get("refine_classes")
        if classes is not None:
            return tuple(classes)
    return None


# The least expected error of a point in the box fit (pixels).
MIN_POINT_SIGMA_PX = 0.01


def measured_point_sigmas(crops_dir: Path) -> dict[str, np.ndarray] | None:
    """Per class, each of the 9 points' mean error (frame pixels) that the crop stage in
    ``crops_dir`` measured after its first stage in its last two-stage validation, of the
    stage the localisation takes for that class (refined when it refines the class): the
    box fit's noise per point (``pose.box_fit``). None when the manifest has none (a crop
    stage validated alone, or one whose validation lacks them). An error measured as 0
    (exact validation points) weighs as ``MIN_POINT_SIGMA_PX``, not infinitely."""
    manifest = read_model_manifest(crops_dir)
    for entry in reversed(manifest.get("history", [])):
        validation = entry.get("validation") or {}
        if "refine_classes" not in validation:
            continue
        refined = set(validation["refine_classes"])
        sigmas = {}
        for name, errors in (validation.get("per_class") or {}).items():
            key = "refined_point_px" if name in refined else "first_stage_point_px"
            stated = values = errors.get(key)
            if values is None:
                return None
            try:
                values = np.asarray(values, np.float64)
            except (TypeError, ValueError):
                values = np.full(0, np.nan)
            if values.shape != (9,) or not (np.isfinite(values) & (values >= 0)).all():
                raise DataFormatError(Path(crops_dir) / "manifest.json",
                                      f"class {name!r}: {key} must be 9 numbers >= 0, got "
                                      f"{stated!r}", key="per_class")  # fmt: skip
            sigmas[name] = np.maximum(values, MIN_POINT_SIGMA_PX)
        return sigmas
    return None


KEYPOINT_CROPS = TrainingTask(
    "keypoint-crops", CropTrainConfig, crop_samples, "no frame with a kept label to train on",
    crop_fields, train_crops, summary=crop_validation_summary,
)  # fmt: skip


def crop_config_from_dict(data: dict) -> CropTrainConfig:
    """A CropTrainConfig from a JSON object (unknown keys are errors)."""
    return from_dict(CropTrainConfig, data)


def load_crop_model(
    model_dir: Path, device: str = "cpu", threads: int = 2
) -> tuple[CropKeypointNet, CropTrainConfig]:
    """The trained crop network in ``model_dir`` (safetensors, no pickle), in eval mode on
    ``device``, and its training config."""
    weights, manifest, config = read_task_model(
        model_dir, "keypoint-crops", crop_config_from_dict, "keypoint crop model"
    )
    torch_device = configure_torch(threads, device)
    model = load_weights(build_crop_model(config, tuple(manifest["classes"])), weights, model_dir)
    return model.to(torch_device).eval(), config


def pair_crop_stage(
    crops_dir: Path, first_stage_dir: Path, device: str | None = None, threads: int | None = None,
    progress=None,
) -> dict:  # fmt: skip
    """Validate the crop stage in ``crops_dir`` after the keypoint model in
    ``first_stage_dir`` on its own validation datasets, and write the pairing into its
    manifest: ``first_stage`` (the folder and its weights' hash, in the config and beside
    it), the last epoch's validation replaced by the two stages' together (the classes it
    refines, the error the localisation's gate comes from) and ``validation_alone``, the
    one it replaces. The weights are untouched. Refused when the crop stage has no
    validation split or its validation datasets changed since it was trained (their data
    hashes). ``device`` / ``threads``: where it runs (None: the training config's).
    Returns the new validation."""
    crops_dir, first_stage_dir = Path(crops_dir), Path(first_stage_dir)
    # Both folders named before anything is locked or read at length.
    if read_model_manifest(crops_dir)["task"] != KEYPOINT_CROPS.name:
        raise DataFormatError(crops_dir / "manifest.json", "not a keypoint crop model "
                              "(workbench train keypoint-crops)", key="task")  # fmt: skip
    read_model_manifest(first_stage_dir)
    # The run lock for the whole pairing: a training writing the same folder stops at once.
    with run_lock(crops_dir):
        return _pair(crops_dir, first_stage_dir, device, threads, progress)


def _pair(crops_dir: Path, first_stage_dir: Path, device, threads, progress) -> dict:
    where = crops_dir / "manifest.json"
    weights, manifest, optimizer = read_model(crops_dir, with_optimizer=True)
    config = crop_config_from_dict(manifest["config"])
    paths = [Path(p) for p in manifest.get("validation", [])]
    history = list(manifest.get("history", []))
    if not paths or not history or not history[-1].get("validation"):
        raise DataFormatError(where, "trained without a validation split: nothing to validate "
                              "after the first stage (train it with --val)", key="validation")  # fmt: skip
    for path in paths:
        # Read from the manifest: only a label dataset of ours is opened (then its hash checked).
        if output_kind(path) != "labels":
            raise DataFormatError(where, f"its validation dataset {path} is not a label dataset "
                                  "of the workbench", key="validation")  # fmt: skip
    recorded = manifest.get("data_hashes", {})
    for path, now in data_hashes(paths).items():
        if recorded.get(path) != now:
            raise DataFormatError(where, f"its validation dataset {path} changed since the crop "
                                  "stage was trained (its data hash differs)", key="data_hashes")  # fmt: skip
    paired = replace(config, first_stage=str(first_stage_dir))
    run = replace(paired, device=device or config.device, threads=threads or config.threads)
    started = time.time()
    samples = load_keypoint_samples(paths, 1.0, tuple(manifest["classes"]), progress)
    samples = replace(samples, first_stage=first_stage_predictions(first_stage_dir, samples, run))
    torch_device = configure_torch(run.threads, run.device)
    model = load_weights(build_crop_model(config, tuple(manifest["classes"])), weights, crops_dir)
    validation = crop_validation(model.to(torch_device).eval(), samples, run)
    if not validation["found"] > 0:
        warnings.warn(f"{first_stage_dir} found none of the {int(validation['n_objects'])} validation "
                      "objects: the crop stage refines no class after it", stacklevel=2)  # fmt: skip
    last = dict(history[-1])
    # The crop stage's own validation, kept beside the pairing's (a second pairing keeps it).
    if "refine_classes" not in last["validation"]:
        last["validation_alone"] = last["validation"]
    history[-1] = {**last, "validation": validation}
    updated = {
        **{k: v for k, v in manifest.items() if k != "format"},
        "config": to_dict(paired),
        "first_stage": model_reference(first_stage_dir),
        "history": history,
        "pairing_seconds": time.time() - started,
    }  # fmt: skip
    inputs = [Path(p) for p in manifest.get("train", [])] + paths + [first_stage_dir]
    write_model(crops_dir, weights, updated, optimizer, inputs)
    return validation
