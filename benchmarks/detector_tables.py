"""The coral paper's Tables 1 and 2 with a trained detector, on a held-out scene.

Table 1's shape (all detections above the model's decoding threshold): AP50 per class (COCO, truth = tight boxes of the instance masks) of the
trained detector next to the noisy-oracle presets. Table 2 with the trained detector's detections
above ``--lift-threshold`` (each lifted detection becomes a 3D box): 2D mAP and the reprojected mAP of the merged 3D boxes (VOC 11-point, mean over IoU 0.2..0.8,
the paper's metric) per back-projection method and merge threshold; then the same at IoU
0.5 alone, and 3D AP@0.5 against the true boxes (which the paper lacks).

    python benchmarks/detector_tables.py --model models/reef_survey --scene data/scenes/reef_survey_s3
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from workbench.dataio.scene_folder import read_scene
from workbench.detect.oracle import NoisyOracle
from workbench.pipelines.backprojection import compare_methods, mesh_index, truth_boxes
from workbench.pipelines.detection import detect_scene, evaluate_scene, load_detector

METHODS = (("core", "3D"), ("faces", "3D+Faces"), ("faces_cc", "3D+Faces+CC"))


def print_table(head: list, rows: list) -> None:
    """A markdown table, as the README shows it."""
    print("\n| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for row in rows:
        print("| " + " | ".join(str(cell) for cell in row) + " |")


def pct(value) -> str:
    return "n/a" if value is None or pd.isna(value) or value < 0 else f"{100 * value:.1f}"


def main(
    model_dir: Path, scene_dir: Path, score_threshold: float | None, lift_threshold: float
) -> None:
    scene = read_scene(scene_dir)
    truth = truth_boxes(scene)
    detector = load_detector(model_dir, score_threshold=score_threshold)
    sources = {"trained": detect_scene(scene, detector)}
    for preset in ("perfect", "default", "hard"):
        sources[f"oracle {preset}"] = NoisyOracle(preset)(scene, truth)
    threshold = detector.config.detector.score_threshold
    print(f"scene {scene.name} ({len(scene.frames)} frames, {len(scene.truth)} objects), "
          f"model {model_dir} (score threshold {threshold})")  # fmt: skip

    per_class, overall = {}, {}
    for name, detections in sources.items():
        result = evaluate_scene(scene, detections).result
        per_class[name] = result.per_class().set_index("class")["AP50"]
        overall[name] = result.stats
    classes = [c for c in scene.classes if c in per_class["trained"].index]
    print_table(
        ["class", *sources],
        [[c, *(pct(per_class[n].get(c)) for n in sources)] for c in classes]
        + [["mean (AP50)", *(pct(overall[n]["AP50"]) for n in sources)],
           ["AP@[.5:.95]", *(pct(overall[n]["AP"]) for n in sources)]],
    )  # fmt: skip

    mesh = mesh_index(scene)
    lifted = sources["trained"][sources["trained"]["score"] >= lift_threshold]
    print(f"\nBack-projection of the {len(lifted)} trained detections with score >= {lift_threshold} "
          f"(of {len(sources['trained'])}; every lifted detection becomes a 3D box)")  # fmt: skip
    table = compare_methods(scene, lifted, truth, [m for m, _ in METHODS], (0.6, 0.8), mesh=mesh)
    for title, suffix in (("mean over IoU 0.2..0.8 (the paper's)", ""), ("IoU 0.5 only", "_50")):
        print(f"\nTrained detector, {title}:")
        rows = []
        for merge, part in table.groupby("merge_iou", sort=True):
            by_method = part.set_index("method")
            rows.append(
                [merge, pct(by_method[f"map_2d{suffix}"].iloc[0]),
                 *(pct(by_method.loc[m, f"map_reprojected{suffix}"]) for m, _ in METHODS),
                 *(pct(by_method.loc[m, f"map_reprojected_visible{suffix}"]) for m, _ in METHODS)]
            )  # fmt: skip
        print_table(
            ["merge thr.", "2D mAP", *(f"{label} mAP" for _, label in METHODS),
             *(f"{label} (every image where visible)" for _, label in METHODS)],
            rows,
        )  # fmt: skip
    print("\nTrained detector, 3D AP@0.5 against the true boxes (found/missed/duplicated/false):")
    rows = []
    for merge, part in table.groupby("merge_iou", sort=True):
        by_method = part.set_index("method")
        rows.append(
            [merge, *(f"{pct(by_method.loc[m, 'ap3d_50'])}, {by_method.loc[m, 'found']}/"
                      f"{by_method.loc[m, 'missed']}/{by_method.loc[m, 'duplicated']}/"
                      f"{by_method.loc[m, 'false_objects']}" for m, _ in METHODS)]
        )  # fmt: skip
    print_table(["merge thr.", *(label for _, label in METHODS)], rows)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True)
    parser.add_argument("--scene", type=Path, required=True)
    parser.add_argument("--score-threshold", type=float, default=None, help="decoding (AP tables)")
    parser.add_argument("--lift-threshold", type=float, default=0.3, help="detections lifted to 3D")
    args = parser.parse_args()
    main(args.model, args.scene, args.score_threshold, args.lift_threshold)
