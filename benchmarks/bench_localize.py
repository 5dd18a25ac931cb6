"""The localisation stage's speed on 2 CPU cores, each number next to its floor in the same
run:

- keypoint inference frames/s at 640 x 480 (the network at its input scale), batch of 8:
  the bare forward pass, and with the peak decode and the points back in frame pixels;
- the box fit per object (``pose.box_fit``), against the bare ``cv2.solvePnP`` (SQPnP)
  that starts it;
- association + PnP time per frame (``pose.localize``), against one bare
  ``cv2.solvePnPRansac`` of the same frame's points;
- the whole ``localize`` stage (PNG reading, resizing, network, decode, box fit, association, PnP,
  evaluation) against the bare forward pass over the same frames.

    python benchmarks/bench_localize.py [--model DIR] [--scene DIR --labels DIR] [--threads 2]

Without --model the network has its initial weights (every cell a weak prediction), and
without --scene a default-preset room of 24 frames is generated and labelled; pass the
trained model (``make models``) and a labelled room for the real ratios.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

import data_recipes
from workbench.box_table import boxes_from_table
from workbench.cli import main as workbench
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color
from workbench.dataio.label_dataset import read_label_dataset
from workbench.dataio.scene_folder import read_scene
from workbench.models.data import resize_for_network, to_batch
from workbench.models.keypoint_train import KeypointTrainConfig, build_keypoint_model
from workbench.pipelines.keypoints import load_keypoint_model, object_symmetry
from workbench.pipelines.localisation import KeypointPredictor, localize_scene
from workbench.pose.box_fit import UNIT_POINTS, fit_predictions
from workbench.pose.localize import localize_from_objects


def best(fn, repeats: int = 3) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main(model_dir, scene_dir, labels_dir, threads: int) -> None:
    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        if scene_dir is None:
            scene_dir = data_recipes.run("indoor_rooms", Path(tmp) / "room", preset="default",
                                         n_frames=24, progress=False)  # fmt: skip
            workbench(["labels", str(scene_dir), "--out", str(Path(tmp) / "labels"), "--quiet"])
            labels_dir = Path(tmp) / "labels" / read_scene(scene_dir, load_mesh=False).name
        scene = read_scene(scene_dir)
        labels = read_label_dataset(labels_dir)
        if model_dir is not None:
            model, config = load_keypoint_model(model_dir, threads=threads)
        else:
            config = KeypointTrainConfig()
            model = build_keypoint_model(config, scene.classes).eval()
        predictor = KeypointPredictor(model, config, fit_boxes=False)
        frames = [f for f in scene.frames if f.valid and f.color_path][:24]
        images = [read_color(frame_image_path(scene, f, "color")) for f in frames]
        batch = images[:8]
        small = to_batch([resize_for_network(im, config.input_scale) for im in batch])

        def forward():
            with torch.no_grad():
                model(small)

        t_forward = best(forward) / len(batch)
        t_predict = best(lambda: predictor(frames[:8], batch)) / len(batch)
        print(f"network {small.shape[-1]}x{small.shape[-2]}, {threads} threads, "
              f"{'trained' if model_dir else 'initial'} weights")  # fmt: skip
        print(f"forward pass:           {1 / t_forward:7.1f} frames/s")
        print(
            f"forward + decode:       {1 / t_predict:7.1f} frames/s  ({t_predict / t_forward:.2f}x the forward pass)"
        )

        kept = labels.objects[labels.objects["kept"]].sort_values("object_id")
        boxes = boxes_from_table(kept)
        index = {n: k for k, n in enumerate(predictor.class_names)}
        box_classes = np.array([index[c] for c in kept["class"]])
        symmetry = object_symmetry(kept, "objects")
        box_symmetry = [symmetry[int(i)] for i in kept["object_id"]]
        found = predictor(frames, images)
        t_fit = t_start = 0.0
        for frame, objects in zip(frames, found, strict=True):
            K, dist = frame.camera.intrinsics.K, frame.camera.distortion.coeffs
            start = time.perf_counter()
            fit_predictions(objects, frame.camera)
            t_fit += time.perf_counter() - start
            start = time.perf_counter()
            for d in objects:
                cv2.solvePnP(UNIT_POINTS, d["points"], K, dist, flags=cv2.SOLVEPNP_SQPNP)
            t_start += time.perf_counter() - start
        n_objects = sum(len(f) for f in found)
        if n_objects:
            print(f"box fit:                {1000 * t_fit / n_objects:7.2f} ms/object "
                  f"({t_fit / max(t_start, 1e-12):.0f}x the bare SQPnP that starts it)")  # fmt: skip
        t_pnp, t_bare, n = 0.0, 0.0, 0
        for frame, objects in zip(frames, found, strict=True):
            points = np.array([d["points"] for d in objects]).reshape(-1, 9, 2)
            classes = np.array([d["class"] for d in objects], np.int64)
            start = time.perf_counter()
            located = localize_from_objects(
                points, classes, boxes, box_classes, box_symmetry, frame.camera
            )
            t_pnp += time.perf_counter() - start
            chosen = located.box_index >= 0
            if chosen.sum():
                world = np.concatenate(
                    [boxes[m].control_points() for m in located.box_index[chosen]]
                )
                uv = points[chosen].reshape(-1, 2)
                K, dist = frame.camera.intrinsics.K, frame.camera.distortion.coeffs
                start = time.perf_counter()
                cv2.solvePnPRansac(world, uv, K, dist, flags=cv2.SOLVEPNP_EPNP)
                t_bare += time.perf_counter() - start
                n += 1
        print(f"association + PnP:      {1000 * t_pnp / len(frames):7.2f} ms/frame "
              f"({np.mean([len(f) for f in found]):.1f} predictions per frame)")  # fmt: skip
        if n:
            print(f"bare solvePnPRansac:    {1000 * t_bare / n:7.2f} ms/frame "
                  f"(association costs {t_pnp / len(frames) / (t_bare / n):.1f}x it)")  # fmt: skip

        def whole():
            localize_scene(scene, labels, fitting)

        fitting = KeypointPredictor(model, config)  # the workflow's default: with the box fit

        whole_frames = len([f for f in scene.frames if f.valid and f.color_path])
        t_whole = best(whole, repeats=1) / whole_frames
        print(
            f"whole localize stage:   {1 / t_whole:7.1f} frames/s  ({t_whole / t_forward:.2f}x the forward pass)"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=None)
    parser.add_argument("--scene", type=Path, default=None)
    parser.add_argument("--labels", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    if (args.scene is None) != (args.labels is None):
        parser.error("--scene and --labels go together")
    main(args.model, args.scene, args.labels, args.threads)
