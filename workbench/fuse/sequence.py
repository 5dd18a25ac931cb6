"""A whole sequence through the worksite tracker in one compiled call: the rules of
``fuse.tracker.Tracker.step`` (per-class Hungarian on IoU_vol or GIoU, the young tracks'
speed gate and two-point start, the constant-velocity Kalman filter, confirmation and
dropping), frame after frame, each frame seeing only the frames before it, so its output is
the stepwise tracker's (zero latency), computed without a Python call per frame.

    result = track_sequence(frames, timestamps, frame_ids, PRESETS["kitti"])
    result = track_table(table, frame_ids, fps=10.0, config=PRESETS["kitti"])  # a box table
    result.tracks     # every live track after each frame (``Tracker.state_table``'s columns)
    result.det_track  # per frame, the track id each detection went to

Why a second implementation: with few objects a frame (a pedestrian class, a quiet worksite)
the stepwise tracker's cost is its fixed cost per frame, a few dozen numpy calls of a few
microseconds each; the compiled loop does the same work in a few microseconds a frame. The
stepwise ``Tracker`` stays the online interface (the worksite pipeline interleaves it with
lifting) and the reference the tests compare this with. The "mahalanobis" association is
not compiled (``Tracker`` runs it).

The loop is numba (``fuse._sequence_kernel``; importing this module imports numba), compiled
on first use and cached on disk; no library runs a batch tracker's whole sequence compiled.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from workbench.fuse import _sequence_kernel as kernel
from workbench.fuse.tracker import Detections3D, TrackerConfig

COMPILED_ASSOCIATIONS = ("iou", "giou")


@dataclass(frozen=True)
class SequenceTracks:
    """Every live track after each frame (``tracks``, the columns of
    ``Tracker.state_table``), per frame the track id of each detection (``det_track``), and
    the seconds of the compiled loop alone."""

    tracks: pd.DataFrame
    det_track: list[np.ndarray]
    seconds: float


def track_sequence(
    frames: Sequence[Detections3D],
    timestamps: Sequence[float],
    frame_ids: Sequence[int],
    config: TrackerConfig | None = None,
) -> SequenceTracks:
    """Track F frames of detections at ``timestamps`` (F,) (seconds, non-decreasing);
    ``frame_ids`` (F,) label the rows of the returned tracks. Equal to ``Tracker.step``
    over the same frames, up to floating-point rounding."""
    if len(frames) != len(timestamps) or len(frames) != len(frame_ids):
        raise ValueError(f"track_sequence: {len(frames)} frames, {len(timestamps)} timestamps and {len(frame_ids)} frame ids differ")  # fmt: skip
    counts = np.array([len(f) for f in frames], np.int64)

    def stacked(name: str, width: int) -> np.ndarray:
        parts = [getattr(f, name).reshape(len(f), width) for f in frames]
        return np.ascontiguousarray(np.concatenate(parts) if parts else np.zeros((0, width)))

    labels = np.concatenate([f.label.astype(str) for f in frames]) if len(frames) else np.zeros(0, str)  # fmt: skip
    return _run(counts, stacked("center", 3), stacked("size", 3), stacked("yaw", 1)[:, 0], labels, timestamps, frame_ids, config)  # fmt: skip


def track_table(
    detections: pd.DataFrame,
    frame_ids: Sequence[int],
    fps: float,
    config: TrackerConfig | None = None,
) -> SequenceTracks:
    """``track_sequence`` of a box table (frame_id, class, cx, cy, cz, sx, sy, sz, yaw) over
    ``frame_ids`` (increasing) at ``fps``, the table read as whole columns (no table per
    frame); rows of other frames are left out. ``det_track`` lists each frame's rows in
    the table's order."""
    frame_ids = np.asarray(frame_ids, np.int64).reshape(-1)
    if np.any(np.diff(frame_ids) <= 0):
        raise ValueError("track_table: frame_ids must be increasing")
    missing = [c for c in ("frame_id", "class", "cx", "cy", "cz", "sx", "sy", "sz", "yaw") if c not in detections.columns]  # fmt: skip
    if missing:
        raise ValueError(f"track_table: the detections lack the columns {missing}")
    frame = detections["frame_id"].to_numpy(np.int64)
    position = np.searchsorted(frame_ids, frame)
    kept = position < len(frame_ids)
    kept[kept] = frame_ids[position[kept]] == frame[kept]
    order = np.flatnonzero(kept)[np.argsort(position[kept], kind="stable")]
    columns = {}
    for name in ("cx", "cy", "cz", "sx", "sy", "sz", "yaw"):
        columns[name] = detections[name].to_numpy(np.float64)[order]
        if not np.all(np.isfinite(columns[name])):
            raise ValueError(f"track_table: detections column {name!r} is not finite")
    counts = np.bincount(position[order], minlength=len(frame_ids)).astype(np.int64)
    center = np.column_stack([columns["cx"], columns["cy"], columns["cz"]])
    size = np.column_stack([columns["sx"], columns["sy"], columns["sz"]])
    labels = detections["class"].to_numpy(object)[order].astype(str)
    return _run(counts, center, size, columns["yaw"], labels, frame_ids / float(fps), frame_ids, config)  # fmt: skip


