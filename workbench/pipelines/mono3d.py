"""The ship thesis end to end on a scene with a level camera (and a lidar): 2D detections ->
MultiBin (local yaw, dimensions) -> global yaw (Eq. 3.13) -> translation by the
correspondence constraint (``lift.monocular``) -> world boxes; with the lidar, each
detection's cluster (``lift.lidar_cluster``) chooses among the candidate translations
and measures the yaw; the tracker's association (``fuse.tracker``, on the best box of each
detection) gives the track ids that the thesis' fusion filter (``fuse.camera_lidar``) runs
over.

The fusion runs in the world's ground plane: its (x, z) are the world's (x, y) (the thesis
fuses in the camera frame of a car; here the own vessel moves and turns, and it is the
targets, not their motion relative to the camera, that keep a constant velocity).

    boxes, states = run_mono3d(scene, detections, load_multibin(dir), Mono3DConfig(use_lidar=True))
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.atomic import check_output_dir
from workbench.dataio.errors import DataFormatError
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color
from workbench.dataio.lidar import read_scan, read_scan_index
from workbench.dataio.outputs import write_mono3d
from workbench.dataio.scene_folder import read_scene
from workbench.dataio.truth import with_moving_objects
from workbench.fuse.camera_lidar import FusionConfig, FusionFilter, SensorNoise
from workbench.fuse.tracker import PRESETS as TRACKER_PRESETS
from workbench.fuse.tracker import Detections3D, Tracker, TrackerConfig
from workbench.lift import lidar_cluster, mono_frame
from workbench.lift import monocular as mono
from workbench.lift.mono_frame import BOX
from workbench.pipelines.mono3d_eval import evaluation_table, match_truth
from workbench.pipelines.multibin import load_multibin
from workbench.pipelines.progress import Progress, frames_progress, progress_or_quiet
from workbench.pipelines.scene_inputs import truth_boxes
from workbench.pipelines.sources import DetectionSource, detections_for
from workbench.structs import Scene


def harbour_fusion_config(dt: float = 0.1) -> FusionConfig:
    """The thesis' filter for ships in the world frame: R from the camera's and the lidar's
    errors at harbour ranges (camera: ~10 deg, ~5 m; lidar: ~5 deg footprint yaw, ~1 m
    centre), the thesis' P; accelerations of slow ships; yaws modulo pi (MultiBin's yaw can
    flip bow for stern, the lidar's footprint cannot tell them apart)."""
    camera = (math.radians(10.0) ** 2, 25.0, 25.0)
    lidar = (math.radians(5.0) ** 2, 1.0, 1.0)
    return FusionConfig(
        dt=dt, acceleration_std=(0.05, 0.3, 0.3), yaw_period=math.pi,
        noise={"default": SensorNoise(camera, lidar), "buoy": SensorNoise((1.0, 4.0, 4.0), (1.0, 0.25, 0.25))},
    )  # fmt: skip


@dataclass(frozen=True)
class Mono3DConfig:
    """The translation solver, the lidar clustering (used with ``use_lidar``), the fusion
    filter, the tracker that associates detections over frames, and the least detection
    score lifted."""

    monocular: mono.MonocularConfig = field(default_factory=mono.MonocularConfig)
    lidar: lidar_cluster.LidarClusterConfig = field(default_factory=lidar_cluster.LidarClusterConfig)  # fmt: skip
    use_lidar: bool = False
    fusion: FusionConfig = field(default_factory=harbour_fusion_config)
    tracking: TrackerConfig = field(default_factory=lambda: TRACKER_PRESETS["harbour"])
    min_score: float = 0.3


def lift_frame(
    frame, image: np.ndarray, detections: pd.DataFrame, estimator: Callable, config: Mono3DConfig,
    points_world: np.ndarray | None = None,
) -> pd.DataFrame:  # fmt: skip
    """``lift.mono_frame.lift_frame`` with this workflow's config."""
    return mono_frame.lift_frame(
        frame, image, detections, estimator, config.monocular, config.lidar, config.min_score,
        points_world,
    )  # fmt: skip


