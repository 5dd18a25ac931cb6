"""Camera localisation from one image against a labelled room (the localisation thesis end
to end): the keypoint network predicts the 9 control points of every object it sees, each
prediction is associated with one of the room's boxes and all of them go into one PnP
(``pose.localize``), and the result is measured against the scene's stored poses.

    model, train_config = load_keypoint_model(Path("models/indoor_keypoints"))
    predictor = KeypointPredictor(model, train_config)
    result = localize_scene(scene, read_label_dataset(labels), predictor)   # in memory

    run = main(LocalisationConfig(), scene_dir, out_dir,
               DetectionSource(model=Path("models/indoor_keypoints")), labels_dir=labels)

Measured as the thesis (chapter 5): per labelled object, its matched prediction's 9-point
error and the 2D reprojection error, the mean distance of the object's mesh vertices
projected with the pose from the predicted points (that object alone) and with the stored
pose; accurate when under 5 px. Per frame: the camera's rotation (degrees) and translation
(cm) error. Unmatched objects and refused poses count as failures. Besides: ADD / ADD-S,
the corner-order error, the object pose's errors, and for generated scenes the errors
against the true boxes' projections (``TrueProjections``), of the predictions and of the
labels themselves (a degraded reconstruction's labels are not where the image shows the
object).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.box_table import boxes_from_table
from workbench.boxes import symmetric_orders as box_symmetric_orders
from workbench.dataio.atomic import check_output_dir
from workbench.dataio.errors import DataFormatError
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color
from workbench.dataio.label_dataset import LabelDataset, read_label_dataset
from workbench.dataio.outputs import write_localisation
from workbench.dataio.scene_folder import read_scene
from workbench.dataio.summary_json import measured
from workbench.evaluate.object_pose import (
    ADD_FRACTION,
    add_error,
    add_s_error,
    corner_order_error,
    mesh_reprojection_error,
    object_diameter,
    object_pose_errors,
    object_vertices,
)
from workbench.evaluate.poses import rotation_angle_deg
from workbench.models.data import resize_for_network
from workbench.models.keypoint_crop_train import refine_keypoints
from workbench.models.keypoint_train import (
    KeypointTrainConfig,
    match_objects,
    predict_keypoints,
    symmetric_point_error,
)
from workbench.pipelines.detection import labelled_scene
from workbench.pipelines.keypoint_crops import (
    crop_stage_classes,
    load_crop_model,
    measured_point_sigmas,
)
from workbench.pipelines.keypoints import (
    POINT_COLUMNS,
    label_points,
    load_keypoint_model,
    measured_point_error,
    object_symmetry,
)
from workbench.pipelines.localisation_truth import TrueProjections
from workbench.pipelines.progress import Progress, frames_progress, progress_or_quiet
from workbench.pipelines.sources import DetectionSource
from workbench.pose.box_fit import fit_predictions, moved_px
from workbench.pose.localize import DEFAULT_GATE_PX, LocalizeConfig, localize_from_objects
from workbench.pose.pnp import PnPConfig, solve_pnp
from workbench.structs import Camera, Scene
from workbench.transforms import invert_pose

ACCURATE_PX = 5.0  # the thesis' threshold


@dataclass(frozen=True)
class LocalisationConfig:
    """The association and PnP settings, whether each object's predicted points become the
    projection of the box that fits them closest (``fit_boxes``, ``pose.box_fit``), how
    many mesh vertices per object the reprojection metric uses, the batch of frames per
    prediction."""

    localize: LocalizeConfig = field(default_factory=LocalizeConfig)
    fit_boxes: bool = True
    max_mesh_vertices: int = 2000
    batch_size: int = 8


@dataclass
class LocalisationResult:
    """keypoints: one row per predicted object (frame_id, pred_id, class, score, object_id
    associated or -1, box_fit_px: the mean distance the box fit moved its points, NaN when
    not fitted; u0..v8); poses: one row per frame (frame_id, T_world_from_cam 16
    floats, n_objects, n_points, n_inliers, status, error_px, rotation_error_deg,
    translation_error_cm); objects: one row per labelled object and frame with its errors;
    summary: the medians and accuracies; seconds: time per step."""

    keypoints: pd.DataFrame
    poses: pd.DataFrame
    objects: pd.DataFrame
    summary: dict
    seconds: dict


def _object_pose(box, points: np.ndarray, labelled: np.ndarray, symmetry: str, camera: Camera):
    """The camera's T_cam_from_world from one object's predicted points (9, 2) alone (EPnP +
    LM), in the box's equivalent corner order closest to the labelled points (a symmetric
    box fits several camera poses exactly; the labels say which is the stored one); None
    when PnP gives no pose."""
    orders = box_symmetric_orders(symmetry)
    distance = np.linalg.norm(points[None] - labelled[orders], axis=-1).mean(axis=1)
    order = orders[int(np.argmin(distance))]
    single = PnPConfig(min_points=6, ransac=False, min_inliers=4)
    pose = solve_pnp(box.control_points()[order], points, camera, single)
    return pose.T_cam_from_points if pose.ok else None


def _pose_metrics(T, T_true, box, mesh, diameter, symmetry: str, camera: Camera) -> dict:
    """The metrics of an object's pose T (T_cam_from_world from its points alone; None when
    PnP gave none) against the stored T_true: rotation and translation, and with its mesh
    vertices the mesh reprojection error and ADD (ADD-S when symmetric) over the diameter."""
    if T is None:
        return {}
    rotation, translation = object_pose_errors(T_true, T, box.center)
    out = {"rotation_error_deg": rotation, "translation_error_cm": 100.0 * translation}
    if len(mesh):
        out["error_mesh_px"] = mesh_reprojection_error(mesh, camera, invert_pose(T))
        add = add_error(mesh, T_true, T) if symmetry == "none" else add_s_error(mesh, T_true, T)
        out["add_fraction"] = add / max(diameter, 1e-12)
    return out


def _object_rows(frame, found, labels, boxes_by_id, symmetry, vertices, diameters, truth, match_px):
    """Per labelled object of the frame: matched prediction, its 9-point error and corner
    order, and the metrics of the pose from that object alone (mesh reprojection, ADD or
    ADD-S, rotation and translation)."""
    points, ids, names = label_points(labels.frame_labels, frame.frame_id)
    classes = np.array(names)
    found_classes = [d["class_name"] for d in found]
    keyed = [{"class": found_classes[j], "points": d["points"]} for j, d in enumerate(found)]
    pairs = dict(match_objects(keyed, points, classes, match_px))
    T_true = invert_pose(frame.camera.T_world_from_cam)
    rows = []
    for t, object_id in enumerate(ids):
        sym = symmetry.get(int(object_id), "none")
        row = dict.fromkeys(OBJECT_COLUMNS, np.nan)
        row.update(frame_id=frame.frame_id, object_id=int(object_id), symmetry=sym, pred_id=-1)
        row["class"] = names[t]
        true_points = truth.points(frame, object_id)
        if true_points is not None:
            row["label_error_px"] = symmetric_point_error(points[t], true_points, sym)
        if t in pairs:
            prediction = found[pairs[t]]
            row["pred_id"] = prediction["pred_id"]
            row["error_points_px"] = symmetric_point_error(prediction["points"], points[t], sym)
            row["corner_order_error"] = corner_order_error(prediction["points"], points[t], sym)
            if true_points is not None:
                row["error_truth_px"] = symmetric_point_error(
                    prediction["points"], true_points, sym
                )
            box = boxes_by_id.get(int(object_id))
            if box is not None:
                T = _object_pose(box, prediction["points"], points[t], sym, frame.camera)
                mesh = vertices.get(int(object_id), np.zeros((0, 3)))
                row.update(_pose_metrics(T, T_true, box, mesh, diameters.get(int(object_id)),
                                         sym, frame.camera))  # fmt: skip
        rows.append(row)
    return rows


class KeypointPredictor:
    """The trained network as the localisation's predictor: ``predictor(frames, images)``
    gives, per frame image (H, W, 3) uint8, the decoded objects (class index, score, points
    (9, 2) frame pixels), resized and batched as in training. ``crops``: a crop stage
    (``models.keypoint_crops``, trained for the same classes) that regresses each object's
    points again in its crop of the full-resolution frame (the first stage's points kept
    as ``first_points``), only those of ``crop_classes`` (names; None: every class,
    ``pipelines.keypoint_crops.crop_stage_classes``). ``gate_px`` and ``ransac_px``: the
    last stage's measured 90th percentile and mean 9-point errors
    (``pipelines.keypoints.measured_point_error``), from which the association's gate
    (``association_gate``) and the final PnP's RANSAC threshold come. ``fit_boxes``: each
    object's points replaced by the projection of the box that fits them closest under the
    frame's camera (``pose.box_fit.fit_predictions``), each point weighted by its class's
    measured error in ``point_sigmas`` (name -> (9,) pixels,
    ``pipelines.keypoint_crops.measured_point_sigmas``; None or a class not named: equal)."""

    def __init__(
        self, model, train_config: KeypointTrainConfig, min_score: float | None = None,
        gate_px: float | None = None, crops=None, ransac_px: float | None = None,
        crop_classes: tuple[str, ...] | None = None, fit_boxes: bool = True,
        point_sigmas: dict[str, np.ndarray] | None = None,
    ):  # fmt: skip
        self.model, self.train_config, self.gate_px = model, train_config, gate_px
        self.ransac_px, self.crop_classes, self.fit_boxes = ransac_px, crop_classes, fit_boxes
        self.class_names = tuple(model.config.classes)
        self.point_sigmas = {self.class_names.index(c): np.asarray(sigma, np.float64)
                             for c, sigma in (point_sigmas or {}).items() if c in self.class_names}  # fmt: skip
        self.min_score = train_config.min_score if min_score is None else min_score
        self.crops = crops
        if crops is not None and tuple(crops.config.classes) != self.class_names:
            raise ValueError(f"the crop stage's classes {list(crops.config.classes)} differ "
                             f"from the keypoint model's {list(self.class_names)}")  # fmt: skip

    def __call__(self, frames, images) -> list[list[dict]]:
        small = [resize_for_network(im, self.train_config.input_scale) for im in images]
        sizes = [(im.shape[1], im.shape[0]) for im in images]
        found = predict_keypoints(self.model, small, sizes, self.min_score, len(small))
        if self.crops is not None:
            chosen = self.crop_classes
            classes = None if chosen is None else {self.class_names.index(c) for c in chosen}
            found = refine_keypoints(self.crops, images, found, classes=classes)
        if self.fit_boxes:
            pairs = zip(found, frames, strict=True)
            found = [fit_predictions(f, frame.camera, self.point_sigmas) for f, frame in pairs]
        return found


def localize_scene(
    scene: Scene,
    labels: LabelDataset,
    predictor,
    config: LocalisationConfig | None = None,
    progress: Callable[[object], None] | None = None,
    match_px: float = 64.0,
) -> LocalisationResult:
    """Predict (``predictor(frames, images)``, a ``KeypointPredictor`` or any callable with
    its ``class_names``), associate and localise every valid frame with a colour image;
    measure against the scene's stored poses and the labels (a prediction matches a label
    within ``match_px`` of its centre). ``progress(frame)`` after each frame."""
    config = config or LocalisationConfig()
    gate_px, gate_from = association_gate(
        config.localize.gate_px, getattr(predictor, "gate_px", None)
    )
    # A RANSAC threshold under the points' own error would keep a few of them by chance.
    ransac_px = config.localize.ransac_px or getattr(predictor, "ransac_px", None)
    localize_config = replace(config.localize, gate_px=gate_px, ransac_px=ransac_px)
    class_names = tuple(predictor.class_names)
    kept = labels.objects[labels.objects["kept"]].sort_values("object_id")
    boxes = boxes_from_table(kept, "objects.parquet")
    boxes_by_id = dict(zip(kept["object_id"].astype(int), boxes, strict=True))
    symmetry = object_symmetry(kept, "objects.parquet")
    index = {name: k for k, name in enumerate(class_names)}
    box_classes = np.array([index.get(c, -1) for c in kept["class"]], np.int64)
    box_symmetry = [symmetry[int(i)] for i in kept["object_id"]]
    vertices = object_vertices(scene, kept["object_id"].tolist(), config.max_mesh_vertices)
    diameters = {k: object_diameter(v) for k, v in vertices.items() if len(v)}
    truth = TrueProjections(scene)
    frames = [f for f in scene.frames if f.valid and f.color_path]
    seconds = {"read": 0.0, "network": 0.0, "pnp": 0.0, "evaluate": 0.0}
    keypoint_rows, pose_rows, object_rows = [], [], []
    next_id = 0
    for start in range(0, len(frames), config.batch_size):
        chunk = frames[start : start + config.batch_size]
        t0 = time.perf_counter()
        images = [read_color(frame_image_path(scene, f, "color")) for f in chunk]
        t1 = time.perf_counter()
        predicted = predictor(chunk, images)
        t2 = time.perf_counter()
        seconds["read"] += t1 - t0
        seconds["network"] += t2 - t1
        for frame, found in zip(chunk, predicted, strict=True):
            t3 = time.perf_counter()
            points = np.array([d["points"] for d in found]).reshape(-1, 9, 2)
            classes = np.array([d["class"] for d in found], np.int64)
            located = localize_from_objects(
                points, classes, boxes, box_classes, box_symmetry, frame.camera, localize_config
            )
            t4 = time.perf_counter()
            for k, d in enumerate(found):
                d["pred_id"], d["class_name"] = next_id, class_names[d["class"]]
                associated = located.box_index[k]
                keypoint_rows.append(
                    (frame.frame_id, next_id, d["class_name"], d["score"],
                     int(kept["object_id"].iloc[associated]) if associated >= 0 else -1,
                     moved_px(d), *d["points"].reshape(-1).tolist())
                )  # fmt: skip
                next_id += 1
            pose_rows.append(_pose_row(frame, located.pose))
            object_rows += _object_rows(
                frame, found, labels, boxes_by_id, symmetry, vertices, diameters, truth, match_px
            )
            seconds["pnp"] += t4 - t3
            seconds["evaluate"] += time.perf_counter() - t4
            if progress:
                progress(frame)
    keypoints = pd.DataFrame(
        keypoint_rows,
        columns=["frame_id", "pred_id", "class", "score", "object_id", "box_fit_px", *POINT_COLUMNS],
    )  # fmt: skip
    poses = pd.DataFrame(pose_rows, columns=POSE_COLUMNS)
    objects = pd.DataFrame(object_rows, columns=OBJECT_COLUMNS)
    summary = {**summarize(poses, objects), "gate_px": gate_px, "gate_from": gate_from,
               "ransac_px": ransac_px or config.localize.pnp.reprojection_px}  # fmt: skip
    return LocalisationResult(keypoints, poses, objects, summary, seconds)


# A prediction is compared with a box projected under a pose from another object's predicted
# points: both carry the model's error, so a right association agrees within about the sum
# of two. Chosen on the validation room (2x localised more frames, with smaller errors, than
# 1x), never on the unseen one.
GATE_ERRORS = 2.0


def association_gate(configured: float | None, measured: float | None) -> tuple[float, str]:
    """The association gate (pixels) and where it comes from: the config's when set, else
    ``GATE_ERRORS`` times the predictor's measured 9-point error, else ``DEFAULT_GATE_PX``."""
    if configured is not None:
        return float(configured), "config"
    if measured is not None:
        return GATE_ERRORS * float(measured), "twice the model's validation error (90th percentile)"
    return DEFAULT_GATE_PX, "default (the predictor states no measured error)"


