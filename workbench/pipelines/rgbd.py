"""RGB-D sequences without a reconstruction: a mesh fused from the frames' depth
(``sfm.tsdf``), with the frames' images read from the scene's folder."""

from __future__ import annotations

from dataclasses import replace

from tqdm import tqdm

from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color, read_depth
from workbench.sfm.tsdf import TsdfConfig, integrate_tsdf
from workbench.structs import Scene


def mesh_from_depth(
    scene: Scene, config: TsdfConfig | None = None, progress: bool = False
) -> Scene:
    """``scene`` with a mesh fused from its posed depth frames (colour from its colour
    images); the frames' files are read from ``scene.root``."""
    config = config or TsdfConfig()
    if scene.root is None:
        raise ValueError(f"scene {scene.name!r}: no folder to read the depth frames from")
    if not any(f.depth_path for f in scene.frames):
        raise ValueError(f"{scene.root}: the scene has no depth frames to fuse into a mesh")

    def rgbd(frame):
        color = read_color(frame_image_path(scene, frame, "color")) if frame.color_path else None
        return color, read_depth(frame_image_path(scene, frame, "depth"), scene.depth_scale)

    frames = [f for f in scene.frames if f.depth_path]
    bar = None
    if progress:
        n = len([f for f in frames if f.valid][:: config.frame_step])
        bar = tqdm(total=n, desc=f"{scene.name}: TSDF fusion", unit="frame", leave=False)
    try:
        mesh = integrate_tsdf(frames, rgbd, config, bar.update if bar else None)
    finally:
        if bar is not None:
            bar.close()
    return replace(scene, mesh=mesh)
