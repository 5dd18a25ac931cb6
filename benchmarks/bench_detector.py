"""The trained detector's speed on 2 CPU cores, each number next to its floor in the same run:

- inference frames/s at 640x480 (the network at its input scale), batch of 8;
- the whole ``detect`` stage (PNG reading, resizing, forward pass, peak decoding, NMS per
  class, the detections table) against a bare forward pass of the same network on the same
  batch (target: within 1.2x);
- training images/s (augmentation, targets, forward, backward, AdamW step).

    python benchmarks/bench_detector.py [--model DIR] [--threads 2]

Without --model the network has its initial weights: decoding then sees almost no peaks
above the score threshold, so pass a trained model (``make models``) for the real ratio.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

import data_recipes
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color
from workbench.dataio.scene_folder import read_scene
from workbench.detect.torch_detector import TorchDetector
from workbench.models.augment import augment_batch
from workbench.models.centernet import detection_loss
from workbench.models.data import padded_size, resize_for_network, to_batch
from workbench.models.optimisation import make_optimizer
from workbench.models.train import (
    TrainConfig,
    _targets,
    build_model,
)
from workbench.pipelines.detection import detect_scene, load_detector, load_samples


def best(fn, repeats: int = 5) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main(model_dir: Path | None, threads: int) -> None:
    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        scene_dir = data_recipes.run(
            "reef_survey", Path(tmp) / "reef", preset="default", max_frames=16, progress=False
        )
        scene = read_scene(scene_dir)
        if model_dir is not None:
            detector = load_detector(model_dir, threads=threads)
        else:
            config = TrainConfig()
            detector = TorchDetector(
                build_model(config, len(scene.classes)), config, scene.classes, threads
            )
        frames = [f for f in scene.frames if f.valid][:16]  # two batches of 8
        images = [read_color(frame_image_path(scene, f, "color")) for f in frames]
        scale = detector.config.input_scale
        batches = [
            to_batch([resize_for_network(i, scale) for i in images[k : k + 8]]) for k in (0, 8)
        ]
        batch = batches[0]
        subset = replace(scene, frames=tuple(frames))

        def forward():
            with torch.no_grad():
                for b in batches:
                    detector.model(b)

        t_forward = best(forward)
        t_images = best(lambda: detector.detect_images(images, [f.frame_id for f in frames]))
        t_stage = best(lambda: detect_scene(subset, detector))
        n = len(frames)
        print(f"input {images[0].shape[1]}x{images[0].shape[0]} at scale {scale} "
              f"({batch.shape[-1]}x{batch.shape[-2]} into the network), {n} frames in batches of 8, "
              f"{threads} threads")  # fmt: skip
        print(f"bare forward pass        {n / t_forward:7.1f} frames/s")
        print(
            f"detect_images (arrays)   {n / t_images:7.1f} frames/s  {t_images / t_forward:.2f}x the forward pass"
        )
        print(f"detect stage (PNG files) {n / t_stage:7.1f} frames/s  {t_stage / t_forward:.2f}x the forward pass (target <= 1.2x)")  # fmt: skip
        detections = detect_scene(subset, detector)
        print(f"  ({len(detections)} detections on {n} frames)")

        config = detector.config
        samples = load_samples([scene_dir], config.input_scale, config.min_box_pixels)
    model = build_model(config, len(samples.class_names)).train()
    optimizer = make_optimizer(model, config)
    size = padded_size(*samples.images[0].shape[:2])
    generator = torch.Generator().manual_seed(0)
    idx = list(range(min(8, len(samples))))

    def step():
        x = to_batch([samples.images[i] for i in idx])
        boxes = [torch.tensor(samples.boxes[i]) for i in idx]
        classes = [torch.tensor(samples.classes[i]) for i in idx]
        x, boxes, classes = augment_batch(x, boxes, classes, size, config.augment, generator)
        loss = detection_loss(
            model(x), _targets(boxes, classes, len(samples.class_names), size, config)
        )
        optimizer.zero_grad()
        loss["total"].backward()
        optimizer.step()

    t_step = best(step, 3)
    print(
        f"training                 {len(idx) / t_step:7.1f} images/s (batch {len(idx)}, augmentation on)"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    main(args.model, args.threads)
