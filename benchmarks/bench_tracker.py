"""Tracker speed: the workbench's batched tracker (``fuse.tracker``, stepwise) and its
compiled whole-sequence loop (``fuse.sequence``, the same tracks) against a per-object
tracker built the AB3DMOT way (one filterpy KalmanFilter per track, IoU per pair, one
Hungarian per class), all in this process on the same detections.

    python benchmarks/bench_tracker.py [--kitti DIR] [--tracks 10 100 1000 3000]

1. KITTI tracking 0001 (DIR = the KITTI tracking folder with label_02/0001.txt): the labels
   as detections with medium noise; frames/s of each tracker (AB3DMOT reports 108-980 frames/s
   on its own machine, for its own code).
2. A synthetic scene with N simultaneous tracks (objects on a grid, constant velocity,
   measurement noise): ms per frame against N, for both trackers (the per-object one only
   up to 300 tracks: it grows with N^2 IoUs).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.kitti import read_tracking_labels, upright_tracking_table
from workbench.evaluate.mot import NOISE_LEVELS, noisy_detections
from workbench.fuse import kalman
from workbench.fuse.sequence import track_sequence
from workbench.fuse.tracker import PRESETS, Detections3D, Tracker, TrackerConfig
from workbench.structs import Box3D


class PerObjectTracker:
    """The same tracking rules, written as AB3DMOT is: a filterpy filter per track, the
    exact IoU of every (track, detection) pair of a class, a dense Hungarian per class."""

    def __init__(self, config: TrackerConfig):
        from filterpy.kalman import KalmanFilter

        self.config, self.KF = config, KalmanFilter
        self.tracks: list[dict] = []
        self.next_id, self.time = 0, None

    def step(self, timestamp: float, det: Detections3D) -> None:
        from scipy.optimize import linear_sum_assignment

        from workbench.boxes import iou_3d

        c = self.config
        dt = 0.0 if self.time is None else timestamp - self.time
        self.time = timestamp
        for t in self.tracks:
            if dt > 0:
                a = c.acceleration_std.get(t["label"], c.acceleration_std["default"])
                t["kf"].F = kalman.constant_velocity_transition(dt)
                t["kf"].Q = kalman.constant_velocity_process_noise(dt, a**2)
                t["kf"].predict()
        matched_t, matched_d = set(), set()
        for name in set(det.label.tolist()) & {t["label"] for t in self.tracks}:
            ti = [k for k, t in enumerate(self.tracks) if t["label"] == name]
            di = [k for k in range(len(det)) if det.label[k] == name]
            iou = np.zeros((len(ti), len(di)))
            for a, k in enumerate(ti):
                t = self.tracks[k]
                tb = Box3D.from_upright(t["kf"].x[:3], t["size"] / t["hits"], t["yaw"])
                for b, j in enumerate(di):
                    iou[a, b] = iou_3d(
                        tb, Box3D.from_upright(det.center[j], det.size[j], det.yaw[j])
                    )
            iou[iou < c.min_iou] = 0
            rows, cols = linear_sum_assignment(iou, maximize=True)
            for r, q in zip(rows, cols, strict=True):
                if iou[r, q] > 0:
                    t, j = self.tracks[ti[r]], di[q]
                    t["kf"].update(det.center[j])
                    t["size"] = t["size"] + det.size[j]
                    t["yaw"], t["hits"], t["misses"] = det.yaw[j], t["hits"] + 1, -1
                    matched_t.add(ti[r])
                    matched_d.add(j)
        for t in self.tracks:
            t["misses"] += 1
        self.tracks = [t for t in self.tracks if t["misses"] < c.max_misses]
        for j in range(len(det)):
            if j not in matched_d:
                self.tracks.append(self._start(det, j))

    def _start(self, det, j):
        c = self.config
        kf = self.KF(dim_x=6, dim_z=3)
        m = c.measurement_std.get(det.label[j], c.measurement_std["default"])
        v = c.initial_velocity_std.get(det.label[j], c.initial_velocity_std["default"])
        kf.x = np.r_[det.center[j], 0, 0, 0]
        kf.P = np.diag([m**2] * 3 + [v**2] * 3)
        kf.H, kf.R = kalman.position_observation(), np.eye(3) * m**2
        self.next_id += 1
        return {"kf": kf, "label": det.label[j], "size": det.size[j].copy(), "yaw": det.yaw[j], "hits": 1, "misses": 0}  # fmt: skip


def run(tracker, frames: list[Detections3D], fps: float) -> float:
    started = time.perf_counter()
    for k, det in enumerate(frames):
        tracker.step(k / fps, det)
    return time.perf_counter() - started


def kitti_metrics(table: pd.DataFrame) -> None:
    """MOTA, MOTP, IDF1, ID switches (motmetrics, 3D IoU >= 0.25) per noise level."""
    import motmetrics as mm

    from workbench.evaluate.mot import iou_distance_frames
    from workbench.pipelines.tracking import track_boxes

    frames = list(range(int(table["frame_id"].max()) + 1))
    print("| detections | MOTA | MOTP (1 - IoU) | IDF1 | ID switches | false positives | misses |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for level, noise in NOISE_LEVELS.items():
        result = track_boxes(noisy_detections(table, noise, seed=0), PRESETS["kitti"], 10.0, frames)
        acc = mm.MOTAccumulator(auto_id=True)
        for _, g, h, d in iou_distance_frames(table, result.output):
            acc.update(g.tolist(), h.tolist(), d)
        m = mm.metrics.create().compute(acc, metrics=["mota", "motp", "idf1", "num_switches", "num_false_positives", "num_misses"]).iloc[0]  # fmt: skip
        print(f"| labels, {level} noise | {m.mota:.3f} | {m.motp:.3f} | {m.idf1:.3f} | {int(m.num_switches)} | {int(m.num_false_positives)} | {int(m.num_misses)} |")  # fmt: skip


def kitti(folder: Path) -> None:
    table = upright_tracking_table(read_tracking_labels(folder / "label_02" / "0001.txt"))
    kitti_metrics(table)
    det = noisy_detections(table, NOISE_LEVELS["medium"], seed=0)
    by = dict(list(det.groupby("frame_id")))
    frames = [Detections3D.from_table(by.get(f, det.iloc[:0])) for f in range(int(table["frame_id"].max()) + 1)]  # fmt: skip
    run(Tracker(PRESETS["kitti"]), frames[:5], 10.0)  # imports and first calls
    ours = min(run(Tracker(PRESETS["kitti"]), frames, 10.0) for _ in range(3))
    compiled = min(compiled_seconds(frames, PRESETS["kitti"], 10.0) for _ in range(3))
    base = min(run(PerObjectTracker(PRESETS["kitti"]), frames, 10.0) for _ in range(2))
    n = len(frames)
    print(f"KITTI 0001 ({n} frames, {len(det)} detections, medium noise): batched "
          f"{n / ours:.0f} frames/s, compiled sequence {n / compiled:.0f} frames/s, per-object "
          f"{n / base:.0f} frames/s; per-object / batched {base / ours:.2f}x, per-object / compiled {base / compiled:.1f}x")  # fmt: skip


def compiled_seconds(frames: list[Detections3D], config: TrackerConfig, fps: float) -> float:
    """Seconds of the compiled loop over the frames (``fuse.sequence``)."""
    k = np.arange(len(frames))
    return track_sequence(frames, k / fps, k, config).seconds


def synthetic(n_tracks: int, n_frames: int = 30, seed: int = 0) -> list[Detections3D]:
    """N objects on a grid 3 m apart, each at its own constant velocity, detected every frame
    with 5 cm noise; half cones, half people."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n_tracks)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n_tracks] * 3.0  # fmt: skip
    velocity = rng.uniform(-0.5, 0.5, (n_tracks, 2))
    labels = np.where(np.arange(n_tracks) % 2, "person", "safety_cone")
    size = np.where(labels[:, None] == "person", [0.5, 0.4, 1.75], [0.4, 0.4, 0.7])
    frames = []
    for k in range(n_frames):
        xy = grid + velocity * k / 30.0 + rng.normal(0, 0.05, grid.shape)
        centre = np.column_stack([xy, size[:, 2] / 2])
        frames.append(Detections3D(centre, size, np.zeros(n_tracks), labels))
    return frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kitti", type=Path, default=Path("../shared/data/kitti_tracking"))
    parser.add_argument("--tracks", type=int, nargs="+", default=[10, 100, 300, 1000, 3000])
    args = parser.parse_args()
    if (args.kitti / "label_02" / "0001.txt").is_file():
        kitti(args.kitti)
    else:
        print(f"KITTI: {args.kitti}/label_02/0001.txt not found, skipped (--kitti DIR)")
    print("| tracks | batched ms/frame | compiled ms/frame | per-object ms/frame | per-object / batched | per-object / compiled |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- |")
    run(Tracker(PRESETS["worksite"]), synthetic(10, 5), 30.0)  # imports and first calls
    compiled_seconds(synthetic(10, 5), PRESETS["worksite"], 30.0)
    for n in args.tracks:
        frames = synthetic(n)
        ours = run(Tracker(PRESETS["worksite"]), frames, 30.0) / len(frames)
        compiled = compiled_seconds(frames, PRESETS["worksite"], 30.0) / len(frames)
        base = run(PerObjectTracker(PRESETS["worksite"]), frames, 30.0) / len(frames) if n <= 300 else float("nan")  # fmt: skip
        ratios = [f"{base / t:.1f}x" if np.isfinite(base) else "-" for t in (ours, compiled)]
        print(f"| {n} | {1000 * ours:.2f} | {1000 * compiled:.3f} | {1000 * base:.2f} | {ratios[0]} | {ratios[1]} |".replace("| nan |", "| - |"))  # fmt: skip


if __name__ == "__main__":
    main()
