"""Training a detector on label datasets or scene folders (``DETECTOR``, the task that
``pipelines.train`` runs), and running it on scenes.

    samples = load_samples([Path("data/scenes/reef_survey_s0")], input_scale=0.5)
    result = train.main("detector", TrainConfig(epochs=20), [Path("scenes/a"), Path("scenes/b")],
                        [Path("scenes/c")], Path("models/reef"))
    detector = load_detector(Path("models/reef"))
    detections = detect_scene(scene, detector)      # DETECTION_COLUMNS, frame pixels

Training data: a scene folder gives every frame's colour image and the tight box of each
object's pixels in its instance mask (``detect.oracle.truth_boxes_2d``, the truth the
back-projection evaluation uses); a label dataset gives its coco.json boxes, with the
images of the scene folder its manifest names. The validation split is by scene.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from workbench.config import from_dict
from workbench.dataio.atomic import output_kind
from workbench.dataio.coco import read_coco
from workbench.dataio.errors import DataFormatError
from workbench.dataio.frame_images import frame_image_path, read_frame_images
from workbench.dataio.images import read_color
from workbench.dataio.label_dataset import read_manifest
from workbench.dataio.scene_folder import read_scene
from workbench.dataio.truth import with_moving_objects
from workbench.detect.oracle import truth_boxes_2d
from workbench.detect.torch_detector import TorchDetector
from workbench.detection_table import DETECTION_COLUMNS
from workbench.evaluate.boxes2d import evaluate_boxes, match_detections
from workbench.image_boxes import boxes_from_coco
from workbench.models.data import DetectionSamples, resize_for_network, to_network_boxes
from workbench.models.train import TrainConfig, build_model, train_detector
from workbench.pipelines.progress import frames_progress, tasks_progress
from workbench.pipelines.training import TrainingTask, image_fields, load_weights, read_task_model
from workbench.structs import Scene


def _scene_samples(scene: Scene, min_pixels: int):
    # Moving objects (people) have no row in truth/objects.parquet; their ids come from
    # truth/tracks.parquet, so that the detector learns them too.
    truth = truth_boxes_2d(with_moving_objects(scene), lambda f: read_frame_images(scene, f)[1], min_pixels)  # fmt: skip
    by_frame = {k: g for k, g in truth.groupby("frame_id")}
    frames = [f for f in scene.frames if f.color_path and f.instance_path and f.valid]
    if not frames:
        raise DataFormatError(scene.root, "no frame has both a colour image and an instance mask")
    return frames, lambda f: by_frame.get(f.frame_id)


def labelled_scene(folder: Path) -> Scene:
    """The scene folder a label dataset was made from (its manifest's scene_dir), refused
    when the label folder is not ours or that folder now holds another scene."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataFormatError(folder, "no such label dataset (a folder written by workbench labels)")  # fmt: skip
    manifest = read_manifest(folder)
    if manifest is None:
        raise DataFormatError(folder, "not a label dataset of the workbench (workbench labels)")
    if "scene_dir" not in manifest:
        raise DataFormatError(folder / "manifest.json", "no scene_dir: cannot find the images", key="scene_dir")  # fmt: skip
    # The manifest names the scene folder the labels were made from (the workbench wrote
    # it); it must still be that scene, so a moved or replaced folder is not read instead.
    try:
        scene = read_scene(manifest["scene_dir"])
    except (DataFormatError, OSError) as error:
        raise DataFormatError(
            folder / "manifest.json",
            f"scene_dir {manifest['scene_dir']!r} cannot be read as the labelled scene: {error}",
            key="scene_dir",
        ) from error
    if scene.name != manifest.get("scene"):
        raise DataFormatError(
            folder / "manifest.json",
            f"scene_dir {manifest['scene_dir']!r} now holds scene {scene.name!r}, not the "
            f"labelled {manifest.get('scene')!r}",
            key="scene_dir",
        )
    return scene


def _label_samples(folder: Path):
    scene = labelled_scene(folder)
    coco = read_coco(folder / "coco.json")
    names = dict(zip(coco.categories["id"], coco.categories["name"], strict=True))
    files = dict(zip(coco.images["id"], coco.images["file_name"], strict=True))
    ann = coco.annotations
    xyxy = boxes_from_coco(ann[["x", "y", "w", "h"]].to_numpy(np.float64))
    table = pd.DataFrame(
        {"frame_id": ann["image_id"], "class": ann["category_id"].map(names),
         "x1": xyxy[:, 0], "y1": xyxy[:, 1], "x2": xyxy[:, 2], "y2": xyxy[:, 3]}
    )  # fmt: skip
    by_frame = {k: g for k, g in table.groupby("frame_id")}
    frames = []
    for frame in scene.frames:
        if frame.frame_id in files:
            # file_name is relative to the label folder; it must name this frame's image in
            # the scene (nothing else is read).
            named = (folder / files[frame.frame_id]).resolve()
            if named != frame_image_path(scene, frame, "color").resolve():
                raise DataFormatError(
                    folder / "coco.json",
                    f"file_name {files[frame.frame_id]!r} of image {frame.frame_id} is not the "
                    f"scene's image {frame.color_path!r}",
                    key="images.file_name",
                )
            frames.append(frame)
    return scene, frames, lambda f: by_frame.get(f.frame_id)


def load_samples(
    paths: list[Path],
    input_scale: float = 0.5,
    min_pixels: int = 50,
    class_names: tuple[str, ...] | None = None,
    index0: int = 0,
    progress: Callable[[str], None] | None = None,
) -> DetectionSamples:
    """Frames and truth boxes of label datasets and / or scene folders, at network scale.

    Frame ids of the result count up from ``index0`` over all inputs (``origin`` keeps
    (scene, frame_id)). All inputs must share their class list (or ``class_names``).
    """
    images, boxes, classes, sizes, origin = [], [], [], [], []
    names = class_names
    for path in paths:
        path = Path(path)
        if output_kind(path) == "labels":
            scene, frames, boxes_of = _label_samples(path)
        elif (path / "scene.json").is_file():
            scene = read_scene(path)
            frames, boxes_of = _scene_samples(scene, min_pixels)
        else:
            raise DataFormatError(
                path, "neither a label dataset nor a scene folder (no scene.json)"
            )
        if names is None:
            names = scene.classes
        elif tuple(scene.classes) != tuple(names):
            raise DataFormatError(
                path, f"classes {list(scene.classes)} differ from the other inputs' {list(names)}"
            )
        index = {name: k for k, name in enumerate(names)}
        if progress:
            progress(f"reading {len(frames)} frames of {scene.name}")
        for frame in tqdm(frames, desc=f"reading {scene.name}", unit="frame", leave=False, disable=not progress):  # fmt: skip
            image = read_color(frame_image_path(scene, frame, "color"))
            small = resize_for_network(image, input_scale)
            size = (image.shape[1], image.shape[0])
            table = boxes_of(frame)
            if table is None or not len(table):
                b, c = np.zeros((0, 4)), np.zeros(0, np.int64)
            else:
                b = table[["x1", "y1", "x2", "y2"]].to_numpy(np.float64)
                c = table["class"].map(index).to_numpy(np.int64)
            scale = (small.shape[1] / size[0], small.shape[0] / size[1])
            images.append(small)
            boxes.append(to_network_boxes(b, scale))
            classes.append(c)
            sizes.append(size)
            origin.append((scene.name, frame.frame_id))
    return DetectionSamples(
        images, boxes, classes, np.arange(index0, index0 + len(images), dtype=np.int64),
        sizes, origin, tuple(names or ()),
    )  # fmt: skip


def training_samples(config: TrainConfig, paths: list[Path], like: DetectionSamples | None, progress=None) -> DetectionSamples:  # fmt: skip
    """The detector's samples of ``paths`` (``like``: the training samples, whose class names
    and frame numbering the validation samples continue)."""
    if like is None:
        return load_samples(paths, config.input_scale, config.min_box_pixels, progress=progress)
    return load_samples(paths, config.input_scale, config.min_box_pixels, like.class_names,
                        index0=len(like), progress=progress)  # fmt: skip


def validation_summary(v: dict) -> str:
    """The detector's validation in one line."""
    return f"validation AP {v['AP']:.4f}  AP50 {v['AP50']:.4f}  AP75 {v['AP75']:.4f}"


def train_config_from_dict(data: dict) -> TrainConfig:
    """A TrainConfig from a JSON object (unknown keys are errors)."""
    return from_dict(TrainConfig, data)


DETECTOR = TrainingTask(
    "detector", TrainConfig, training_samples, "no frame to train on",
    image_fields, train_detector, summary=validation_summary,
)  # fmt: skip


def load_detector(
    model_dir: Path,
    device: str = "cpu",
    threads: int = 2,
    score_threshold: float | None = None,
    batch_size: int = 8,
) -> TorchDetector:
    """The trained detector in ``model_dir`` (weights from safetensors, no pickle)."""
    weights, manifest, config = read_task_model(
        model_dir, "detector", train_config_from_dict, "detector"
    )
    classes = tuple(manifest["classes"])
    model = load_weights(build_model(config, len(classes)), weights, model_dir)
    return TorchDetector.from_model(model, config, classes, device, threads, score_threshold, batch_size)  # fmt: skip


def detect_scene(scene: Scene, detector: TorchDetector, progress: bool = False) -> pd.DataFrame:
    """The detector on every valid frame with a colour image (read from the scene folder; a
    progress bar over the frames with ``progress``)."""
    frames = [f for f in scene.frames if f.valid and f.color_path]
    read = frames_progress(
        lambda frame: read_color(frame_image_path(scene, frame, "color")),
        len(frames),
        "detect",
        progress,
    )
    return detector(scene, read)


@dataclass(frozen=True)
class DetectTask:
    """One batch of frames for ``detect_batch``: the scene and model folders, the frame ids,
    and how the detector runs."""

    scene_dir: str
    model_dir: str
    frame_ids: tuple[int, ...]
    device: str = "cpu"
    threads: int = 1
    score_threshold: float | None = None


def detect_batch(task: DetectTask) -> pd.DataFrame:
    """The detector on one batch of frames (in a worker: it reads the scene folder and the
    model folder itself)."""
    scene = read_scene(task.scene_dir, load_mesh=False)
    detector = load_detector(Path(task.model_dir), task.device, task.threads, task.score_threshold)
    wanted = set(task.frame_ids)
    part = dataclasses.replace(scene, frames=tuple(f for f in scene.frames if f.frame_id in wanted))
    return detector(part, lambda frame: read_color(frame_image_path(scene, frame, "color")))


def detect_in_batches(
    scene: Scene,
    model_dir: Path,
    executor,
    frames_per_task: int = 64,
    device: str = "cpu",
    threads: int = 1,
    score_threshold: float | None = None,
    progress: bool = False,
) -> pd.DataFrame:
    """``detect_scene`` with the frames cut into tasks of an executor (local processes or
    Ray). Tasks hold whole network batches (a multiple of the batch size of 8), so every
    frame meets the network in the batch one call would give it, and the table (det ids
    numbered in frame order) is the same. A failed task fails the run (RuntimeError).
    ``progress``: a bar of tasks done with frames per second."""
    if frames_per_task < 1:
        raise ValueError(f"frames_per_task must be >= 1, got {frames_per_task}")
    frames = [f.frame_id for f in scene.frames if f.valid and f.color_path]
    per_task = max(8, frames_per_task // 8 * 8)
    tasks = [
        DetectTask(str(scene.root), str(model_dir), tuple(frames[k : k + per_task]), device,
                   threads, score_threshold)
        for k in range(0, len(frames), per_task)
    ]  # fmt: skip
    tables = []
    outcomes = tasks_progress(
        executor.outcomes(detect_batch, tasks), len(tasks), "detect",
        lambda o: len(o.item.frame_ids), progress,
    )  # fmt: skip
    for outcome in outcomes:
        if not outcome.ok:
            ids = outcome.item.frame_ids
            raise RuntimeError(f"detecting on frames {ids[0]}..{ids[-1]} failed: {outcome.error}")
        tables.append(outcome.result)
    if not tables:
        return pd.DataFrame(columns=list(DETECTION_COLUMNS))
    out = pd.concat(tables, ignore_index=True)
    out["det_id"] = np.arange(len(out), dtype=np.int64)
    return out


@dataclass
class SceneEvaluation:
    """A detector's run on a scene against its truth boxes: COCO AP and the matches at 0.5."""

    result: object  # evaluate.coco.CocoEvalResult
    detections: pd.DataFrame  # with outcome, iou
    truth: pd.DataFrame  # with found


def evaluate_scene(
    scene: Scene, detections: pd.DataFrame, min_pixels: int = 50
) -> SceneEvaluation | None:
    """COCO AP of ``detections`` against the scene's truth boxes (tight boxes of the instance
    masks) over every valid frame with a colour image; None when the scene has no truth."""
    if scene.truth is None or not any(f.instance_path for f in scene.frames):
        return None
    truth = truth_boxes_2d(with_moving_objects(scene), lambda f: read_frame_images(scene, f)[1], min_pixels)  # fmt: skip
    frames = [f for f in scene.frames if f.valid and f.color_path]
    sizes = {f.frame_id: (f.camera.intrinsics.width, f.camera.intrinsics.height) for f in frames}
    ids = [f.frame_id for f in frames]
    truth = truth[truth["frame_id"].isin(ids)]
    result = evaluate_boxes(truth, detections, scene.classes, ids, sizes)
    matched, found = match_detections(truth, detections)
    return SceneEvaluation(result, matched, found)
