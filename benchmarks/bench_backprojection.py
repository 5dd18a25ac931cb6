"""Back-projection rays/s next to raw RaycastingScene.cast_rays on the same rays (same run),
and the time to merge 10,000 per-view boxes.

    python benchmarks/bench_backprojection.py [--scene DIR]   (default: reef_survey default preset)
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

import data_recipes
from workbench.dataio.scene_folder import read_scene
from workbench.detect.oracle import NoisyOracle
from workbench.fuse.merge import merge_views
from workbench.lift.backproject import backproject
from workbench.lift.config import METHOD_NAMES, LiftConfig
from workbench.lift.rays import detection_rays
from workbench.pipelines.backprojection import mesh_index, truth_boxes


def main(scene_dir: Path | None) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        scene_dir = scene_dir or data_recipes.run(
            "reef_survey", Path(tmp) / "reef", preset="default", progress=False
        )
        scene = read_scene(scene_dir)
        detections = NoisyOracle("default")(scene, truth_boxes(scene))
    mesh = mesh_index(scene)
    for method in METHOD_NAMES:
        config = LiftConfig(method=method)
        start = time.perf_counter()
        backproject(scene, detections, mesh, config)
        t_cold = time.perf_counter() - start
        rays = detection_rays(
            detections, scene.frames, config
        ).rays  # the same rays as the stage casts
        mesh.cast_packed(rays)
        t_raw, t_all = [], []
        for _ in range(11):  # interleaved, best of 11: machines are noisy
            start = time.perf_counter()
            mesh.cast_packed(rays)
            t_raw.append(time.perf_counter() - start)
            start = time.perf_counter()
            _, stats = backproject(scene, detections, mesh, config)
            t_all.append(time.perf_counter() - start)
        paired = float(np.median(np.array(t_all) / np.array(t_raw)))
        t_raw, t_all = min(t_raw), min(t_all)
        print(
            f"{method:<15} {stats['n_rays']:>7} rays: raw cast_rays {stats['n_rays'] / t_raw / 1e6:5.2f} Mrays/s, "
            f"whole back-projection {stats['n_rays'] / t_all / 1e6:5.2f} Mrays/s, ratio {t_all / t_raw:5.2f} "
            f"(median of paired runs {paired:5.2f}; target <= 1.25); first call {t_cold:.2f} s"
        )
    rng = np.random.default_rng(0)
    n = 10_000
    centres = rng.uniform(0, 50, (n, 3))
    boxes = pd.DataFrame({"det_id": range(n), "frame_id": rng.integers(0, 500, n), "class": rng.choice(list("abcdefg"), n), "score": rng.random(n),
                          "cx": centres[:, 0], "cy": centres[:, 1], "cz": centres[:, 2], "sx": rng.uniform(0.3, 2, n), "sy": rng.uniform(0.3, 2, n),
                          "sz": rng.uniform(0.3, 2, n), "faces": [np.zeros(0, np.int64)] * n})  # fmt: skip
    start = time.perf_counter()
    merged = merge_views(boxes, 0.6, from_faces=False)
    print(
        f"merge of {n} per-view boxes: {time.perf_counter() - start:.2f} s -> {len(merged)} objects"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scene", type=Path, default=None)
    main(parser.parse_args().scene)
