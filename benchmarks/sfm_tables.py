"""The SfM paper's Table I (features, matches, inliers per filter setting) on real pairs
(Middlebury templeSR) and on reef_survey pairs, with the pose errors against the truth;
then the many-view backend (pycolmap) on the reef against its true poses and mesh.

    python benchmarks/sfm_tables.py [--data ../shared/data] [--reef DIR]

--reef is a reef_survey scene folder (default: the default preset, seed 0, generated in a
temporary folder; ``make scenes`` writes one to data/scenes/reef_survey_s0).
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

import data_recipes
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color
from workbench.dataio.middlebury import read_middlebury_cameras
from workbench.dataio.scene_folder import read_scene
from workbench.evaluate.poses import (
    aligned_pose_errors,
    apply_similarity,
    relative_camera_pose,
    relative_pose_error,
    surface_distances,
)
from workbench.pipelines.reconstruct import ReconstructConfig, reconstruct
from workbench.sfm.colmap import colmap_two_view
from workbench.sfm.compare import compare_settings, filter_settings
from workbench.sfm.two_view import TwoViewConfig, reconstruct_two_view

TEMPLE_PAIRS = [(8, 9), (12, 13), (6, 7), (1, 2), (7, 8), (9, 10), (15, 16), (10, 11)]
REEF_PAIRS = [(0, 4), (40, 44), (100, 104), (200, 204), (0, 1), (100, 101)]  # (i, i+1): stereo


def settings() -> dict[str, TwoViewConfig]:
    """The paper's route (RANSAC F, E = K^T F K) and the default route (five-point E under
    USAC), each with the four filter rows; FAST at the default threshold throughout."""
    out = {}
    for route, base in (("paper F", TwoViewConfig.paper()), ("5-point", TwoViewConfig())):
        for name, config in filter_settings(base).items():
            out[f"{route}: {name}"] = config
    out["5-point, plain RANSAC"] = replace(TwoViewConfig(), robust="ransac")
    out["5-point, SIFT"] = replace(TwoViewConfig(), detector="sift", descriptor="sift")
    return out


def summarise(tables: list[pd.DataFrame]) -> pd.DataFrame:
    """Per setting over the pairs: summed counts (as Table I) and median pose errors."""
    table = pd.concat(tables)
    table["failed"] = table["status"] != ""
    grouped = table.groupby("setting", sort=False)
    out = grouped[["features1", "features2", "matched", "inliers"]].sum().astype(int)
    out["% inliers"] = 100 * out["inliers"] / out["matched"]
    out["median rot err (deg)"] = grouped["rotation_error_deg"].median()
    out["median t-dir err (deg)"] = grouped["translation_error_deg"].median()
    out["failed pairs"] = grouped["failed"].sum()
    return out.reset_index()


def markdown(table: pd.DataFrame) -> str:
    """A markdown table, as the README shows it (floats to 2 decimals)."""
    cells = [
        [f"{v:.2f}" if isinstance(v, float) else str(v) for v in row]
        for row in table.itertuples(index=False)
    ]
    lines = ["| " + " | ".join(map(str, table.columns)) + " |", "|" + "---|" * len(table.columns)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in cells])


def pair_tables(images, cameras, poses, pairs) -> list[pd.DataFrame]:
    tables = []
    for i, j in pairs:
        truth = relative_camera_pose(poses[i], poses[j])
        tables.append(
            compare_settings(images(i), images(j), cameras[i], cameras[j], settings(), truth)
        )
    return tables


def against_colmap(images, cameras, poses, pairs) -> None:
    """The default two-view pose next to COLMAP's calibrated two-view estimator on the same
    matches, per pair (rotation / translation-direction errors in degrees)."""
    print("\n| pair | ours rot | ours t-dir | COLMAP rot | COLMAP t-dir |\n|---|---|---|---|---|")
    rows = []
    for i, j in pairs:
        truth = relative_camera_pose(poses[i], poses[j])
        result = reconstruct_two_view(images(i), images(j), cameras[i], cameras[j])
        uv1, uv2 = result.keypoints1[result.matches[:, 0]], result.keypoints2[result.matches[:, 1]]
        colmap, _ = colmap_two_view(uv1, uv2, cameras[i], cameras[j])
        row = relative_pose_error(result.T_cam2_from_cam1, truth) + relative_pose_error(
            colmap, truth
        )
        rows.append(row)
        print(f"| {i}-{j} | " + " | ".join(f"{v:.2f}" for v in row) + " |")
    print("| median | " + " | ".join(f"{v:.2f}" for v in np.median(rows, axis=0)) + " |")


def temple(data: Path) -> None:
    folder = data / "middlebury_templeSR"
    table = read_middlebury_cameras(folder / "templeSR_par.txt")
    cameras = {k + 1: c for k, c in enumerate(table["camera"])}
    poses = {k: c.T_world_from_cam for k, c in cameras.items()}
    images = lambda k: read_color(folder / table["name"][k - 1])  # noqa: E731
    print(f"## Middlebury templeSR, {len(TEMPLE_PAIRS)} neighbouring pairs (real images)\n")
    print(markdown(summarise(pair_tables(images, cameras, poses, TEMPLE_PAIRS))))
    against_colmap(images, cameras, poses, TEMPLE_PAIRS)


def reef(scene) -> None:
    cameras = {f.frame_id: f.camera for f in scene.frames}
    poses = {k: c.T_world_from_cam for k, c in cameras.items()}
    images = lambda k: read_color(frame_image_path(scene, scene.frame(k), "color"))  # noqa: E731
    along = [p for p in REEF_PAIRS if p[1] - p[0] > 1]
    stereo = [p for p in REEF_PAIRS if p[1] - p[0] == 1]
    print(f"\n## reef_survey, {len(along)} pairs 0.5 m apart along the survey line\n")
    print(markdown(summarise(pair_tables(images, cameras, poses, along))))
    print(f"\n## reef_survey, {len(stereo)} stereo pairs (0.12 m baseline at 2.2 m altitude)\n")
    print(markdown(summarise(pair_tables(images, cameras, poses, stereo))))


def reef_many_views(scene, ids) -> None:
    paths = [frame_image_path(scene, scene.frame(i), "color") for i in ids]
    result, _ = reconstruct(
        paths, scene.frame(ids[0]).camera, ReconstructConfig(backend="pycolmap")
    )
    frames = result.scene.frames
    estimated = np.array([f.camera.T_world_from_cam for f in frames])
    truth = np.array([scene.frame(ids[f.frame_id]).camera.T_world_from_cam for f in frames])
    errors = aligned_pose_errors(estimated, truth)
    world = apply_similarity(errors["S"], result.scene.mesh.vertices)
    distances = surface_distances(world, scene.mesh.vertices, scene.mesh.faces)
    print(f"\n## reef_survey, pycolmap on {len(ids)} left images (after a similarity alignment)\n")
    print(f"registered {len(frames)} of {len(ids)}; median position error "
          f"{100 * np.median(errors['position']):.2f} cm, median rotation error "
          f"{np.median(errors['rotation_deg']):.3f} deg; mesh to truth: median "
          f"{100 * np.median(distances):.2f} cm, 90 % {100 * np.percentile(distances, 90):.2f} cm "
          f"({result.scene.mesh.n_faces} faces)")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--data", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared" / "data"
    )
    parser.add_argument("--reef", type=Path, default=None)
    args = parser.parse_args()
    if (args.data / "middlebury_templeSR").is_dir():
        temple(args.data)
    else:
        print(f"({args.data}/middlebury_templeSR is absent: the real pairs are skipped)")
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.reef or data_recipes.run(
            "reef_survey", Path(tmp) / "reef", preset="default", progress=False
        )
        scene = read_scene(folder)
        reef(scene)
        reef_many_views(scene, list(range(0, 40, 2)))


if __name__ == "__main__":
    main()
