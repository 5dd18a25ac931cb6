"""Label-stage throughput on a default indoor_rooms scene next to the raw RaycastingScene
time for rendering the same frames' depth from the reconstruction, in the same run.

    python benchmarks/bench_labels.py [--frames N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from data_recipes import indoor_rooms
from workbench.dataio.scene_folder import read_scene
from workbench.labels.pipeline import LabelConfig
from workbench.pipelines.labels import label_scene_folder
from workbench.render import Renderer


def main(n_frames: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        config = replace(indoor_rooms.PRESETS["default"], n_frames=n_frames, progress=False)
        scene = read_scene(indoor_rooms.main(config, Path(tmp) / "scene"))
        mesh = scene.mesh
        renderer = Renderer(mesh.vertices, mesh.faces)
        rays = [renderer.rays(f.camera) for f in scene.frames]
        renderer.cast(rays[0])
        start = time.perf_counter()
        for r in rays:
            renderer.cast(r)
        t_raw = time.perf_counter() - start
        label_scene_folder(scene, LabelConfig())  # warm-up (imports, caches)
        start = time.perf_counter()
        result = label_scene_folder(scene, LabelConfig())
        t_labels = time.perf_counter() - start
    n = len(scene.frames)
    print(
        f"scene: {mesh.n_faces} triangles, {n} frames of {config.width}x{config.height}, {len(result.objects)} objects, {len(result.frame_labels)} candidates"
    )
    print(f"raw cast_rays (depth of every frame)   {n / t_raw:7.1f} frames/s")
    print(
        f"label stage (read images, fit, filter, both occlusion tests)   {n / t_labels:7.1f} frames/s   ratio {t_labels / t_raw:5.2f} (target <= 2)"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=60)
    main(parser.parse_args().frames)
