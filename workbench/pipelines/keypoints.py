"""Training the 9-keypoint network on label datasets (``KEYPOINTS``, the task that
``pipelines.train`` runs) and loading it back.

    samples = load_keypoint_samples([Path("data/labels/indoor_rooms_s0")])
    result = train.main("keypoints", KeypointTrainConfig(epochs=40), [...], [...], Path("models/kp"))
    model, config = load_keypoint_model(Path("models/kp"))

Training data are label datasets (``workbench labels``): every kept label of
frame_labels.parquet gives an object's 9 projected control points in its frame, the
objects table its class and symmetry, and the images come from the scene folder the
dataset's manifest names. The validation split is by scene.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from workbench.config import from_dict
from workbench.dataio.atomic import output_kind
from workbench.dataio.errors import DataFormatError
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color
from workbench.dataio.label_dataset import read_label_dataset
from workbench.dataio.models import read_model_manifest
from workbench.models.data import resize_for_network, to_network_points
from workbench.models.keypoint_heatmaps import KeypointHeatmapNet
from workbench.models.keypoint_train import (
    KeypointSamples,
    KeypointTrainConfig,
    build_keypoint_model,
    train_keypoints,
)
from workbench.models.keypoints import KeypointNet
from workbench.models.optimisation import configure_torch
from workbench.pipelines.detection import labelled_scene
from workbench.pipelines.training import TrainingTask, image_fields, load_weights, read_task_model
from workbench.pose.localize import LABEL_SYMMETRY

POINT_COLUMNS = tuple(f"{axis}{k}" for k in range(9) for axis in ("u", "v"))


def label_points(frame_labels, frame_id: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The kept labels of one frame: points (N, 9, 2) frame pixels, object ids (N,) and
    classes, in object-id order."""
    rows = frame_labels[(frame_labels["frame_id"] == frame_id) & frame_labels["kept"]]
    rows = rows.sort_values("object_id")
    points = rows[list(POINT_COLUMNS)].to_numpy(np.float64).reshape(-1, 9, 2)
    return points, rows["object_id"].to_numpy(np.int64), rows["class"].tolist()


def object_symmetry(objects, source) -> dict[int, str]:
    """object_id -> the network's symmetry name, from the objects table's symmetry column."""
    out = {}
    for object_id, value in zip(objects["object_id"], objects["symmetry"], strict=True):
        if value not in LABEL_SYMMETRY:
            raise DataFormatError(source, f"object {object_id}: unknown symmetry {value!r} "
                                  f"(known: {sorted(LABEL_SYMMETRY)})", key="symmetry")  # fmt: skip
        out[int(object_id)] = LABEL_SYMMETRY[value]
    return out


def load_keypoint_samples(
    paths: list[Path],
    input_scale: float = 0.65,
    class_names: tuple[str, ...] | None = None,
    progress: Callable[[str], None] | None = None,
) -> KeypointSamples:
    """The frames the label stage saw and their kept objects' points at network scale, from
    label datasets (all with one class list, or ``class_names``)."""
    images, points, classes, symmetry, object_ids, sizes, origin = [], [], [], [], [], [], []
    names = class_names
    for path in paths:
        path = Path(path)
        if output_kind(path) != "labels":
            raise DataFormatError(path, "not a label dataset of the workbench (workbench labels)")
        scene = labelled_scene(path)
        labels = read_label_dataset(path)
        if names is None:
            names = tuple(scene.classes)
        elif tuple(scene.classes) != tuple(names):
            raise DataFormatError(
                path, f"classes {list(scene.classes)} differ from the other inputs' {list(names)}"
            )
        index = {name: k for k, name in enumerate(names)}
        sym = object_symmetry(labels.objects, path / "objects.parquet")
        kept = labels.frame_labels[labels.frame_labels["kept"]]
        # Every frame the label stage saw, also those without a kept label: they teach the
        # confidence to stay low where no object is.
        seen = set(labels.frame_labels["frame_id"].tolist())
        frames = [f for f in scene.frames if f.color_path and f.valid and f.frame_id in seen]
        if progress:
            progress(f"reading {len(frames)} labelled frames of {scene.name}")
        for frame in tqdm(frames, desc=f"reading {scene.name}", unit="frame", leave=False, disable=not progress):  # fmt: skip
            image = read_color(frame_image_path(scene, frame, "color"))
            small = resize_for_network(image, input_scale)
            size = (image.shape[1], image.shape[0])
            scale = (small.shape[1] / size[0], small.shape[0] / size[1])
            p, ids, cls = label_points(kept, frame.frame_id)
            images.append(small)
            points.append(to_network_points(p, scale))
            classes.append(np.array([index[c] for c in cls], np.int64))
            symmetry.append([sym.get(int(i), "none") for i in ids])
            object_ids.append(ids)
            sizes.append(size)
            origin.append((scene.name, frame.frame_id))
    return KeypointSamples(
        images, points, classes, symmetry, object_ids, sizes, origin, tuple(names or ())
    )