def _run(counts, center, size, yaw, labels, timestamps, frame_ids, config) -> SequenceTracks:
    """The compiled loop over detections given as (N, ...) arrays in frame order, ``counts``
    (F,) of them per frame; the tracks as a table."""
    config = config or TrackerConfig()
    if config.association not in COMPILED_ASSOCIATIONS:
        raise ValueError(f"track_sequence: association {config.association!r} is not compiled (use fuse.tracker.Tracker); compiled: {COMPILED_ASSOCIATIONS}")  # fmt: skip
    timestamps = np.asarray(timestamps, np.float64).reshape(-1)
    frame_ids = np.asarray(frame_ids, np.int64).reshape(-1)
    if not np.all(np.isfinite(timestamps)):
        raise ValueError("track_sequence: timestamps are not finite")
    backwards = np.flatnonzero(np.diff(timestamps) < 0)
    if len(backwards):
        k = backwards[0]
        raise ValueError(f"Tracker: time went backwards ({timestamps[k]} -> {timestamps[k + 1]})")
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    names, codes = np.unique(labels, return_inverse=True)
    young = config.young_max_speed
    per_class = {
        "accel_std": config.noise("acceleration_std", names),
        "meas_std": config.noise("measurement_std", names),
        "init_vel_std": config.noise("initial_velocity_std", names),
        "min_giou": np.array(
            [config.min_giou.get(str(n), config.min_giou["default"]) for n in names], float
        ),  # fmt: skip
        "young_speed": np.array([young.get(str(n), young["default"]) for n in names], float)
        if young
        else np.zeros(len(names)),  # fmt: skip
    }
    # A track lives until max_misses frames pass without a detection, so the live tracks
    # after frame f are at most the detections of the max_misses frames up to f.
    window = np.convolve(counts, np.ones(config.max_misses, np.int64))[: len(counts)] if len(counts) else counts  # fmt: skip
    association = kernel.ASSOCIATION_IOU if config.association == "iou" else kernel.ASSOCIATION_GIOU
    arrays = [np.ascontiguousarray(a, np.float64) for a in (center, size, yaw)]
    started = time.perf_counter()
    out = kernel.track_sequence_kernel(
        timestamps, offsets, *arrays, codes.astype(np.int64), len(names), *per_class.values(), bool(young),
        association, float(config.min_iou), int(config.min_hits), int(config.max_misses),
        int(window.max(initial=0)), int(window.sum()),
    )  # fmt: skip
    seconds = time.perf_counter() - started
    frame_index, track_id, code, x, mean_size, track_yaw, hits, misses, matched, det_track = out
    tracks = pd.DataFrame(
        {
            "frame_id": frame_ids[frame_index],
            "track_id": track_id,
            "class": names[code].astype(str) if len(names) else np.zeros(0, str),
            "cx": x[:, 0], "cy": x[:, 1], "cz": x[:, 2],
            "sx": mean_size[:, 0], "sy": mean_size[:, 1], "sz": mean_size[:, 2],
            "yaw": track_yaw,
            "vx": x[:, 3], "vy": x[:, 4], "vz": x[:, 5],
            "hits": hits, "misses": misses,
            "matched": matched, "confirmed": hits >= config.min_hits,
        }
    )  # fmt: skip
    return SequenceTracks(tracks, np.split(det_track, offsets[1:-1]), seconds)


def compile_kernel() -> None:
    """Compile the loop into numba's on-disk cache (``make setup`` runs it: a first
    compilation takes about half a minute on 2 cores, a cached load a fraction of a second)."""
    one = Detections3D(np.zeros((1, 3)), np.ones((1, 3)), np.zeros(1), np.array(["object"], object))
    track_sequence([one, one], [0.0, 0.1], [0, 1], TrackerConfig())
