"""The coral paper's Table 2 on the reef_survey default scene: 2D mAP of the detections,
then the mAP (VOC 11-point, IoU 0.2..0.8) of the merged 3D boxes reprojected into the
images their members came from (the paper) and into every image where they are visible,
per back-projection method and merge threshold; plus 3D AP and object counts.

    python benchmarks/backprojection_table.py [--oracle default] [--scene DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import data_recipes
from workbench.pipelines.backprojection import BackprojectConfig, compare_methods, prepare
from workbench.pipelines.sources import DetectionSource

COLUMNS = (
    ("core", "3D mAP"),
    ("dense", "dense mAP"),
    ("faces", "3D+Faces mAP"),
    ("faces_cc", "3D+Faces+CC mAP"),
)


def main(oracle: str, scene_dir: Path | None) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        scene_dir = scene_dir or data_recipes.run(
            "reef_survey", Path(tmp) / "reef", preset="default", progress=False
        )
        # The driver's first half: the scene, its truth boxes, the detections, the mesh.
        inputs = prepare(BackprojectConfig(), scene_dir, DetectionSource(oracle=oracle))
        scene, detections = inputs.scene, inputs.detections
        table = compare_methods(
            scene, detections, inputs.truth_2d, [m for m, _ in COLUMNS], merge_ious=(0.6, 0.8),
            mesh=inputs.mesh,
        )  # fmt: skip
        rows = []
        for merge, part in table.groupby("merge_iou", sort=True):
            row = {"merge": merge}
            for method, label in COLUMNS:
                r = part[part["method"] == method].iloc[0]
                row["2D mAP"] = r["map_2d"]
                row[label] = r["map_reprojected"]
                row[f"{method} visible"] = r["map_reprojected_visible"]
                row[f"{method} 3D AP@0.5"] = r["ap3d_50"]
                row[f"{method} found/missed/dup/false"] = (
                    f"{r['found']}/{r['missed']}/{r['duplicated']}/{r['false_objects']}"
                )
            rows.append(row)
    print(
        f"oracle: {oracle}, {len(detections)} detections in {len(scene.frames)} frames, {len(scene.truth)} objects\n"
    )
    methods = [m for m, _ in COLUMNS]
    labels = [label for _, label in COLUMNS]
    print_table(
        ["merge thr.", "2D mAP", *labels],
        [
            [r["merge"], f"{100 * r['2D mAP']:.2f}", *(f"{100 * r[x]:.2f}" for x in labels)]
            for r in rows
        ],
    )
    print_table(
        ["merge thr.", *(f"{x} (every image where visible)" for x in labels)],
        [[r["merge"], *(f"{100 * r[f'{m} visible']:.2f}" for m in methods)] for r in rows],
    )
    print_table(
        ["merge thr.", *(f"{m}: 3D AP@0.5, found/missed/dup/false" for m in methods)],
        [
            [
                r["merge"],
                *(
                    f"{100 * r[f'{m} 3D AP@0.5']:.1f}, {r[f'{m} found/missed/dup/false']}"
                    for m in methods
                ),
            ]
            for r in rows
        ],
    )


def print_table(head: list, rows: list) -> None:
    """A markdown table, as the README shows it."""
    print("\n| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for row in rows:
        print("| " + " | ".join(str(cell) for cell in row) + " |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--oracle", default="default")
    parser.add_argument("--scene", type=Path, default=None)
    args = parser.parse_args()
    main(args.oracle, args.scene)
