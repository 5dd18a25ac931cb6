"""A noisy-oracle detector: truth 2D boxes (tight boxes of each object's pixels in the
frame's instance mask) turned into realistic detections, every rate configurable and
seeded: box jitter (sigma as a fraction of the box size), misses, false positives (Poisson
per frame), class confusion, and scores that correlate with box quality (score = sigmoid of
the jittered box's IoU with the truth, plus noise).

Presets: ``perfect`` (truth boxes unchanged, score 1), ``default`` and ``hard``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from workbench.boxes import iou_2d
from workbench.image_boxes import mask_boxes
from workbench.structs import Scene


@dataclass(frozen=True)
class OracleConfig:
    """The noisy oracle's error model: box jitter (fraction of the box size), miss rate, false
    positives per frame, class confusion, score noise, seed."""

    jitter: float = 0.05
    miss_rate: float = 0.1
    false_positives_per_frame: float = 0.3
    class_confusion: float = 0.05
    score_noise: float = 0.1
    seed: int = 0


PRESETS = {
    "perfect": OracleConfig(
        jitter=0.0,
        miss_rate=0.0,
        false_positives_per_frame=0.0,
        class_confusion=0.0,
        score_noise=0.0,
    ),
    "default": OracleConfig(),
    "hard": OracleConfig(
        jitter=0.12,
        miss_rate=0.25,
        false_positives_per_frame=1.0,
        class_confusion=0.15,
        score_noise=0.2,
    ),
}


def truth_boxes_2d(scene: Scene, instance_images, min_pixels: int = 50) -> pd.DataFrame:
    """Per frame and object: the tight box of its pixels in the instance mask.

    Args:
        instance_images: frame -> (H, W) instance ids (-1 none) or None (frame skipped);
            ``pipelines.backprojection.truth_boxes`` reads them from the scene folder.
        min_pixels: objects with fewer pixels in a frame get no box there.
    Returns:
        frame_id, object_id, class, x1, y1, x2, y2 (pixels, the outer edges of the object's
        pixels), n_pixels.
    """
    id_to_class = {}
    if scene.truth is not None:
        id_to_class = dict(zip(scene.truth["object_id"], scene.truth["class"], strict=True))
    rows = []
    for frame in scene.frames:
        mask = instance_images(frame)
        if mask is None:
            continue
        ids, counts = np.unique(mask[mask >= 0], return_counts=True)
        keep = [
            int(i) for i, n in zip(ids, counts, strict=True) if n >= min_pixels and int(i) in id_to_class
        ]  # fmt: skip
        boxes, n_pixels = mask_boxes(mask, keep)
        rows += [
            (frame.frame_id, object_id, id_to_class[object_id], *box.tolist(), int(n))
            for object_id, box, n in zip(keep, boxes, n_pixels, strict=True)
        ]
    return pd.DataFrame(
        rows, columns=["frame_id", "object_id", "class", "x1", "y1", "x2", "y2", "n_pixels"]
    )


class NoisyOracle:
    """Detector from truth boxes; call it on a scene (with instance masks and truth)."""

    def __init__(self, config: OracleConfig | str = "default", classes=None):
        self.config = PRESETS[config] if isinstance(config, str) else config
        self.classes = classes

    def __call__(self, scene: Scene, truth: pd.DataFrame) -> pd.DataFrame:
        c = self.config
        rng = np.random.default_rng(c.seed)
        if truth is None:
            raise ValueError("NoisyOracle: pass the truth 2D boxes (detect.oracle.truth_boxes_2d)")
        classes = list(self.classes or scene.classes)
        rows = []
        sizes = {
            f.frame_id: (f.camera.intrinsics.width, f.camera.intrinsics.height)
            for f in scene.frames
        }
        for row in truth.to_dict("records"):
            if rng.random() < c.miss_rate:
                continue
            box = np.array([row["x1"], row["y1"], row["x2"], row["y2"]])
            w, h = box[2] - box[0], box[3] - box[1]
            noisy = box + rng.normal(0, c.jitter, 4) * [w, h, w, h] if c.jitter else box
            W, H = sizes[row["frame_id"]]
            noisy = np.clip(noisy, -0.5, [W - 0.5, H - 0.5, W - 0.5, H - 0.5])
            if noisy[2] - noisy[0] < 2 or noisy[3] - noisy[1] < 2:
                continue
            label = row["class"]
            if c.class_confusion and rng.random() < c.class_confusion:
                label = classes[int(rng.integers(len(classes)))]
            quality = iou_2d(noisy, box)[0, 0]
            score = (
                1.0
                if not (c.jitter or c.score_noise)
                else 1 / (1 + math.exp(-(8 * (quality - 0.6) + rng.normal(0, c.score_noise * 8))))
            )
            rows.append((row["frame_id"], label, float(score), *noisy, row["object_id"]))
        for frame in scene.frames:
            W, H = sizes[frame.frame_id]
            for _ in range(rng.poisson(c.false_positives_per_frame)):
                w, h = rng.uniform(0.05, 0.3) * W, rng.uniform(0.05, 0.3) * H
                x, y = rng.uniform(0, W - w), rng.uniform(0, H - h)
                rows.append(
                    (
                        frame.frame_id,
                        classes[int(rng.integers(len(classes)))],
                        float(rng.uniform(0.05, 0.6)),
                        x,
                        y,
                        x + w,
                        y + h,
                        -1,
                    )
                )
        out = pd.DataFrame(
            rows, columns=["frame_id", "class", "score", "x1", "y1", "x2", "y2", "truth_object_id"]
        )
        out = out.sort_values(
            ["frame_id", "score"], ascending=[True, False], kind="stable", ignore_index=True
        )
        out.insert(0, "det_id", np.arange(len(out)))
        return out
