"""Renderer throughput against raw RaycastingScene.cast_rays on the same rays, same run.

    python benchmarks/bench_render.py [--frames N]

The scene is the default indoor_rooms room with its furniture subdivided to >= 200k
triangles; frames are 640x480 along the recipe's camera path.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from data_recipes import indoor_rooms
from workbench.render import Renderer, ShadingConfig
from workbench.structs import Camera, Distortion


def main(n_frames: int) -> None:
    config = replace(
        indoor_rooms.PRESETS["default"], subdivisions=4, n_frames=n_frames, progress=False
    )
    clean, _, _ = indoor_rooms.build_scene(config)
    renderer = Renderer.from_arrays(clean)
    poses = indoor_rooms.camera_path(config, np.random.default_rng(0))
    cameras = [Camera(config.intrinsics, Distortion(), T) for T in poses]
    rays = [renderer.rays(c) for c in cameras]
    rng = np.random.default_rng(0)
    renderer.render(cameras[0], rng)  # warm caches (ray directions, noise bank)
    shading = ShadingConfig()
    raw, full = [], []
    for _ in range(3):  # interleaved repeats, best of each
        start = time.perf_counter()
        for r in rays:
            renderer.cast(r)
        raw.append(time.perf_counter() - start)
        start = time.perf_counter()
        for c in cameras:
            renderer.render(c, rng, shading)
        full.append(time.perf_counter() - start)
    t_raw, t_full = min(raw), min(full)
    print(
        f"scene: {len(clean['faces'])} triangles, {n_frames} frames of {config.width}x{config.height}"
    )
    print(f"raw cast_rays           {n_frames / t_raw:7.1f} frames/s")
    print(
        f"renderer (all outputs)  {n_frames / t_full:7.1f} frames/s   ratio to raw {t_full / t_raw:5.2f} (target <= 1.3)"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=40)
    main(parser.parse_args().frames)
