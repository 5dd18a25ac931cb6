"""A trained torch detector (``models.centernet``) behind the Detector protocol.

Frames are read through a callable (frame -> (H, W, 3) uint8 RGB), resized by the model's
input scale, run in batches without gradients on the configured threads and device, decoded
with the score threshold and per-class NMS, and returned in frame pixels as a detections
table (DETECTION_COLUMNS). Boxes are clipped to the frame.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pandas as pd
import torch

from workbench.detection_table import DETECTION_COLUMNS
from workbench.models.centernet import CenterNet
from workbench.models.data import resize_for_network
from workbench.models.optimisation import configure_torch
from workbench.models.train import (
    TrainConfig,
    detections_table,
    predict_samples,
)
from workbench.structs import Scene


class TorchDetector:
    """Detections of a trained network for every valid frame of a scene."""

    def __init__(
        self,
        model: CenterNet,
        config: TrainConfig,
        class_names: tuple[str, ...],
        threads: int = 2,
        batch_size: int = 8,
    ):
        self.model = model.eval()
        self.config = config
        self.class_names = tuple(class_names)
        self.threads = threads
        self.batch_size = batch_size

    @classmethod
    def from_model(
        cls,
        model,
        config: TrainConfig,
        class_names: tuple[str, ...],
        device: str = "cpu",
        threads: int = 2,
        score_threshold: float | None = None,
        batch_size: int = 8,
    ) -> TorchDetector:
        """A detector around a network of ``config`` whose weights are loaded."""
        if score_threshold is not None:
            if not 0.0 <= score_threshold <= 1.0:
                raise ValueError(f"score_threshold must be in [0, 1], got {score_threshold}")
            config = replace(
                config, detector=replace(config.detector, score_threshold=score_threshold)
            )
        target = configure_torch(threads, device)
        return cls(model.to(target), config, class_names, threads, batch_size)

    def detect_images(self, images: list[np.ndarray], frame_ids) -> pd.DataFrame:
        """(H, W, 3) uint8 frames -> detections table (boxes in frame pixels, clipped)."""
        torch.set_num_threads(self.threads)
        small = [resize_for_network(image, self.config.input_scale) for image in images]
        sizes = [(image.shape[1], image.shape[0]) for image in images]
        predictions = predict_samples(self.model, small, sizes, self.batch_size)
        for p, (w, h) in zip(predictions, sizes, strict=True):
            p["boxes"] = np.column_stack(
                [
                    p["boxes"][:, 0].clip(-0.5, w - 0.5),
                    p["boxes"][:, 1].clip(-0.5, h - 0.5),
                    p["boxes"][:, 2].clip(-0.5, w - 0.5),
                    p["boxes"][:, 3].clip(-0.5, h - 0.5),
                ]
            ).reshape(-1, 4)
        return detections_table(predictions, frame_ids, self.class_names)

    def __call__(self, scene: Scene, color_image: Callable) -> pd.DataFrame:
        """Detections for every valid frame with a colour image; ``color_image(frame)``
        returns its (H, W, 3) uint8 RGB image. Frames are read one batch at a time, the next
        batch in a thread while the network runs on this one."""
        frames = [f for f in scene.frames if f.valid and f.color_path]
        unknown = set(self.class_names) - set(scene.classes) if scene.classes else set()
        if unknown:
            raise ValueError(
                f"the model's classes {sorted(unknown)} are not among scene {scene.name!r}'s "
                f"classes {list(scene.classes)}"
            )
        chunks = [
            frames[start : start + self.batch_size]
            for start in range(0, len(frames), self.batch_size)
        ]
        tables = []
        # The next batch is read (PNG decoding releases the GIL) while this one runs.
        with ThreadPoolExecutor(max_workers=1) as reader:
            pending = (
                reader.submit(lambda c: [color_image(f) for f in c], chunks[0]) if chunks else None
            )
            for k, chunk in enumerate(chunks):
                images = pending.result()
                if k + 1 < len(chunks):
                    pending = reader.submit(lambda c: [color_image(f) for f in c], chunks[k + 1])
                tables.append(self.detect_images(images, [f.frame_id for f in chunk]))
        if not tables:
            return pd.DataFrame(columns=list(DETECTION_COLUMNS))
        out = pd.concat(tables, ignore_index=True)
        out["det_id"] = np.arange(len(out), dtype=np.int64)
        return out[list(DETECTION_COLUMNS)]
