"""The coral paper's Tables 1-3 on a reef_survey scene, the noisy oracle and a trained
detector side by side, next to the paper's own numbers.

- Table 1: 2D mAP (VOC 11-point) of the detections at IoU 0.2..0.8, truth = the tight
  boxes of the instance masks.
- Table 2: per merge threshold (0.6, 0.8), the 2D mAP and the reprojected mAP at IoU 0.5
  (the merged 3D boxes projected into their members' images, the paper's metric) of the
  paper's three methods (core, faces, faces_cc) and of the workbench's dense variants; then
  3D AP@0.5 against the true boxes and objects found / missed / duplicated / false, which
  the paper lacks.
- Table 3: the same reprojected AP at IoU 0.5 per class.

The scene's difficulty (``data_recipes.reef_labels.reef_difficulty``) is printed first.
Merged boxes are axis-aligned as the paper's (``box_fit="aabb"``; ``--box-fit min_area``
for the workbench's default fit, the tightest upright box).

    python benchmarks/coral_paper_tables.py --scene data/scenes/reef_survey_s2 \
        [--model models/reef_survey] [--oracle default] [--lift-threshold SCORE]

The trained detector's detections are all those above its decoding threshold (or above
``--lift-threshold``): Table 1 scores the same detections that Tables 2 and 3 lift, as in
the paper (its Table 2's 2D mAP is Table 1's mAP50).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

from data_recipes.reef_labels import scene_difficulty
from workbench.dataio.scene_folder import read_scene
from workbench.detect.oracle import NoisyOracle
from workbench.lift.config import PAPER_METHODS, LiftConfig
from workbench.pipelines.backprojection import BackprojectConfig, mesh_index, run, truth_boxes

OURS = ("dense_faces_cc", "faces_cc_whole")
MERGES = (0.6, 0.8)
IOUS = ("AP@0.2", "AP@0.3", "AP@0.4", "AP@0.5", "AP@0.6", "AP@0.7", "AP@0.8")
# The paper's numbers (Tables 1-3), in %.
PAPER_TABLE_1 = {
    "paper Faster RCNN": (59.91, 59.10, 57.42, 54.23, 50.34, 41.29, 23.39),
    "paper RetinaNet": (66.69, 65.54, 63.82, 60.44, 53.34, 43.19, 24.57),
}
PAPER_TABLE_2 = [  # detector, merge, 2D mAP, core, faces, faces_cc
    ("paper Faster RCNN", 0.6, 40.42, 15.38, 25.05, 25.41),
    ("paper RetinaNet", 0.6, 60.44, 9.60, 22.75, 24.74),
    ("paper RetinaNet", 0.8, 60.44, 14.76, 27.91, 24.23),
]
PAPER_TABLE_3 = [  # RetinaNet: merge, method, per class in the paper's class order
    ("2D", None, (87.43, 46.16, 63.51, 62.95, 61.59, 36.00, 65.45)),
    ("core", 0.6, (15.77, 1.02, 27.73, 1.72, 2.48, 1.55, 16.93)),
    ("faces", 0.6, (20.89, 2.70, 37.26, 51.03, 21.11, 7.43, 18.86)),
    ("faces_cc", 0.6, (22.26, 4.22, 60.40, 42.14, 10.75, 4.05, 29.36)),
    ("core", 0.8, (26.00, 6.56, 36.07, 3.51, 25.65, 4.65, 21.72)),
    ("faces", 0.8, (30.55, 12.35, 36.07, 46.12, 25.65, 8.02, 25.09)),
    ("faces_cc", 0.8, (25.96, 12.35, 51.66, 32.4, 12.14, 3.69, 31.41)),
]


def print_table(head: list, rows: list) -> None:
    """A markdown table, as docs/results.md shows it."""
    print("\n| " + " | ".join(str(h) for h in head) + " |\n|" + "---|" * len(head))
    for row in rows:
        print("| " + " | ".join(str(cell) for cell in row) + " |")


def pct(value) -> str:
    return "n/a" if value is None or pd.isna(value) or value < 0 else f"{100 * value:.1f}"


def detection_sources(scene, truth, oracle: str, model: Path | None, lift_threshold: float | None):
    sources = {f"oracle {oracle}": NoisyOracle(oracle)(scene, truth)}
    if model is not None:
        from workbench.pipelines.detection import detect_scene, load_detector

        detections = detect_scene(scene, load_detector(model))
        if lift_threshold is not None:
            detections = detections[detections["score"] >= lift_threshold]
        sources["trained"] = detections.reset_index(drop=True)
    return sources


def main(
    scene_dir: Path, model: Path | None, oracle: str, lift_threshold: float | None, box_fit: str
) -> None:
    started = time.perf_counter()
    scene = read_scene(scene_dir)
    truth = truth_boxes(scene)
    mesh = mesh_index(scene)
    difficulty = scene_difficulty(scene)
    print(f"scene {scene.name}: {len(scene.frames)} images, {len(scene.truth)} colonies; "
          f"merged boxes fitted {box_fit!r}")  # fmt: skip
    print_table(["measure", "value"], [[k, f"{v:.3f}" if isinstance(v, float) else v]
                                       for k, v in difficulty.items()])  # fmt: skip
    sources = detection_sources(scene, truth, oracle, model, lift_threshold)
    results = {}
    for name, detections in sources.items():
        for merge in MERGES:
            for method in (*PAPER_METHODS, *OURS):
                config = BackprojectConfig(LiftConfig(method), merge, box_fit=box_fit)
                results[name, merge, method] = run(config, scene, detections, truth, mesh)
    classes = list(scene.classes)

    # Table 1.
    rows = []
    for name in sources:
        map_2d = results[name, MERGES[0], "core"].evaluation.map_2d.set_index("class")
        rows.append([name, len(sources[name]), *(pct(map_2d.loc["mAP", c]) for c in IOUS)])
    rows += [[name, "-", *(f"{v:.2f}" for v in values)] for name, values in PAPER_TABLE_1.items()]
    print("\nTable 1: 2D mAP (VOC 11-point) over IoU, %")
    print_table(["detections", "boxes", *(f"mAP{c[3:]}" for c in IOUS)], rows)

    # Table 2.
    methods = (*PAPER_METHODS, *OURS)
    rows = []
    for name in sources:
        for merge in MERGES:
            first = results[name, merge, "core"]
            rows.append([name, merge, pct(first.at_iou_50("map_2d")),
                         *(pct(results[name, merge, m].at_iou_50("map_reprojected")) for m in methods)])  # fmt: skip
    rows += [[d, m, *(f"{v:.2f}" for v in values), "-", "-"] for d, m, *values in PAPER_TABLE_2]
    print("\nTable 2: reprojected mAP at IoU 0.5 (members' images), %")
    print_table(["detections", "merge thr.", "2D mAP", "3D (core)", "3D+Faces", "3D+Faces+CC",
                 *OURS], rows)  # fmt: skip
    rows = []
    for name in sources:
        for merge in MERGES:
            cells = []
            for m in methods:
                r = results[name, merge, m]
                c = r.evaluation.counts
                cells.append(f"{pct(r.ap3d_50)}, {c['found']}/{c['missed']}/{c['duplicated']}/{c['false_objects']}")  # fmt: skip
            rows.append([name, merge, *cells])
    print("\n3D AP@0.5 (%), colonies found / missed / duplicated / false objects")
    print_table(["detections", "merge thr.", *methods], rows)

    # Table 3.
    rows = []
    for name in sources:
        map_2d = results[name, MERGES[0], "core"].evaluation.map_2d.set_index("class")
        rows.append([name, "-", "2D", *(pct(map_2d["AP@0.5"].get(c)) for c in classes)])
        for merge in MERGES:
            for m in methods:
                table = results[name, merge, m].evaluation.map_reprojected.set_index("class")
                rows.append([name, merge, m, *(pct(table["AP@0.5"].get(c)) for c in classes)])
    for method, merge, values in PAPER_TABLE_3:
        rows.append(["paper RetinaNet", merge or "-", method, *(f"{v:.2f}" for v in values)])
    print("\nTable 3: AP at IoU 0.5 per class (2D, then reprojected), %")
    print_table(["detections", "merge thr.", "method", *classes], rows)
    per_class_3d = []
    for name in sources:
        for m in methods:
            per = results[name, MERGES[0], m].evaluation.ap_3d
            per = per[(per.iou_threshold == 0.5) & (per.n_gt > 0)].set_index("class")["ap"]
            per_class_3d.append([name, m, *(pct(per.get(c, np.nan)) for c in classes)])
    print("\n3D AP@0.5 per class at merge 0.6, %")
    print_table(["detections", "method", *classes], per_class_3d)
    print(f"\n{time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", type=Path, required=True, help="a reef_survey scene folder")
    parser.add_argument("--model", type=Path, help="a trained reef detector (workbench train)")
    parser.add_argument("--oracle", default="default", choices=("perfect", "default", "hard"))
    parser.add_argument("--lift-threshold", type=float, default=None,
                        help="trained detections below this score are left out (default: none, "
                        "all above the model's decoding threshold)")  # fmt: skip
    parser.add_argument("--box-fit", default="aabb", choices=("aabb", "min_area"))
    args = parser.parse_args()
    main(args.scene, args.model, args.oracle, args.lift_threshold, args.box_fit)
