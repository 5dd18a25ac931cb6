"""Multi-object tracking evaluation helpers: seeded detection noise for tracker checks
(box jitter, dropouts, false positives at named levels) and the per-frame volumetric-IoU
distance matrices that CLEAR-MOT / IDF1 accumulators take (``motmetrics``, a test and
benchmark dependency, does the accumulation: MOTA, MOTP, IDF1, ID switches).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pandas as pd

from workbench.boxes import iou_3d_upright

BOX = ["cx", "cy", "cz", "sx", "sy", "sz", "yaw"]


@dataclass(frozen=True)
class DetectionNoise:
    """Centre jitter (m, per axis), relative size jitter, yaw jitter (rad), the share of
    boxes dropped, and false positives per frame (copies of true boxes moved by up to
    ``fp_offset`` metres in the ground plane)."""

    center_std: float = 0.0
    size_std: float = 0.0
    yaw_std: float = 0.0
    dropout: float = 0.0
    false_positives: float = 0.0
    fp_offset: float = 15.0


NOISE_LEVELS = {
    "none": DetectionNoise(),
    "low": DetectionNoise(0.1, 0.02, 0.01, 0.05, 0.2),
    "medium": DetectionNoise(0.25, 0.05, 0.025, 0.1, 0.5),
    "high": DetectionNoise(0.5, 0.1, 0.05, 0.2, 1.0),
}


def noisy_detections(truth: pd.DataFrame, noise: DetectionNoise, seed: int = 0) -> pd.DataFrame:
    """Per frame, the truth boxes (frame_id, class, BOX columns) with seeded noise: jittered,
    some dropped, false positives added (``truth_id`` -1). Same seed, same table."""
    rng = np.random.default_rng(seed)
    out = []
    for _, rows in truth.groupby("frame_id", sort=True):
        kept = rows[rng.random(len(rows)) >= noise.dropout].copy()
        kept["truth_id"] = kept["track_id"] if "track_id" in kept.columns else -1
        n = len(kept)
        kept[["cx", "cy", "cz"]] += rng.normal(0, noise.center_std, (n, 3)) if noise.center_std else 0.0  # fmt: skip
        kept[["sx", "sy", "sz"]] *= 1 + (rng.normal(0, noise.size_std, (n, 3)) if noise.size_std else 0.0)  # fmt: skip
        kept["yaw"] += rng.normal(0, noise.yaw_std, n) if noise.yaw_std else 0.0
        n_fp = rng.poisson(noise.false_positives) if noise.false_positives else 0
        if n_fp:
            fp = rows.iloc[rng.integers(0, len(rows), n_fp)].copy()
            fp[["cx", "cy"]] += rng.uniform(-noise.fp_offset, noise.fp_offset, (n_fp, 2))
            fp["truth_id"] = -1
            kept = pd.concat([kept, fp])
        out.append(kept)
    columns = ["frame_id", "class", *BOX, "truth_id"]
    table = pd.concat(out, ignore_index=True) if out else pd.DataFrame(columns=columns)
    table[["sx", "sy", "sz"]] = np.abs(table[["sx", "sy", "sz"]].to_numpy(float))
    return table[columns].reset_index(drop=True)


def iou_distance_frames(
    truth: pd.DataFrame,
    hypotheses: pd.DataFrame,
    iou_threshold: float = 0.25,
    truth_id: str = "track_id",
    hypothesis_id: str = "track_id",
) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Per frame (in order, every frame of either table): (frame_id, truth ids, hypothesis
    ids, distances (G, H) = 1 - IoU_vol, NaN where the classes differ or IoU < threshold),
    the input of ``motmetrics.MOTAccumulator.update``."""
    frames = sorted(set(truth["frame_id"]) | set(hypotheses["frame_id"]))
    t_by = dict(list(truth.groupby("frame_id")))
    h_by = dict(list(hypotheses.groupby("frame_id")))
    for frame_id in frames:
        g = t_by.get(frame_id, truth.iloc[:0])
        h = h_by.get(frame_id, hypotheses.iloc[:0])
        distances = np.full((len(g), len(h)), np.nan)
        if len(g) and len(h):
            gi = np.repeat(np.arange(len(g)), len(h))
            hi = np.tile(np.arange(len(h)), len(g))
            G, H = g[BOX].to_numpy(float), h[BOX].to_numpy(float)
            iou = iou_3d_upright(G[gi, :3], G[gi, 3:6], G[gi, 6], H[hi, :3], H[hi, 3:6], H[hi, 6])
            iou = iou.reshape(len(g), len(h))
            same = g["class"].to_numpy()[:, None] == h["class"].to_numpy()[None, :]
            ok = same & (iou >= iou_threshold)
            distances[ok] = 1.0 - iou[ok]
        yield int(frame_id), g[truth_id].to_numpy(), h[hypothesis_id].to_numpy(), distances
