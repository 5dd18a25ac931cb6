"""The README's localisation table: trained keypoint models on labelled rooms none of them
was trained on, as the thesis measures (chapter 5).

    python benchmarks/localisation_table.py --model models/indoor_keypoints \\
        --model models_out/indoor_keypoints_nosym \\
        --room data/scenes/indoor_rooms_s3 data/labels/indoor_rooms_default_s3

Per model, room and association gate: frames localised (and why not), the median camera rotation (deg) and
translation (cm) errors against the stored poses, the thesis' 5-px accuracy on the mesh
vertices and on the 9 points (objects not found count as failures), the mean 9-point error
of the found objects (all, and per symmetry of the labelled box), and the share found. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

from workbench.dataio.label_dataset import read_label_dataset
from workbench.dataio.models import read_model_manifest
from workbench.dataio.scene_folder import read_scene
from workbench.pipelines.keypoints import load_keypoint_model
from workbench.pipelines.localisation import KeypointPredictor, LocalisationConfig, localize_scene
from workbench.pose.localize import LocalizeConfig


def main(models: list[Path], rooms: list[tuple[Path, Path]], threads: int, gates) -> None:
    print("| model | symmetry-aware loss | gate (px) | room | localised | median rotation (deg) | "
          "median translation (cm) | acc 5 px (mesh) | acc 5 px (9 points) | "
          "mean 9-point error (px): all / none / 2-fold / 4-fold / continuous | found |")  # fmt: skip
    print("|" + " --- |" * 11)
    for model_dir in models:
        model, config = load_keypoint_model(model_dir, threads=threads)
        epochs = read_model_manifest(model_dir)["epochs_done"]
        for (scene_dir, labels_dir), gate in itertools.product(rooms, gates):
            scene = read_scene(scene_dir)
            result = localize_scene(
                scene, read_label_dataset(labels_dir), KeypointPredictor(model, config),
                LocalisationConfig(LocalizeConfig(gate)), match_px=config.match_px,
            )  # fmt: skip
            s = result.summary
            refusals = ", ".join(f"{k} {v}" for k, v in s["refusals"].items())
            by = result.objects.groupby("symmetry")["error_points_px"].mean()
            kinds = " / ".join(
                f"{by[k]:.1f}" if k in by and by[k] == by[k] else "-"
                for k in ("none", "2-fold", "4-fold", "continuous")
            )
            print(
                f"| {model_dir.name} ({epochs} epochs) | {config.keypoints.symmetry_aware} | "
                f"{gate:g} | {scene.name} | {s['n_localised']} / {s['n_frames']} ({refusals}) | "
                f"{s['median_rotation_error_deg']:.2f} | {s['median_translation_error_cm']:.1f} | "
                f"{s['acc5_mesh']:.3f} | {s['acc5_points']:.3f} | {s['mean_points_px']:.1f} / "
                f"{kinds} | {s['found']:.3f} |",
                flush=True,
            )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, action="append", required=True)
    parser.add_argument("--room", type=Path, nargs=2, action="append", required=True,
                        metavar=("SCENE", "LABELS"))  # fmt: skip
    parser.add_argument("--gate-px", type=float, nargs="+", default=[20.0])
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    main(args.model, [tuple(r) for r in args.room], args.threads, args.gate_px)