POSE_COLUMNS = ["frame_id", "T_world_from_cam", "n_objects", "n_points", "n_inliers", "status",
                "error_px", "rotation_error_deg", "translation_error_cm"]  # fmt: skip
OBJECT_COLUMNS = ["frame_id", "object_id", "class", "symmetry", "pred_id", "error_points_px",
                  "error_mesh_px", "add_fraction", "corner_order_error", "rotation_error_deg",
                  "translation_error_cm", "error_truth_px", "label_error_px"]  # fmt: skip


def _pose_row(frame, pose) -> tuple:
    stored = frame.camera.T_world_from_cam
    if pose.T_world_from_cam is None:
        T, rotation, translation = [np.nan] * 16, np.nan, np.nan
    else:
        T = pose.T_world_from_cam.reshape(-1).tolist()
        rotation = rotation_angle_deg(stored[:3, :3].T @ pose.T_world_from_cam[:3, :3])
        translation = 100.0 * float(np.linalg.norm(stored[:3, 3] - pose.T_world_from_cam[:3, 3]))
    return (frame.frame_id, T, pose.n_objects, pose.n_points, pose.n_inliers, pose.status,
            pose.error_px, rotation, translation)  # fmt: skip


def object_summary(objects: pd.DataFrame) -> dict:
    """The thesis' per-object metrics over labelled objects (unmatched ones and refused
    poses count as failures in the accuracies): 5-px accuracies of the mesh vertices and of
    the 9 points, ADD (ADD-S for symmetric objects) under 10 % of the diameter, the mean
    9-point error and corner-order error and the median rotation / translation errors over
    the matched; where the scene has its truth, the mean 9-point error of the matched
    predictions against the true boxes' projections and that of the labels themselves
    (NaN without truth)."""
    n = len(objects)

    def share(column: str, limit: float) -> float:
        return float((objects[column] < limit).sum() / n) if n else float("nan")

    def statistic(column: str, how: str) -> float:
        values = objects[column].dropna()
        return float(getattr(values, how)()) if len(values) else float("nan")

    return {
        "n_objects": n,
        "found": float((objects["pred_id"] >= 0).sum() / n) if n else float("nan"),
        "acc5_mesh": share("error_mesh_px", ACCURATE_PX),
        "acc5_points": share("error_points_px", ACCURATE_PX),
        "add_accuracy": share("add_fraction", ADD_FRACTION),
        "mean_points_px": statistic("error_points_px", "mean"),
        "mean_points_truth_px": statistic("error_truth_px", "mean"),
        "mean_label_error_px": statistic("label_error_px", "mean"),
        "corner_order_error": statistic("corner_order_error", "mean"),
        "median_object_rotation_deg": statistic("rotation_error_deg", "median"),
        "median_object_translation_cm": statistic("translation_error_cm", "median"),
    }


