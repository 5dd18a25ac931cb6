"""The coral paper's pipeline end to end: 2D detections -> per-view 3D boxes
(``lift.backproject``) -> merged objects (``fuse.merge``) -> evaluation as the paper did
(section 5: the merged boxes projected, with distortion, into the images their members came
from, VOC 11-point mAP at IoU 0.2..0.8 per class) and beyond it (into every image where the
object is visible; 3D AP at IoU_vol 0.25 and 0.5; objects found, missed and duplicated).

    run = main(BackprojectConfig(), scene_dir, out_dir, DetectionSource(oracle="default"))
    run.result.objects, run.result.ap3d_50, run.inputs.scene     # read -> ... -> written

    inputs = prepare(BackprojectConfig(), scene_dir, source)    # read, truth, detections, mesh
    result = run_config(config, inputs)                         # one config on prepared inputs
    compare_methods(scene, detections, truth_2d)   # the paper's Table 2, one row per method
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.camera import pixel_rays
from workbench.dataio.atomic import check_output_dir
from workbench.dataio.backprojection import write_backprojection
from workbench.dataio.scene_folder import read_face_labels, read_scene
from workbench.evaluate.metrics3d import evaluate_3d
from workbench.evaluate.objects import found_missed_duplicated, reproject
from workbench.evaluate.voc import mean_ap_over_thresholds
from workbench.fuse.merge import merge_views
from workbench.lift.backproject import backproject
from workbench.lift.config import METHOD_NAMES, LiftConfig
from workbench.lift.mesh_index import MeshIndex
from workbench.pipelines.casting import cast_in_batches
from workbench.pipelines.progress import Progress, progress_or_quiet
from workbench.pipelines.scene_inputs import check_method_fits, mesh_index, truth_boxes
from workbench.pipelines.sources import DetectionSource, detections_for
from workbench.structs import Scene

THRESHOLDS_2D = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)


@dataclass(frozen=True)
class BackprojectConfig:
    """A back-projection run: how detections are lifted (``lift``), the 3D IoU above which per-view
    boxes merge, and how merged boxes are fitted."""

    lift: LiftConfig = field(default_factory=LiftConfig)
    merge_iou: float = 0.6
    # merged boxes from faces: "min_area" (oriented) or "aabb" (the paper)
    box_fit: str = "min_area"

    def __post_init__(self) -> None:
        if not 0.0 <= self.merge_iou <= 1.0:
            raise ValueError(
                f"BackprojectConfig.merge_iou must lie in [0, 1], got {self.merge_iou}"
            )


@dataclass(frozen=True)
class BackprojectEvaluation:
    """The evaluation tables of one run (needs the scene's truth)."""

    map_2d: pd.DataFrame  # VOC 11-point AP of the detections per class and IoU 0.2..0.8
    map_reprojected: pd.DataFrame  # the merged boxes in their members' images (the paper)
    map_reprojected_visible: pd.DataFrame  # ... in every image where they are visible
    ap_3d: pd.DataFrame  # 3D AP per class at IoU_vol 0.25 and 0.5
    counts: dict  # truth_objects_seen, found, missed, duplicated, false_objects

    def tables(self) -> dict[str, pd.DataFrame]:
        """The evaluation tables by the names the output folder gives their files."""
        return {
            "map_2d": self.map_2d,
            "map_reprojected": self.map_reprojected,
            "map_reprojected_visible": self.map_reprojected_visible,
            "ap_3d": self.ap_3d,
        }


@dataclass(frozen=True)
class BackprojectResult:
    """What ``run`` returns: the per-view boxes (one row per detection, with its status),
    the merged objects, the ray statistics and, with truth, the evaluation."""

    config: BackprojectConfig
    view_boxes: pd.DataFrame
    objects: pd.DataFrame
    rays: dict
    evaluation: BackprojectEvaluation | None = None

    @property
    def n_view_boxes(self) -> int:
        return int(self.view_boxes["cx"].notna().sum())

    @property
    def n_objects(self) -> int:
        return int(len(self.objects))

    def _mean(self, table: str) -> float | None:
        if self.evaluation is None:
            return None
        return float(getattr(self.evaluation, table).iloc[-1]["mean"])

    def at_iou_50(self, table: str) -> float | None:
        """The mean over classes of AP at IoU 0.5 alone, of ``table`` (map_2d,
        map_reprojected or map_reprojected_visible)."""
        if self.evaluation is None:
            return None
        return float(getattr(self.evaluation, table).iloc[-1]["AP@0.5"])

    def _ap3d(self, iou: float) -> float | None:
        if self.evaluation is None:
            return None
        per = self.evaluation.ap_3d
        return float(per[(per.iou_threshold == iou) & (per.n_gt > 0)]["ap"].mean())

    @property
    def map_2d(self) -> float | None:
        return self._mean("map_2d")

    @property
    def map_reprojected(self) -> float | None:
        return self._mean("map_reprojected")

    @property
    def map_reprojected_visible(self) -> float | None:
        return self._mean("map_reprojected_visible")

    @property
    def ap3d_25(self) -> float | None:
        return self._ap3d(0.25)

    @property
    def ap3d_50(self) -> float | None:
        return self._ap3d(0.5)

    def summary(self) -> dict:
        """The numbers of summary.json (config, rays, counts; metrics with truth)."""
        config = self.config
        summary = {
            "config": {
                "lift": asdict(config.lift),
                "merge_iou": config.merge_iou,
                "box_fit": config.box_fit,
            },
            "rays": self.rays,
            "n_view_boxes": self.n_view_boxes,
            "n_objects": self.n_objects,
        }
        if self.evaluation is not None:
            summary.update(
                map_2d=self.map_2d,
                map_reprojected=self.map_reprojected,
                map_reprojected_visible=self.map_reprojected_visible,
                ap3d_25=self.ap3d_25,
                ap3d_50=self.ap3d_50,
                counts=self.evaluation.counts,
            )
        return summary


def run(
    config: BackprojectConfig,
    scene: Scene,
    detections: pd.DataFrame,
    truth_2d: pd.DataFrame | None = None,
    mesh: MeshIndex | None = None,
    lifted: tuple[pd.DataFrame, dict] | None = None,
) -> BackprojectResult:
    """Lift, merge and (with ``truth_2d`` and the scene's truth boxes) evaluate.

    Args:
        detections: the detections table (``detection_table.DETECTION_COLUMNS``).
        truth_2d: truth 2D boxes (frame_id, object_id, class, x1, y1, x2, y2), e.g.
            ``detect.oracle.truth_boxes_2d``; None skips the evaluation.
        mesh: ``mesh_index(scene)`` when the caller runs several configs on one scene.
        lifted: (view boxes, ray stats) of ``backproject`` computed already, e.g. in
            batches on an executor (``pipelines.casting``); they must be of ``config.lift``.
    """
    mesh = mesh or mesh_index(scene)
    view_boxes, rays = lifted or backproject(scene, detections, mesh, config.lift)
    objects = merge_views(
        view_boxes,
        config.merge_iou,
        mesh.vertices,
        mesh.faces,
        from_faces=config.lift.spec.keeps_faces,
        box_fit=config.box_fit,
    )
    frame_of = dict(zip(view_boxes["det_id"], view_boxes["frame_id"], strict=True))
    objects["member_frame_ids"] = [
        [int(frame_of[d]) for d in ids] for ids in objects["member_det_ids"]
    ]
    objects.insert(0, "scene", scene.name)
    evaluation = None
    if truth_2d is not None and scene.truth is not None:
        evaluation = evaluate(scene, detections, objects, truth_2d, mesh)
    return BackprojectResult(config, view_boxes, objects, rays, evaluation)


def evaluate(
    scene: Scene,
    detections: pd.DataFrame,
    objects: pd.DataFrame,
    truth_2d: pd.DataFrame,
    mesh: MeshIndex,
) -> BackprojectEvaluation:
    """The coral paper's evaluation and ours, of merged ``objects`` against the truth."""
    gt2d = truth_2d.rename(columns={"frame_id": "image_id"})[
        ["image_id", "class", "x1", "y1", "x2", "y2"]
    ]
    det2d = detections.rename(columns={"frame_id": "image_id"})[
        ["image_id", "class", "score", "x1", "y1", "x2", "y2"]
    ]
    return BackprojectEvaluation(
        map_2d=mean_ap_over_thresholds(gt2d, det2d, THRESHOLDS_2D, "voc07"),
        map_reprojected=mean_ap_over_thresholds(
            gt2d, reproject(scene, objects), THRESHOLDS_2D, "voc07"
        ),
        map_reprojected_visible=mean_ap_over_thresholds(
            gt2d, reproject(scene, objects, "visible", mesh), THRESHOLDS_2D, "voc07"
        ),
        ap_3d=evaluate_3d(scene.truth, objects, (0.25, 0.5)).per_class,
        counts=found_missed_duplicated(scene.truth, objects, set(truth_2d["object_id"])),
    )


def compare_methods(
    scene: Scene,
    detections: pd.DataFrame,
    truth_2d: pd.DataFrame,
    methods=METHOD_NAMES,
    merge_ious=(0.6,),
    lift: LiftConfig | None = None,
    mesh: MeshIndex | None = None,
) -> pd.DataFrame:
    """The paper's Table 2 and its 3D view: one row per (merge_iou, method) with 2D mAP,
    reprojected mAP (members' images, and every image where visible), the same three at IoU
    0.5 alone (``*_50``), 3D AP@0.25 / 0.5 and the object counts. ``lift`` gives the other LiftConfig fields (its method is replaced)."""
    mesh = mesh or mesh_index(scene)
    lift = lift or LiftConfig()
    rows = []
    for merge in merge_ious:
        for method in methods:
            config = BackprojectConfig(replace(lift, method=method), merge)
            result = run(config, scene, detections, truth_2d, mesh)
            rows.append(
                {
                    "merge_iou": merge,
                    "method": method,
                    "map_2d": result.map_2d,
                    "map_reprojected": result.map_reprojected,
                    "map_reprojected_visible": result.map_reprojected_visible,
                    "ap3d_25": result.ap3d_25,
                    "ap3d_50": result.ap3d_50,
                    "map_2d_50": result.at_iou_50("map_2d"),
                    "map_reprojected_50": result.at_iou_50("map_reprojected"),
                    "map_reprojected_visible_50": result.at_iou_50("map_reprojected_visible"),
                    **(result.evaluation.counts if result.evaluation else {}),
                }
            )
    return pd.DataFrame(rows)


def write(result: BackprojectResult, out_dir: str | Path, inputs=()) -> Path:
    """``result`` as a back-projection folder (``dataio.backprojection``), atomically."""
    tables = result.evaluation.tables() if result.evaluation is not None else {}
    return write_backprojection(
        out_dir, result.view_boxes, result.objects, result.summary(), tables, inputs
    )


@dataclass(frozen=True, eq=False)
class BackprojectInputs:
    """What a run reads and derives before lifting: the scene, its truth 2D boxes (None
    without truth), the detections and the mesh with its face classes."""

    scene: Scene
    truth_2d: pd.DataFrame | None
    detections: pd.DataFrame
    mesh: MeshIndex


@dataclass(frozen=True, eq=False)
class BackprojectRun:
    """What ``main`` returns: the prepared inputs, the result and the folder written."""

    inputs: BackprojectInputs
    result: BackprojectResult
    out_dir: Path

    @property
    def summary(self) -> dict:
        """What summary.json holds (every driver's run has one)."""
        return self.result.summary()


def prepare(
    config: BackprojectConfig,
    scene_dir: str | Path,
    source: DetectionSource,
    *,
    executor=None,
    frames_per_task: int = 32,
    progress: Progress | None = None,
) -> BackprojectInputs:
    """Read the scene, check the method fits its mesh, take the truth boxes from its
    instance masks (when it has truth), the detections from ``source`` and the mesh index."""
    progress = progress_or_quiet(progress)
    with progress.step(f"reading {scene_dir}"):
        scene = read_scene(scene_dir)
    check_method_fits(scene, config.lift.method)
    truth_2d = None
    if scene.truth is not None and any(f.instance_path for f in scene.frames):
        with progress.step(f"truth boxes from {len(scene.frames)} instance masks"):
            truth_2d = truth_boxes(scene, progress=progress.bars)
    detections = detections_for(
        scene, source, truth_2d, executor=executor, frames_per_task=frames_per_task,
        progress=progress,
    )  # fmt: skip
    with progress.step(f"mesh index ({scene.mesh.n_faces if scene.mesh else 0} faces)"):
        mesh = mesh_index(scene)
    return BackprojectInputs(scene, truth_2d, detections, mesh)


def main(
    config: BackprojectConfig,
    scene_dir: str | Path,
    out_dir: str | Path,
    source: DetectionSource,
    *,
    executor=None,
    frames_per_task: int = 32,
    progress: Progress | None = None,
) -> BackprojectRun:
    """The back-projection workflow: read -> check -> truth -> detections -> lift (in this
    process, or on ``executor`` in tasks of ``frames_per_task`` frames) -> merge ->
    evaluate -> write ``out_dir`` (``dataio.backprojection``; refused before any work when
    it is not the workbench's to replace)."""
    progress = progress_or_quiet(progress)
    inputs = [Path(scene_dir), *source.inputs]
    check_output_dir(out_dir, "backprojection", inputs)
    prepared = prepare(
        config, scene_dir, source, executor=executor, frames_per_task=frames_per_task,
        progress=progress,
    )  # fmt: skip
    detections = prepared.detections
    n_frames = detections["frame_id"].nunique()
    lifted = None
    if executor is not None:
        with progress.step(f"casting {len(detections)} detections on {n_frames} frames"):
            lifted = cast_in_batches(
                scene_dir, detections, config.lift, executor, frames_per_task,
                progress=progress.bars,
            )  # fmt: skip
    with progress.step(f"lifting {len(detections)} detections on {n_frames} frames, merging, evaluating"):  # fmt: skip
        result = run(config, prepared.scene, detections, prepared.truth_2d, prepared.mesh, lifted)
    write(result, out_dir, inputs)
    return BackprojectRun(prepared, result, Path(out_dir))


def review_data(
    scene: Scene,
    detections: pd.DataFrame,
    objects: pd.DataFrame,
    mesh: MeshIndex,
    rays_per_detection: int = 5,
) -> dict:
    """What a review recording shows beyond the tables: per frame a sample of each
    detection's rays (corners and centre) with their hits, and the merged boxes reprojected
    into the frame, and the mesh's per-face classes (a segmenter's) with the true ones, when
    the scene folder has them. Returns {"rays": {frame_id: (origins, ends, hit)},
    "reprojected": table, "face_labels": (predicted (F,) or None, true (F,) or None)}."""
    frames = {f.frame_id: f for f in scene.frames}
    rays = {}
    for frame_id, dets in detections.groupby("frame_id"):
        frame = frames.get(int(frame_id))
        if frame is None or not frame.valid:
            continue
        b = dets[["x1", "y1", "x2", "y2"]].to_numpy(float)
        pts = np.concatenate(
            [b[:, [0, 1]], b[:, [2, 1]], b[:, [2, 3]], b[:, [0, 3]], (b[:, :2] + b[:, 2:]) / 2]
        )[: rays_per_detection * len(b)]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            origins, directions = pixel_rays(frame.camera, pts)
        ok = np.all(np.isfinite(directions), axis=1)
        t, face = mesh.cast(origins[ok], directions[ok])
        hit = face >= 0
        length = np.where(hit, t, 3.0)
        rays[int(frame_id)] = (origins[ok], origins[ok] + directions[ok] * length[:, None], hit)
    return {
        "rays": rays,
        "reprojected": reproject(scene, objects) if len(objects) else pd.DataFrame(),
        "face_labels": (read_face_labels(scene), read_face_labels(scene, "face_class_id_true")),
    }