def training_samples(config: KeypointTrainConfig, paths: list[Path], like: KeypointSamples | None, progress=None) -> KeypointSamples:  # fmt: skip
    """The keypoint network's samples of ``paths`` (``like``: the training samples, whose
    class names the validation samples keep)."""
    return load_keypoint_samples(paths, config.input_scale, like.class_names if like else None, progress)  # fmt: skip


def validation_summary(v: dict) -> str:
    """The keypoint network's validation in one line."""
    return (f"validation: 5-px accuracy {v['acc5_points']:.4f} (9 points), mean error "
            f"{v['mean_px']:.2f} px, found {v['found']:.3f} of {int(v['n_objects'])} objects")  # fmt: skip


def keypoint_config_from_dict(data: dict) -> KeypointTrainConfig:
    """A KeypointTrainConfig from a JSON object (unknown keys are errors)."""
    return from_dict(KeypointTrainConfig, data)


def manifest_keypoint_config(data: dict) -> KeypointTrainConfig:
    """The training config saved in a keypoint model's manifest. A manifest whose network
    names no head holds the grid network (models written before the heads had a name), so
    it reads as ``singleshot``; a config a person writes takes the default head."""
    network = data.get("keypoints")
    if isinstance(network, dict) and "head" not in network:
        data = {**data, "keypoints": {**network, "head": "singleshot"}}
    return keypoint_config_from_dict(data)


KEYPOINTS = TrainingTask(
    "keypoints", KeypointTrainConfig, training_samples, "no frame with a kept label to train on",
    image_fields, train_keypoints, summary=validation_summary,
)  # fmt: skip


def measured_point_error(model_dir: Path, statistic: str = "p90_px") -> float | None:
    """The keypoint model's measured 9-point error (frame pixels) over the validation
    objects of its last validated epoch, from the manifest's history: ``p90_px`` (the 90th
    percentile, from which the localisation's association gate comes) or ``mean_px`` (the
    mean, its final PnP's RANSAC threshold); None when the model was trained without
    validation."""
    for entry in reversed(read_model_manifest(model_dir).get("history", [])):
        value = (entry.get("validation") or {}).get(statistic)
        if value is not None and np.isfinite(value) and value > 0:
            return float(value)
    return None


def load_keypoint_model(
    model_dir: Path, device: str = "cpu", threads: int = 2
) -> tuple[KeypointHeatmapNet | KeypointNet, KeypointTrainConfig]:
    """The trained keypoint network in ``model_dir`` (safetensors, no pickle), in eval mode
    on ``device``, and its training config."""
    weights, manifest, config = read_task_model(
        model_dir, "keypoints", manifest_keypoint_config, "keypoint model"
    )
    torch_device = configure_torch(threads, device)
    model = load_weights(
        build_keypoint_model(config, tuple(manifest["classes"])), weights, model_dir
    )
    return model.to(torch_device).eval(), config
