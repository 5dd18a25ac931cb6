"""Training the crop stage of the 9-keypoint localisation on label datasets
(``KEYPOINT_CROPS``, the task that ``pipelines.train`` runs as ``keypoint-crops``) and
loading it back.

    result = train.main("keypoint-crops", CropTrainConfig(), [...], [...], Path("models/kp_crops"))
    crops, config = load_crop_model(Path("models/kp_crops"))

The data are the first stage's (``pipelines.keypoints``: every kept label's 9 points, the
objects' classes and symmetries), read at full resolution, since a crop is cut from the
frame as the camera saw it.
"""

from __future__ import annotations

from pathlib import Path

from workbench.config import from_dict
from workbench.models.keypoint_crop_train import (
    CropTrainConfig,
    build_crop_model,
    object_index,
    train_crop_keypoints,
)
from workbench.models.keypoint_crops import CropKeypointNet
from workbench.models.keypoint_train import KeypointSamples
from workbench.models.optimisation import configure_torch
from workbench.pipelines.keypoints import load_keypoint_samples
from workbench.pipelines.training import TrainingTask, image_fields, load_weights, read_task_model


def crop_samples(config: CropTrainConfig, paths: list[Path], like: KeypointSamples | None, progress=None) -> KeypointSamples:  # fmt: skip
    """The label datasets' frames at full resolution with their kept objects' points
    (``like``: the training samples, whose class names the validation samples keep)."""
    return load_keypoint_samples(paths, 1.0, like.class_names if like else None, progress)


def crop_fields(config, train_paths, validation_paths, samples, validation) -> dict:
    """The manifest's counts: the frames' and the objects' (a crop is one object)."""
    return {
        **image_fields(config, train_paths, validation_paths, samples, validation),
        "n_train_objects": len(object_index(samples)),
        "n_validation_objects": len(object_index(validation)) if validation is not None else 0,
    }


def crop_validation_summary(v: dict) -> str:
    """The crop stage's validation in one line."""
    return (f"validation: mean 9-point error {v['mean_px']:.2f} px from jittered windows "
            f"{v['start_mean_px']:.2f} px, 5-px accuracy {v['acc5_points']:.4f}, "
            f"{int(v['n_objects'])} objects")  # fmt: skip


KEYPOINT_CROPS = TrainingTask(
    "keypoint-crops", CropTrainConfig, crop_samples, "no frame with a kept label to train on",
    crop_fields, train_crop_keypoints, summary=crop_validation_summary,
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