def summarize(poses: pd.DataFrame, objects: pd.DataFrame) -> dict:
    """Frames localised, median camera errors and the refusals' reasons, the object metrics
    of ``object_summary`` over all objects and per class ("per_class")."""
    located = poses[poses["status"] == ""]

    def median(column: str) -> float:
        return float(located[column].median()) if len(located) else float("nan")

    per_class = {str(c): object_summary(rows) for c, rows in objects.groupby("class", sort=True)}
    return {
        "n_frames": len(poses),
        "n_localised": len(located),
        "median_rotation_error_deg": median("rotation_error_deg"),
        "median_translation_error_cm": median("translation_error_cm"),
        **object_summary(objects),
        "per_class": per_class,
        "refusals": poses.loc[poses["status"] != "", "status"]
        .str.replace(r" \(.*\)$", "", regex=True)
        .value_counts()
        .to_dict(),
    }


def errors_text(summary: dict) -> str:
    """The median camera errors of ``summarize``'s summary for a person: "median error
    1.23 deg, 4.5 cm", or why there is none."""
    if not summary["n_localised"]:
        return "no frame localised, so no camera error to measure"
    return (
        f"median error {measured(summary['median_rotation_error_deg'], '.2f', ' deg')}, "
        f"{measured(summary['median_translation_error_cm'], '.1f', ' cm')}"
    )


