"""Tracking a sequence of 3D box detections with the worksite tracker (``fuse.tracker``):
the driver that the KITTI tracking check and the tracker benchmarks share with
``pipelines.worksite`` (which adds lifting and the model update around the same tracker,
stepwise). The whole sequence runs in one compiled call (``fuse.sequence``) where the
association is compiled (IoU, GIoU), else frame by frame (``Tracker.step``); both give the
same tracks.

    result = track_boxes(detections, TrackerConfig(), fps=10.0)
    result.output    # per frame, the confirmed tracks that had a detection (the MOT output)
                     # (and those coasting, with TrackerConfig.coasting_frames)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from workbench.camera import boxes_in_view
from workbench.fuse.giou import upright_corners
from workbench.fuse.sequence import COMPILED_ASSOCIATIONS, track_table
from workbench.fuse.tracker import Detections3D, Tracker, TrackerConfig
from workbench.structs import Camera
from workbench.transforms import transform_points

ENGINES = ("auto", "compiled", "stepwise")


@dataclass(frozen=True)
class TrackingResult:
    """Every live track after each frame (``tracks``), the tracker's output (confirmed tracks
    matched in that frame, and with ``TrackerConfig.coasting_frames`` also those that missed
    it, at their predicted boxes), and the seconds spent in the tracker."""

    tracks: pd.DataFrame
    output: pd.DataFrame
    seconds: float
    n_frames: int

    @property
    def frames_per_second(self) -> float:
        return self.n_frames / self.seconds if self.seconds > 0 else float("nan")


def track_boxes(
    detections: pd.DataFrame,
    config: TrackerConfig | None = None,
    fps: float = 10.0,
    frames: list[int] | None = None,
    fill_gaps: int = 0,
    engine: str = "auto",
    coasting_view: Callable[[pd.DataFrame], np.ndarray] | None = None,
) -> TrackingResult:
    """Run the tracker over ``detections`` (frame_id, class, cx..sz, yaw) at ``fps`` frames
    per second, over ``frames`` (default: 0 .. the last frame with a detection), timing the
    tracker alone (the tables are built outside the timed part).

    ``fill_gaps``: also report a confirmed track's predicted boxes in runs of up to this
    many missed frames after which the same track is matched again: the output of a tracker
    that reports with that many frames of latency (fixed-lag), unlike ``coasting_frames``,
    which reports at once and so also past a track's end.

    ``engine``: "compiled" (the whole sequence in one call, ``fuse.sequence``), "stepwise"
    (``Tracker.step`` per frame) or "auto" (compiled where the association is).

    ``coasting_view``: with ``TrackerConfig.coasting_frames``, a coasting track is reported
    only where this predicate of its rows (the columns of ``tracks``) is True, e.g.
    ``camera_view(camera)``: a track that left the sensor's view will not be matched again,
    while one missed inside it is likely a dropout."""
    if engine not in ENGINES:
        raise ValueError(f"track_boxes: engine must be one of {ENGINES}, got {engine!r}")
    if fill_gaps < 0:
        raise ValueError(f"track_boxes: fill_gaps must be >= 0, got {fill_gaps}")
    if fps <= 0:
        raise ValueError(f"track_boxes: fps must be positive, got {fps}")
    config = config or TrackerConfig()
    if frames is None:
        last = int(detections["frame_id"].max()) if len(detections) else -1
        frames = list(range(last + 1))
    if engine == "compiled" or (engine == "auto" and config.association in COMPILED_ASSOCIATIONS):
        sequence = track_table(detections, frames, fps, config)
        tracks, seconds = sequence.tracks, sequence.seconds
    else:
        by_frame = dict(list(detections.groupby("frame_id")))
        empty = detections.iloc[:0]
        tracker = Tracker(config)
        states, seconds = [], 0.0
        for frame_id in frames:
            inputs = Detections3D.from_table(by_frame.get(frame_id, empty))
            started = time.perf_counter()
            tracker.step(frame_id / fps, inputs)
            seconds += time.perf_counter() - started
            states.append(tracker.state_table(frame_id))
        tracks = pd.concat(states, ignore_index=True) if states else pd.DataFrame()
    if len(tracks):
        coasting = (tracks["misses"] <= config.coasting_frames) & ~tracks["matched"]
        if coasting_view is not None and coasting.any():
            visible = np.asarray(coasting_view(tracks[coasting]), bool)
            coasting[coasting.to_numpy()] = visible
        reported = tracks["confirmed"] & (tracks["matched"] | coasting | _filled_gaps(tracks, fill_gaps))  # fmt: skip
        output = tracks[reported].reset_index(drop=True)
    else:
        output = tracks
    return TrackingResult(tracks, output, seconds, len(frames))


def camera_view(camera: Camera, world_from_tracks: np.ndarray | None = None) -> Callable[[pd.DataFrame], np.ndarray]:  # fmt: skip
    """A ``coasting_view`` predicate: the rows' upright boxes (cx..sz, yaw) may be seen by
    ``camera`` (``camera.boxes_in_view``); ``world_from_tracks`` (4, 4) maps the tracks'
    frame to the camera's world (default: the same frame), e.g.
    ``dataio.kitti.RECT_FROM_UPRIGHT`` for KITTI's upright tables."""
    T = np.eye(4) if world_from_tracks is None else np.asarray(world_from_tracks, np.float64)

    def visible(rows: pd.DataFrame) -> np.ndarray:
        corners = upright_corners(rows[["cx", "cy", "cz"]].to_numpy(float), rows[["sx", "sy", "sz"]].to_numpy(float), rows["yaw"].to_numpy(float))  # fmt: skip
        world = transform_points(T, corners.reshape(-1, 3)).reshape(-1, 8, 3)
        return boxes_in_view(camera, world)

    return visible


def _filled_gaps(tracks: pd.DataFrame, longest: int) -> pd.Series:
    """Per row of ``tracks`` (every live track after each frame, in frame order): whether it
    lies in a run of at most ``longest`` unmatched frames of its track that a match of the
    same track closes."""
    if longest == 0:
        return pd.Series(False, index=tracks.index)
    by_track = tracks.groupby("track_id", sort=False)["matched"]
    matched_before = by_track.cumsum()  # runs of unmatched rows share this count
    matched_in_all = by_track.transform("sum")
    unmatched = ~tracks["matched"]
    run_length = unmatched.groupby([tracks["track_id"], matched_before]).transform("sum")
    closed = matched_in_all > matched_before
    return unmatched & closed & (matched_before > 0) & (run_length <= longest)
