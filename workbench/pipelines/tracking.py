"""Tracking a sequence of 3D box detections with the worksite tracker (``fuse.tracker``),
frame by frame: the driver that the KITTI tracking check and the tracker benchmark share
with ``pipelines.worksite`` (which adds lifting and the model update around the same
tracker).

    result = track_boxes(detections, TrackerConfig(), fps=10.0)
    result.output    # per frame, the confirmed tracks that had a detection (the MOT output)
                     # (and those coasting, with TrackerConfig.coasting_frames)
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import pandas as pd

from workbench.fuse.tracker import Detections3D, Tracker, TrackerConfig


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
) -> TrackingResult:
    """Run the tracker over ``detections`` (frame_id, class, cx..sz, yaw) at ``fps`` frames
    per second, over ``frames`` (default: 0 .. the last frame with a detection), timing the
    tracker alone (the tables are built outside the timed part)."""
    if fps <= 0:
        raise ValueError(f"track_boxes: fps must be positive, got {fps}")
    tracker = Tracker(config)
    by_frame = dict(list(detections.groupby("frame_id")))
    if frames is None:
        last = int(detections["frame_id"].max()) if len(detections) else -1
        frames = list(range(last + 1))
    empty = detections.iloc[:0]
    inputs = {f: Detections3D.from_table(by_frame.get(f, empty)) for f in frames}
    states, seconds = [], 0.0
    for frame_id in frames:
        started = time.perf_counter()
        tracker.step(frame_id / fps, inputs[frame_id])
        seconds += time.perf_counter() - started
        states.append(tracker.state_table(frame_id))
    tracks = pd.concat(states, ignore_index=True) if states else pd.DataFrame()
    if len(tracks):
        coasting = tracks["misses"] <= tracker.config.coasting_frames
        reported = tracks["confirmed"] & (tracks["matched"] | coasting)
        output = tracks[reported].reset_index(drop=True)
    else:
        output = tracks
    return TrackingResult(tracks, output, seconds, len(frames))