@dataclass(frozen=True)
class Mono3DResult:
    """Per detection (``lift_frame``'s rows plus track_id and the fused yaw and ground
    position fused_yaw, fused_x, fused_y); the fusion filter's states per frame."""

    boxes: pd.DataFrame
    states: pd.DataFrame


def _measurements(rows: pd.DataFrame, track_ids: np.ndarray, use_lidar: bool) -> pd.DataFrame:
    ok = rows["reason"] == ""
    m = pd.DataFrame({
        "track_id": track_ids, "class": rows["class"].to_numpy(object),
        "camera_yaw": np.where(ok, rows["yaw"], np.nan), "camera_x": rows["cx"], "camera_z": rows["cy"],
    })  # fmt: skip
    if use_lidar:
        m["lidar_yaw"], m["lidar_x"], m["lidar_z"] = rows["lidar_yaw"], rows["lidar_cx"], rows["lidar_cy"]  # fmt: skip
    else:
        m["lidar_yaw"] = m["lidar_x"] = m["lidar_z"] = np.nan
    return m[track_ids >= 0]


def run_mono3d(
    scene: Scene,
    detections: pd.DataFrame,
    estimator: Callable,
    config: Mono3DConfig | None = None,
    progress: bool = False,
) -> Mono3DResult:
    """Every valid frame with a colour image: lift its detections, associate them with the
    tracker and fuse them (camera only, or camera + lidar with ``use_lidar``); the fusion's
    dt is the frames' median interval."""
    config = config or Mono3DConfig()
    scans = read_scan_index(scene.root) if config.use_lidar and scene.root is not None else None
    if config.use_lidar and scans is None:
        raise ValueError(f"{scene.root}: no lidar/index.parquet; run without the lidar")
    scan_rows = {int(r["frame_id"]): r for _, r in scans.iterrows()} if scans is not None else {}
    frames = [f for f in scene.frames if f.valid and f.color_path]
    by_frame = dict(list(detections.groupby("frame_id")))
    empty = detections.iloc[:0]
    stamps = np.array([f.timestamp for f in frames], dtype=np.float64)
    steps = np.diff(stamps)
    fusion_config = config.fusion
    if len(steps) and np.all(steps > 0):  # the filter's dt is the scene's frame interval
        fusion_config = replace(config.fusion, dt=float(np.median(steps)))
    tracker, fusion = Tracker(config.tracking), FusionFilter(fusion_config)
    read = frames_progress(lambda f: read_color(frame_image_path(scene, f, "color")), len(frames), "mono3d", progress)  # fmt: skip
    lifted, states = [], []
    for frame in frames:
        points = None
        if config.use_lidar:
            row = scan_rows.get(int(frame.frame_id))
            points = read_scan(scene.root, row).points_world() if row is not None else np.zeros((0, 3))  # fmt: skip
        rows = lift_frame(frame, read(frame), by_frame.get(frame.frame_id, empty), estimator, config, points)  # fmt: skip
        best = rows[BOX].copy()
        if config.use_lidar:
            has = rows["lidar_cx"].notna().to_numpy()
            best.loc[has, ["cx", "cy", "cz"]] = rows.loc[has, ["lidar_cx", "lidar_cy", "lidar_cz"]].to_numpy()  # fmt: skip
        usable = best.notna().all(axis=1).to_numpy()
        track_ids = np.full(len(rows), -1, np.int64)
        table = best[usable].assign(**{"class": rows.loc[usable, "class"].to_numpy(object)})
        step = tracker.step(frame.timestamp, Detections3D.from_table(table.reset_index(drop=True)))
        track_ids[np.flatnonzero(usable)] = step.det_track
        state = fusion.step(_measurements(rows, track_ids, config.use_lidar))
        state.insert(0, "frame_id", int(frame.frame_id))
        states.append(state)
        fused = state.set_index("track_id")
        rows["track_id"] = track_ids
        for name, column in (("fused_yaw", "yaw"), ("fused_x", "x"), ("fused_y", "z")):
            rows[name] = [fused[column].get(t, np.nan) if t >= 0 else np.nan for t in track_ids]
        lifted.append(rows)
    boxes = pd.concat(lifted, ignore_index=True) if lifted else pd.DataFrame()
    states = pd.concat(states, ignore_index=True) if states else pd.DataFrame()
    if len(states):
        states = states.rename(columns={"z": "y", "v": "v_y", "u": "v_x"})
    return Mono3DResult(boxes, states)


