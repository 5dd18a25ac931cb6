"""The crop stage of the keypoint localisation alone, on label datasets it was not trained
on: every labelled object's points refined from a window cut around its labels, exact and
moved by the training's random shift and scale (a fixed draw), as a first stage that found
the object with that much error would give it.

    python benchmarks/keypoint_crop_windows.py --crops models/indoor_keypoint_crops \\
        data/labels/indoor_rooms_default_s3

Per crop model and label dataset: the mean, 90th percentile and 5-px accuracy of the
refined 9 points (frame pixels, closest equivalent corner order) and the windows' own
error, which the stage must undo. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from workbench.dataio.models import read_model_manifest
from workbench.models.keypoint_crop_train import crop_validation
from workbench.pipelines.keypoint_crops import crop_samples, load_crop_model


def main(crop_dirs: list[Path], labels: list[Path], threads: int) -> None:
    print("| crop model (epochs, training objects, minutes) | labels | objects | window | "
          "start: mean 9-point error (px) | refined: mean (px) | p90 (px) | acc 5 px (9 points) |")  # fmt: skip
    print("|" + " --- |" * 8)
    for crop_dir in crop_dirs:
        model, config = load_crop_model(crop_dir, threads=threads)
        manifest = read_model_manifest(crop_dir)
        name = (f"{crop_dir.name} ({manifest['epochs_done']} epochs, {manifest['n_train_objects']} "
                f"objects, {manifest.get('training_seconds', float('nan')) / 60:.0f} min)")  # fmt: skip
        for path in labels:
            samples = crop_samples(config, [path], None)
            if tuple(samples.class_names) != tuple(model.config.classes):
                raise SystemExit(f"{path}: classes {list(samples.class_names)} differ from "
                                 f"{crop_dir}'s {list(model.config.classes)}")  # fmt: skip
            exact = replace(config, crops=replace(config.crops, jitter_shift=0.0, jitter_scale=0.0))
            for window, cfg in (("label's", exact), ("jittered", config)):
                v = crop_validation(model, samples, cfg)
                print(f"| {name} | {path.name} | {int(v['n_objects'])} | {window} | "
                      f"{v['start_mean_px']:.1f} | {v['mean_px']:.1f} | {v['p90_px']:.1f} | "
                      f"{v['acc5_points']:.3f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("labels", type=Path, nargs="+", help="label datasets (workbench labels)")
    parser.add_argument("--crops", type=Path, action="append", required=True,
                        help="a crop model (workbench train keypoint-crops); repeatable")  # fmt: skip
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    main(args.crops, args.labels, args.threads)
