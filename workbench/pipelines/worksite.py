"""The worksite paper end to end: 2D detections on an RGB-D sequence are lifted to 3D boxes
(``lift.rgbd``: frustum anchor, space carving, then the raw anchor, the geometric box or the
learned refinement), tracked over the frames (``fuse.tracker``) and spawned into, merged with
or updated in the building model (``fuse.building_model``); the model is measured against
the scene's truth (precision / recall / F1 at IoU_vol 0.5, moving objects ignored).

    run = main(WorksiteConfig(), scene_dir, out_dir, DetectionSource(oracle="default"))
    run.result.model, run.result.summary["f1"]              # read -> ... -> written

    detections = oracle_detections(scene, "default")        # or detections_for(...)
    result = run_worksite(scene, detections, WorksiteConfig())   # on a scene in memory

Ablations as the paper's Table 4: ``tracking=False`` spawns every lifted detection into the
model (merging still on), and ``merging=False`` as well adds every one as a new object.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from workbench.dataio.atomic import check_output_dir
from workbench.dataio.box_quality_file import read_box_quality
from workbench.dataio.errors import DataFormatError
from workbench.dataio.frame_images import (
    SENSOR_DEPTH_RANGE,
    check_depth_units,
    frame_image_path,
    read_frame_images,
)
from workbench.dataio.images import read_color
from workbench.dataio.outputs import write_worksite
from workbench.dataio.scene_folder import read_scene
from workbench.dataio.size_priors_file import read_size_priors
from workbench.evaluate.metrics3d import scene_precision_recall
from workbench.fuse.accumulate import FusedPoints
from workbench.fuse.building_model import BuildingModel, ModelUpdateConfig
from workbench.fuse.tracker import Detections3D, Tracker, TrackerConfig
from workbench.lift import rgbd
from workbench.lift.box_quality import predict_quality
from workbench.lift.size_priors import SizePriors
from workbench.pipelines.progress import Progress, progress_or_quiet
from workbench.pipelines.refine3d import load_refiner
from workbench.pipelines.scene_inputs import oracle_detections as oracle_detections
from workbench.pipelines.scene_inputs import priors_from_scenes as priors_from_scenes
from workbench.pipelines.sources import DetectionSource, detections_for
from workbench.pipelines.worksite_truth import ignored_truth as ignored_truth
from workbench.pipelines.worksite_truth import lifted_as_detections as lifted_as_detections
from workbench.pipelines.worksite_truth import measurable as measurable
from workbench.pipelines.worksite_truth import measurable_truth_2d as measurable_truth_2d
from workbench.pipelines.worksite_truth import seen_truth as seen_truth
from workbench.pipelines.worksite_truth import truth_boxes_per_frame as truth_boxes_per_frame
from workbench.structs import BoxQuality, Scene

LIFTINGS = ("anchor", "carved", "geometric", "learned")
# How a box refused for its score begins its reason (the score and threshold follow).
LOW_QUALITY_REASON = "box quality below"
LIFTED_COLUMNS = (
    "det_id", "frame_id", "class", "score", "x1", "y1", "x2", "y2",
    "anchor_x", "anchor_y", "anchor_z", "anchor_side", "n_depth_pixels",
    "cx", "cy", "cz", "sx", "sy", "sz", "yaw", "range_m", "at_border", "reason",
)  # fmt: skip


@dataclass(frozen=True)
class WorksiteConfig:
    """The lifting variant (``LIFTINGS``: the raw anchor, the carved voxels' box of the paper's
    geometric baseline, the object points' box of ``lift.object_points``, the learned
    refinement), the ablation switches, the least detection score, and the stages' own
    configs. With the geometric lifting and ``fuse_points``, a model object's box is fitted
    to the fused object points of its tracks' detections (``fuse.accumulate``, one point per
    ``fuse_voxel`` metres) instead of the mean of their boxes, with ``fuse_robust_fraction`` of
    the outlying points left out (a union of many frames pools each frame's leftover clutter;
    0.1 scored best of 0.02-0.15 on seeds 1 and 2, which the README's tables do not score).
    With a learned box quality (``run_worksite(box_quality=...)``, or the learned
    refinement's own, ``Refine3DConfig.predict_quality``), a box scored below
    ``min_box_quality`` is refused before tracking (0.2: on validation seed 4 it raised the
    geometric model's F1 from 0.79 to 0.96, and 0.2-0.5 tied; 0 keeps every box).
    Truth objects count in the
    evaluation when seen in ``min_truth_frames`` frames with ``min_truth_pixels`` pixels or
    more."""

    lifting: str = "geometric"
    tracking: bool = True
    merging: bool = True
    min_score: float = 0.3
    min_box_quality: float = 0.2
    fuse_points: bool = True
    fuse_voxel: float = 0.01
    fuse_robust_fraction: float = 0.1
    lift: rgbd.RgbdLiftConfig = field(default_factory=rgbd.RgbdLiftConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    model: ModelUpdateConfig = field(default_factory=ModelUpdateConfig)
    eval_iou: float = 0.5
    min_truth_frames: int = 3
    min_truth_pixels: int = 50

    def __post_init__(self) -> None:
        if self.lifting not in LIFTINGS:
            raise ValueError(f"WorksiteConfig.lifting must be one of {LIFTINGS}, got {self.lifting!r}")  # fmt: skip
        if not 0 <= self.fuse_robust_fraction < 0.5:
            raise ValueError(f"WorksiteConfig.fuse_robust_fraction must lie in [0, 0.5), got {self.fuse_robust_fraction!r}")  # fmt: skip
        if not 0 <= self.min_box_quality < 1:
            raise ValueError(f"WorksiteConfig.min_box_quality must lie in [0, 1), got {self.min_box_quality!r}")  # fmt: skip
        if not self.fuse_voxel > 0:
            raise ValueError(f"WorksiteConfig.fuse_voxel must be positive, got {self.fuse_voxel!r}")  # fmt: skip

    def model_update(self) -> ModelUpdateConfig:
        """The model-update config with this run's merging switch."""
        return replace(self.model, merging=self.merging)


@dataclass(frozen=True)
class WorksiteResult:
    """Per-detection lifting (``lifted``), per-frame live tracks, the model, its events, the
    summary (counts, precision / recall / F1) and the per-class evaluation."""

    lifted: pd.DataFrame
    tracks: pd.DataFrame
    model: pd.DataFrame
    events: pd.DataFrame
    evaluation: pd.DataFrame | None
    summary: dict


def lift_frame(
    scene: Scene,
    frame,
    detections: pd.DataFrame,
    config: WorksiteConfig,
    refiner: Callable | None = None,
    depth: np.ndarray | None = None,
    color: np.ndarray | None = None,
    priors: SizePriors | None = None,
) -> rgbd.FrameLift:
    """``lift.rgbd.lift_detections`` on one frame of the scene folder: its depth (and
    colour, for the learned refinement) read from the folder unless given.

    ``refiner(carving, anchor_boxes, labels) -> list[Box3D]`` is the learned refinement
    (``lifting="learned"``); ``priors`` the class sizes of the geometric lifting.
    """
    if depth is None:
        depth, _ = read_frame_images(scene, frame)
    if depth is None:
        raise ValueError(f"{scene.root}: frame {frame.frame_id} has no depth image")
    if color is None and config.lifting == "learned" and frame.color_path:
        color = read_color(frame_image_path(scene, frame, "color"))
    return rgbd.lift_detections(frame.camera, detections, depth, color, config.lift, config.lifting, refiner, priors)  # fmt: skip


def run_worksite(
    scene: Scene,
    detections: pd.DataFrame,
    config: WorksiteConfig | None = None,
    refiner: Callable | None = None,
    truth_2d: pd.DataFrame | None = None,
    progress: bool = False,
    priors: SizePriors | None = None,
    box_quality: BoxQuality | None = None,
) -> WorksiteResult:
    """Lift, track and update the model over the scene's valid frames in time order.

    ``truth_2d`` (``detect.oracle.truth_boxes_2d``) says which truth objects the sequence
    shows; with it and the scene's truth, the model is evaluated. ``priors``: the class
    size priors of the geometric lifting (``lift.size_priors``; None: no completion).
    ``box_quality``: a learned quality score (``lift.box_quality``) given to every lifted
    box as ``score_3d``, the score per-frame 3D AP ranks them by (``lifted_as_detections``);
    boxes scored below ``config.min_box_quality`` are refused, saying so.
    """
    config = config or WorksiteConfig()
    started = time.perf_counter()
    frames = sorted((f for f in scene.frames if f.valid and f.depth_path), key=lambda f: f.timestamp)  # fmt: skip
    if not frames:
        raise ValueError(f"{scene.root or scene.name}: no valid frame with a depth image; the worksite needs an RGB-D sequence")  # fmt: skip
    detections = detections[detections["score"] >= config.min_score]
    by_frame = {k: g for k, g in detections.groupby("frame_id", sort=False)}
    tracker = Tracker(config.tracker)
    model = BuildingModel(scene.name, config.model_update())
    lifted, tracks = [], []
    first_seen: dict[int, int] = {}  # track id -> the frame of its first detection
    fusing = config.fuse_points and config.lifting == "geometric"
    fused: dict[int, FusedPoints] = {}  # track id (or, without tracking, det_id) -> points
    bar = None
    if progress:
        bar = tqdm(total=len(frames), desc=f"{scene.name}: worksite", unit="frame", leave=False)
    for index, frame in enumerate(frames):
        dets = by_frame.get(frame.frame_id)
        if dets is None:
            dets = detections.iloc[:0]
        depth = None
        if index == 0:  # the depth units, checked once on the frame read anyway
            depth, _ = read_frame_images(scene, frame)
            if depth is not None:
                check_depth_units(scene, frame, depth)
        lift = lift_frame(scene, frame, dets, config, refiner, depth=depth, priors=priors)
        table = lift.table
        table["track_id"] = -1
        good = table["reason"] == ""
        if box_quality is not None:
            table["score_3d"] = np.nan
            if good.any():
                table.loc[good, "score_3d"] = predict_quality(box_quality, table[good])
        if "score_3d" in table.columns and good.any():  # the box quality's, or the refiner's
            low = good & (table["score_3d"] < config.min_box_quality)
            table.loc[low, "reason"] = [f"{LOW_QUALITY_REASON} {config.min_box_quality:g} ({q:.2f})" for q in table.loc[low, "score_3d"]]  # fmt: skip
            good = table["reason"] == ""
        kept = table[good]
        if config.tracking:
            step = tracker.step(frame.timestamp, Detections3D.from_table(kept))
            table.loc[kept.index, "track_id"] = step.det_track
            for track_id in step.det_track.tolist():
                first_seen.setdefault(track_id, frame.frame_id)
            if fusing:
                _fuse(fused, lift, kept.index, step.det_track, frame, config.fuse_voxel)
            state = tracker.state_table(frame.frame_id)
            tracks.append(state)
            _update_model(model, frame.frame_id, state, step, first_seen)
        else:
            if fusing:
                _fuse(fused, lift, kept.index, kept["det_id"].to_numpy(), frame, config.fuse_voxel)
            for row in kept.to_dict("records"):
                model.spawn(frame.frame_id, int(row["det_id"]), row["class"], [row["cx"], row["cy"], row["cz"]],
                            [row["sx"], row["sy"], row["sz"]], row["yaw"])  # fmt: skip
        lifted.append(table)
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    scored = box_quality is not None or (config.lifting == "learned" and getattr(refiner, "gives_quality", False))  # fmt: skip
    lifted = pd.concat(lifted, ignore_index=True) if lifted else pd.DataFrame(columns=[*LIFTED_COLUMNS, "track_id", *(["score_3d"] if scored else [])])  # fmt: skip
    tracks = pd.concat(tracks, ignore_index=True) if tracks else pd.DataFrame()
    if fusing:
        _fit_fused(model, fused, priors, config, frames[-1].frame_id)
    model_table = model.table()
    evaluation = None
    if scene.truth is not None and truth_2d is not None:
        evaluation = scene_precision_recall(
            seen_truth(scene, truth_2d, config), model_table, config.eval_iou,
            ignored_truth(scene, truth_2d, config),
        )  # fmt: skip
    seconds = time.perf_counter() - started
    summary = _summary(config, frames, lifted, tracks, model_table, model, evaluation, seconds)
    return WorksiteResult(lifted, tracks, model_table, model.event_table(), evaluation, summary)


def _fuse(fused: dict, lift: rgbd.FrameLift, rows, keys, frame, voxel: float) -> None:
    """Add each kept detection's object points to its track's (or detection's) fused set."""
    origin = frame.camera.T_world_from_cam[:3, 3]
    for row, key in zip(rows, np.asarray(keys).tolist(), strict=True):
        points = lift.points[row]
        if points is None or key < 0:
            continue
        fused.setdefault(int(key), FusedPoints()).add(points, origin, lift.z_noise[row], lift.ground, voxel)  # fmt: skip


def _fit_fused(model: BuildingModel, fused: dict, priors, config: WorksiteConfig, frame_id: int) -> None:  # fmt: skip
    """Every model object's box fitted to the fused points of the tracks that reached it,
    then objects of one class whose fitted boxes overlap by more than the merge IoU merged."""
    fit_config = replace(config.lift.points, robust_fraction=config.fuse_robust_fraction)
    by_object: dict[int, FusedPoints] = {}
    for k in model.live_objects():
        points = FusedPoints()
        for track_id in model.track_ids[k]:
            if track_id in fused:
                points.absorb(fused[track_id], config.fuse_voxel)
        prior = priors.get(model.label[k]) if priors is not None else None
        box = points.box(prior, fit_config)
        if box is not None:
            model.refit(frame_id, k, box.center, box.size, box.yaw)
            by_object[k] = points
    # The model-update rule once more on the fitted boxes: two tracks of one object whose
    # boxes overlapped too little to merge when they were spawned may overlap now.
    while config.merging:
        pair = model.best_overlap()
        if pair is None:
            break
        keep, gone = pair
        model.merge_objects(frame_id, keep, gone)
        points = by_object.setdefault(keep, FusedPoints())
        if gone in by_object:
            points.absorb(by_object.pop(gone), config.fuse_voxel)
        prior = priors.get(model.label[keep]) if priors is not None else None
        box = points.box(prior, fit_config)
        if box is not None:
            model.refit(frame_id, keep, box.center, box.size, box.yaw)


def _update_model(model: BuildingModel, frame_id: int, state: pd.DataFrame, step, first_seen) -> None:  # fmt: skip
    confirmed = set(step.confirmed.tolist())
    for row in state[state["matched"] & state["confirmed"]].to_dict("records"):
        centre, size = [row["cx"], row["cy"], row["cz"]], [row["sx"], row["sy"], row["sz"]]
        track_id = int(row["track_id"])
        if track_id in confirmed:
            first = first_seen.get(track_id, frame_id)  # the track's first detection
            model.spawn(frame_id, track_id, row["class"], centre, size, row["yaw"], int(row["hits"]), first)  # fmt: skip
        else:
            model.update(frame_id, track_id, centre, size)
    for track_id in step.dropped.tolist():
        model.drop(frame_id, track_id)


def _summary(config, frames, lifted, tracks, model_table, model, evaluation, seconds) -> dict:
    reasons = lifted.loc[lifted["reason"] != "", "reason"].str.replace(r" \(.*\)$", "", regex=True)
    out = {
        "lifting": config.lifting,
        "tracking": config.tracking,
        "merging": config.merging,
        "n_frames": len(frames),
        "n_detections": len(lifted),
        "n_lifted": int((lifted["reason"] == "").sum()),
        "refusals": reasons.value_counts().to_dict(),
        "n_tracks": int(tracks["track_id"].nunique()) if len(tracks) else 0,
        "n_objects": len(model_table),
        "events": model.event_table()["event"].value_counts().to_dict(),
        "seconds": seconds,
        "frames_per_second": len(frames) / seconds if seconds > 0 else float("nan"),
        "config": asdict(config),
    }
    if evaluation is not None and len(evaluation):
        total = evaluation[evaluation["class"] == "all"].iloc[0]
        out.update({k: float(total[k]) for k in ("precision", "recall", "f1")})
        out.update({k: int(total[k]) for k in ("tp", "fp", "fn", "ignored")})
    return out


@dataclass(frozen=True, eq=False)
class WorksiteRun:
    """What ``main`` returns: the scene read, its truth 2D boxes (None without truth), the
    detections, the result, what summary.json holds and the folder written."""

    scene: Scene
    truth_2d: pd.DataFrame | None
    detections: pd.DataFrame
    result: WorksiteResult
    summary: dict
    out_dir: Path


def main(
    config: WorksiteConfig,
    scene_dir: str | Path,
    out_dir: str | Path,
    source: DetectionSource,
    *,
    refine: str | Path | None = None,
    priors: str | Path | None = None,
    box_quality: str | Path | None = None,
    load_mesh: bool = False,
    progress: Progress | None = None,
) -> WorksiteRun:
    """The worksite workflow: read -> truth (the instance masks, moving objects included) ->
    detections -> lift (``refine``: the trained refinement, run on the source's device and
    threads; needed for ``lifting="learned"``) -> track -> model update -> evaluate ->
    write ``out_dir`` (``dataio.outputs.write_worksite``, refused before any work when it is
    not the workbench's to replace). ``priors``: a size priors file (``workbench priors``)
    for the geometric lifting; ``box_quality``: a box quality file (``workbench
    box-quality``) that scores the lifted boxes. ``load_mesh``: read the mesh too
    (recordings show it)."""
    progress = progress_or_quiet(progress)
    if config.lifting == "learned" and not refine:
        raise ValueError("--lifting learned needs a trained refinement (--refine DIR)")
    if box_quality and config.lifting != "geometric":
        raise ValueError(f"--box-quality scores the geometric lifting's boxes; the lifting is {config.lifting!r}")  # fmt: skip
    inputs = [
        Path(scene_dir),
        *source.inputs,
        *(Path(p) for p in (refine, priors, box_quality) if p),
    ]
    check_output_dir(out_dir, "worksite", inputs)
    size_priors = read_size_priors(priors) if priors else None
    quality = read_box_quality(box_quality) if box_quality else None
    if size_priors is not None:
        check_priors_units(size_priors, Path(priors))
    with progress.step(f"reading {scene_dir}"):
        scene = read_scene(scene_dir, load_mesh=load_mesh)
    truth_2d = None
    if scene.truth is not None and any(f.instance_path for f in scene.frames):
        with progress.step(f"truth boxes from {len(scene.frames)} instance masks"):
            truth_2d = measurable_truth_2d(scene, progress=progress.bars)
    detections = detections_for(scene, source, truth_2d, progress=progress)
    unknown = sorted(set(detections["class"].astype(str)) - set(quality.classes)) if quality else []
    if unknown:
        raise DataFormatError(Path(box_quality), f"no weights for the detections' classes {unknown} (the file knows {list(quality.classes)})", key="classes")  # fmt: skip
    refiner = load_refiner(refine, source.device, source.threads) if refine else None
    what = f"{config.lifting} lifting" + ("" if config.tracking else ", no tracking") + ("" if config.merging else ", no merging")  # fmt: skip
    with progress.step(f"{len(detections)} detections on {len(scene.frames)} frames ({what})"):
        result = run_worksite(scene, detections, config, refiner, truth_2d, progress=progress.bars, priors=size_priors, box_quality=quality)  # fmt: skip
    summary = {**result.summary, "scene": scene.name, "detector": source.describe(),
               "box_quality": {"file": str(box_quality), "sources": list(quality.sources)} if quality else None,
               "priors": {"file": str(priors), "sources": list(size_priors.sources)} if size_priors else None}  # fmt: skip
    write_worksite(out_dir, result_tables(result), summary, inputs)
    return WorksiteRun(scene, truth_2d, detections, result, summary, Path(out_dir))


# The object sizes (metres, the largest side) an RGB-D lifting can measure: above its depth
# resolution, within its range.
MEASURABLE_SIZE = (0.005, SENSOR_DEPTH_RANGE[1])


def check_priors_units(priors: SizePriors, path: Path) -> None:
    """Refuse a size priors file whose class sizes no RGB-D sensor could measure (a file
    written in millimetres or kilometres), naming the file, the class and the likely cause."""
    low, high = MEASURABLE_SIZE
    for name, size in priors.classes.items():
        largest = float(np.max(size.mean))
        if not low <= largest <= high:
            unit = "millimetres" if largest > high else "kilometres"
            raise DataFormatError(path, f"a {name} of {largest:g} m; the RGB-D lifting measures objects of "
                                  f"{low:g}-{high:g} m (is the file in {unit}?)", key=f"classes.{name}.mean")  # fmt: skip


def result_tables(result: WorksiteResult) -> dict:
    """The result's tables by the names of the output folder (``dataio.outputs``)."""
    return {
        "model": result.model, "tracks": result.tracks, "events": result.events,
        "lifted": result.lifted, "evaluation": result.evaluation,
    }  # fmt: skip