@dataclass(frozen=True, eq=False)
class Mono3DRun:
    """What ``main`` returns: the scene read, the detections, the result (its boxes matched
    to the truth when the scene has it), the evaluation table (None without truth), the
    summary and the folder written."""

    scene: Scene
    detections: pd.DataFrame
    result: Mono3DResult
    evaluation: pd.DataFrame | None
    summary: dict
    out_dir: Path


def main(
    config: Mono3DConfig,
    scene_dir: str | Path,
    out_dir: str | Path,
    source: DetectionSource,
    *,
    multibin: str | Path,
    progress: Progress | None = None,
) -> Mono3DRun:
    """The ship thesis' workflow: read -> detections (the oracle's from the truth with
    moving objects, or a detector's) -> MultiBin (``multibin``: the trained model, on the
    source's device and threads) -> translation -> tracking and fusion (with the lidar when
    ``config.use_lidar``) -> matched to the truth and evaluated -> write ``out_dir``
    (``dataio.outputs.write_mono3d``; refused before any work when it is not the workbench's
    to replace)."""
    progress = progress_or_quiet(progress)
    inputs = [Path(scene_dir), Path(multibin), *source.inputs]
    check_output_dir(out_dir, "mono3d", inputs)
    with progress.step(f"reading {scene_dir}"):
        scene = read_scene(scene_dir, load_mesh=False)
    has_truth = scene.truth is not None and any(f.instance_path for f in scene.frames)
    truth_2d = truth_boxes(with_moving_objects(scene)) if source.oracle and has_truth else None
    detections = detections_for(scene, source, truth_2d, progress=progress)
    estimator = load_multibin(multibin, source.device, source.threads)
    known, detected = set(estimator.model.config.classes), set(detections["class"].astype(str))
    if detected and not detected & known:
        raise DataFormatError(Path(multibin) / "manifest.json", f"a MultiBin of the classes {sorted(known)}; "
                              f"the detections are of {sorted(detected)}, none of which it can lift", key="classes")  # fmt: skip
    what = "camera + lidar" if config.use_lidar else "camera only"
    with progress.step(f"{len(detections)} detections on {len(scene.frames)} frames ({what})"):
        result = run_mono3d(scene, detections, estimator, config, progress=progress.bars)
    evaluation, matched = None, None
    if has_truth:
        with progress.step("matching to the truth"):
            matched = match_truth(scene, result.boxes)
            evaluation = evaluation_table(matched)
    summary = summarize(scene, result.boxes, evaluation, config, source.describe(), multibin)
    result = Mono3DResult(matched if matched is not None else result.boxes, result.states)
    tables = {"boxes": result.boxes, "states": result.states, "evaluation": evaluation}
    write_mono3d(out_dir, tables, summary, inputs)
    return Mono3DRun(scene, detections, result, evaluation, summary, Path(out_dir))


def summarize(scene: Scene, boxes: pd.DataFrame, evaluation, config: Mono3DConfig, detector: str, multibin) -> dict:  # fmt: skip
    """summary.json of a run: the inputs, counts of lifted and refused detections (with the
    reasons), tracks, lidar measurements and the evaluation's rows."""
    lifted = boxes["reason"] == "" if len(boxes) else None
    summary = {
        "scene": scene.name, "detector": detector, "multibin": str(multibin),
        "lidar": config.use_lidar, "configurations": config.monocular.configurations,
        "n_detections": int(len(boxes)),
        "n_lifted": int(lifted.sum()) if len(boxes) else 0,
        "refusals": boxes.loc[~lifted, "reason"].value_counts().to_dict() if len(boxes) else {},
        "n_tracks": int(boxes.loc[boxes["track_id"] >= 0, "track_id"].nunique()) if len(boxes) else 0,
    }  # fmt: skip
    if config.use_lidar and len(boxes):
        summary["n_lidar_measured"] = int(boxes["lidar_cx"].notna().sum())
    if evaluation is not None:
        summary["evaluation"] = evaluation.to_dict(orient="records")
    return summary
