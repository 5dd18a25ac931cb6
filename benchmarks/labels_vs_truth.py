"""Box fits against generator truth on indoor_rooms: 3D IoU with the true box (median and
10th percentile over objects of several seeds) per fitting method and per degradation,
printed as a markdown table (the README's). Also the occlusion estimates against the true
visible fraction (object rendered alone vs in the scene).

    python benchmarks/labels_vs_truth.py [--seeds N]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from data_recipes import indoor_rooms
from data_recipes.common import scene_mesh
from workbench.box_table import boxes_from_table
from workbench.boxes import iou_3d
from workbench.labels.fitting import FitConfig
from workbench.labels.floor import FloorConfig
from workbench.labels.pipeline import LabelConfig, extract_objects, fit_objects
from workbench.pipelines.labels import label_scene_folder
from workbench.structs import Scene

# (fit, floor): the boxes as fitted (floor None), or with the floor-standing classes'
# boxes extended down to the reconstruction's floor (the label stage's default).
METHODS = {
    "PCA": (FitConfig(method="pca"), None),
    "sweep 5 deg": (FitConfig(method="sweep", sweep_step_deg=5), None),
    "exact calipers": (FitConfig(method="min_area"), None),
    "robust calipers (2 %)": (FitConfig(method="min_area", robust_fraction=0.02), None),
    "robust sweep (2 %)": (FitConfig(method="sweep", robust_fraction=0.02), None),
    "sweep 5 deg + floor": (FitConfig(method="sweep", sweep_step_deg=5), FloorConfig()),
    "exact calipers + floor (default)": (FitConfig(method="min_area"), FloorConfig()),
}


def degradation_settings(base):
    d = base.degradations
    settings = {"none": d.off()}
    for name in (
        "missing_bottoms",
        "wall_sides",
        "thin_legs",
        "vertex_noise",
        "uneven_density",
        "floor_tilt",
    ):
        settings[name] = d.only(name)
    settings["all"] = d
    return settings


def ious_for(config, fit: FitConfig, floor: FloorConfig | None) -> tuple[list[float], list[float]]:
    clean, degraded, truth = indoor_rooms.build_scene(config)
    mesh = scene_mesh(degraded)
    scene = Scene("t", mesh, (), indoor_rooms.CLASSES, "+z")
    objects = extract_objects(scene)
    fit_objects(objects, scene, LabelConfig(fit=fit, floor=floor, size_ratio_range=(0.01, 100)))
    ours = {o.object_id: o for o in objects}
    out, footprints = [], []
    for object_id, box in zip(truth["object_id"], boxes_from_table(truth), strict=True):
        if object_id in ours and ours[object_id].box is not None:
            out.append(iou_3d(ours[object_id].box, box))
            footprints.append(ours[object_id].fit.footprint_area)
    return out, footprints


def main(seeds: int) -> None:
    base = replace(indoor_rooms.PRESETS["default"], n_frames=1, progress=False)
    settings = degradation_settings(base)
    print("| degradation | " + " | ".join(METHODS) + " |")
    print("|---|" + "---|" * len(METHODS))
    violations = 0
    for label, degradations in settings.items():
        cells = []
        per_method_area = {}
        for name, (fit, floor) in METHODS.items():
            values, areas = [], []
            for seed in range(seeds):
                v, a = ious_for(replace(base, seed=seed, degradations=degradations), fit, floor)
                values += v
                areas += a
            per_method_area[name] = np.array(areas)
            cells.append(f"{np.median(values):.3f} / {np.percentile(values, 10):.3f}")
        violations += int(
            np.sum(per_method_area["exact calipers"] > per_method_area["sweep 5 deg"] * (1 + 1e-12))
        )
        print(f"| {label} | " + " | ".join(cells) + " |")
    print(f"\nobjects where the calipers' footprint exceeds the sweep's: {violations}")


def occlusion_errors(
    degraded: bool, n_frames: int = 12, tolerance: float = 0.015
) -> tuple[float, float, int]:
    """Mean absolute error of both visible-fraction estimates against the truth (object
    rendered alone on an enlarged canvas vs its pixels in the scene render)."""
    import tempfile
    from pathlib import Path

    from workbench.dataio.scene_folder import read_scene
    from workbench.render import Renderer
    from workbench.structs import Camera, Distortion, Intrinsics

    base = indoor_rooms.PRESETS["default"]
    config = replace(
        base,
        n_frames=n_frames,
        progress=False,
        degradations=base.degradations if degraded else base.degradations.off(),
    )
    import pandas as pd

    with tempfile.TemporaryDirectory() as tmp:
        scene = read_scene(indoor_rooms.main(config, Path(tmp) / "s"))
        result = label_scene_folder(
            scene,
            LabelConfig(
                max_occluded_fraction=1.0, size_ratio_range=(0.01, 100), depth_tolerance=tolerance
            ),
        )
        true_poses = {
            int(r.frame_id): np.asarray(r.T_world_from_cam).reshape(4, 4)
            for r in pd.read_parquet(Path(tmp) / "s" / "truth" / "poses.parquet").itertuples()
        }
    clean, _, _ = indoor_rooms.build_scene(config)
    pad = 600
    err_depth, err_mask = [], []
    for frame in scene.frames:
        K = frame.camera.intrinsics
        # Truth: the clean mesh seen from the true pose (the one the frame was rendered from).
        big = Camera(
            Intrinsics(K.fx, K.fy, K.cx + pad, K.cy + pad, K.width + 2 * pad, K.height + 2 * pad),
            Distortion(),
            true_poses[frame.frame_id],
        )
        full = (
            Renderer(clean["vertices"], clean["faces"], clean["face_instance"])
            .render(big, with_rgb=False)
            .instance_id
        )
        in_image = full[pad : pad + K.height, pad : pad + K.width]
        rows = result.frame_labels[
            (result.frame_labels["frame_id"] == frame.frame_id)
            & result.frame_labels["visible_fraction_depth"].notna()
        ]
        for row in rows.itertuples():
            alone = Renderer(
                clean["vertices"], clean["faces"][clean["face_instance"] == row.object_id]
            ).render(big, with_rgb=False)
            n_alone = int((alone.face_id >= 0).sum())
            if n_alone < 50:
                continue
            truth = (in_image == row.object_id).sum() / n_alone
            err_depth.append(abs(row.visible_fraction_depth - truth))
            err_mask.append(abs(row.visible_fraction_mask - truth))
    return float(np.mean(err_depth)), float(np.mean(err_mask)), len(err_depth)


def print_occlusion() -> None:
    print(
        "\n| scene | depth tolerance | visible fraction MAE: depth test | vertex / mask test | candidates |"
    )
    print("|---|---|---|---|---|")
    for degraded in (False, True):
        for tolerance in (0.015, 0.05):
            d, m, n = occlusion_errors(degraded, tolerance=tolerance)
            print(
                f"| {'degraded' if degraded else 'clean'} | {tolerance * 1000:g} mm | {d:.3f} | {m:.3f} | {n} |"
            )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=5)
    main(parser.parse_args().seeds)
    print_occlusion()