@dataclass(frozen=True, eq=False)
class LocalisationRun:
    """What ``main`` returns: the scene read, its label dataset, the result, what
    summary.json holds and the folder written."""

    scene: Scene
    labels: LabelDataset
    result: LocalisationResult
    summary: dict
    out_dir: Path


def main(
    config: LocalisationConfig,
    scene_dir: str | Path,
    out_dir: str | Path,
    source: DetectionSource,
    *,
    labels_dir: str | Path,
    crops_dir: str | Path | None = None,
    progress: Progress | None = None,
) -> LocalisationRun:
    """The localisation workflow: read the scene and its label dataset (``labels_dir``,
    which must be of this scene) -> the keypoint model (``source.model``, on its device and
    threads, keeping predictions of ``source.score_threshold``; None: the model's) predicts
    every valid frame's control points (refined by the crop stage in ``crops_dir`` when
    given) -> association and PnP -> measured against the
    stored poses -> write ``out_dir`` (``dataio.outputs.write_localisation``; refused before
    any work when it is not the workbench's to replace)."""
    progress = progress_or_quiet(progress)
    if not source.model:
        raise ValueError("localisation needs a keypoint model (train keypoints) as its source")
    inputs = [Path(scene_dir), Path(labels_dir), Path(source.model)]
    inputs += [Path(crops_dir)] if crops_dir is not None else []
    check_output_dir(out_dir, "localisation", inputs)
    scene = read_scene(scene_dir)
    labelled = labelled_scene(Path(labels_dir))
    if labelled.name != scene.name:
        raise DataFormatError(labels_dir, f"labels scene {labelled.name!r}, not {scene.name!r}")
    labels = read_label_dataset(labels_dir)
    model, train_config = load_keypoint_model(source.model, source.device, source.threads)
    crops = crop_classes = None
    if crops_dir is not None:
        crops = load_crop_model(Path(crops_dir), source.device, source.threads)[0]
        crop_classes = crop_stage_classes(Path(crops_dir), Path(source.model))
    last_stage = source.model if crops_dir is None else Path(crops_dir)
    gate_px, ransac_px = (measured_point_error(last_stage, s) for s in ("p90_px", "mean_px"))
    sigmas = measured_point_sigmas(Path(crops_dir)) if crops_dir is not None else None
    try:
        predictor = KeypointPredictor(
            model,
            train_config,
            source.score_threshold,
            gate_px,
            crops,
            ransac_px,
            crop_classes,
            config.fit_boxes,
            sigmas,
        )
    except ValueError as err:
        raise DataFormatError(Path(crops_dir) / "manifest.json", str(err), key="classes") from err
    frames = [f for f in scene.frames if f.valid and f.color_path]
    bar = frames_progress(lambda frame: None, len(frames), "localize", progress.bars)
    with progress.step(f"localising {len(frames)} frames of {scene.name}"):
        result = localize_scene(scene, labels, predictor, config, bar, train_config.match_px)
    summary = {**result.summary, "scene": scene.name, "model": str(source.model),
               "crops": str(crops_dir) if crops_dir is not None else None,
               "fit_boxes": config.fit_boxes, "box_fit_weighted": bool(config.fit_boxes and sigmas),
               "crop_classes": list(crop_classes) if crop_classes is not None else None}  # fmt: skip
    write_localisation(out_dir, result_tables(result), summary, inputs)
    return LocalisationRun(scene, labels, result, summary, Path(out_dir))


def result_tables(result: LocalisationResult) -> dict:
    """The result's tables by the names of the output folder (``dataio.outputs``)."""
    return {"keypoints": result.keypoints, "poses": result.poses, "objects": result.objects}
