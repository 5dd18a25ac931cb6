"""The ship thesis' tables on real and generated data (the README's numbers).

    python benchmarks/mono3d_tables.py [--kitti DIR] [--harbour OUT...]

1. KITTI tracking 0001 (DIR: the folder holding kitti_tracking/ and kitti_object/): the
   translation from every fully visible Car / Van / Pedestrian / Cyclist label's true 2D
   box, dimensions and rotation_y, per class: median and 90th-percentile location error,
   the nearest candidate's, how often the choice is the nearest; for 256, 1024 and 4096
   configurations.
2. Table 4.3's shape on the same sequence with the thesis' simulated sensors (camera with
   Table 4.2's errors, lidar truth + uniform 2 deg / 30 cm), fused over the true track ids:
   the thesis' Q (acceleration std 0.1) and a Q matched to the sequence.
3. The harbour chain: the evaluation tables of ``workbench mono3d`` outputs (OUT folders).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import pandas as pd

from workbench.dataio.kitti import read_calib, read_tracking_labels
from workbench.evaluate.mono3d import fusion_table
from workbench.lift.monocular import MonocularConfig
from workbench.pipelines import kitti_mono3d as km

IMAGE = (1242, 375)


def kitti_tables(root: Path) -> None:
    seq = root / "kitti_tracking"
    labels = read_tracking_labels(seq / "label_02" / "0001.txt")
    P = read_calib(seq / "calib" / "0001.txt")["P2"]
    clean = km.clean_labels(labels)
    print(f"KITTI tracking 0001: {len(clean)} fully visible, untruncated labels "
          f"({clean['type'].value_counts().to_dict()})")  # fmt: skip
    for configurations in (256, 1024, 4096):
        check = km.translation_check(
            clean, P, MonocularConfig(configurations=configurations), IMAGE
        )
        refused = int((check["reason"] != "").sum())
        print(
            f"\n{configurations} configurations (fit criterion; {refused} refused at the image corner):"
        )
        print(km.translation_summary(check).round(3).to_string(index=False))
    lidar = km.translation_check(clean, P, MonocularConfig(criterion="lidar"), IMAGE, km.simulated_lidar_positions(clean))  # fmt: skip
    print(
        "\n256 configurations, the lidar criterion (the candidate nearest a simulated lidar position, +-30 cm):"
    )
    print(km.translation_summary(lidar).round(3).to_string(index=False))
    measurements = km.simulated_measurements(labels, P, IMAGE, seed=0)
    thesis = km.thesis_fusion_config()
    matched_q = replace(thesis, acceleration_std=km.acceleration_std_from_tracks(labels))
    for name, config in (("the thesis' Q (0.1)", thesis), (f"a Q matched to the sequence {tuple(round(v, 2) for v in matched_q.acceleration_std)}", matched_q)):  # fmt: skip
        print(f"\nTable 4.3's shape, simulated sensors, fused by true track id, {name}:")
        print(fusion_table(km.fusion_check(measurements, config)).round(3).to_string(index=False))


def harbour_tables(outputs: list[Path]) -> None:
    for out in outputs:
        path = out / "evaluation.parquet"
        if not path.is_file():
            print(f"\n{out}: no evaluation.parquet (run make mono3d)")
            continue
        print(f"\n{out}:")
        print(pd.read_parquet(path).round(3).to_string(index=False))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kitti", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data")  # fmt: skip
    parser.add_argument("--harbour", nargs="*", type=Path,
                        default=[Path("data/mono3d/harbour_s5_camera"), Path("data/mono3d/harbour_s5_lidar")])  # fmt: skip
    args = parser.parse_args()
    pd.set_option("display.width", 200)
    if (args.kitti / "kitti_tracking").is_dir():
        kitti_tables(args.kitti)
    else:
        print(f"{args.kitti}: no kitti_tracking folder; skipping the KITTI tables")
    harbour_tables(args.harbour)


if __name__ == "__main__":
    main()
