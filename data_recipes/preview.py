"""A preview picture of scene folders: colour, depth and instance images of one frame each.

python -m data_recipes.preview SCENE_DIR [SCENE_DIR ...] --out docs/recipes.png [--frame K]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def preview(scene_dirs: list[Path], out: Path, frame_index: int = 0, width: int = 320) -> Path:
    import cv2

    from workbench.dataio.frame_images import frame_image_path
    from workbench.dataio.images import read_color, read_depth, read_instance
    from workbench.dataio.scene_folder import read_scene

    rows = []
    for scene_dir in scene_dirs:
        scene = read_scene(scene_dir, load_mesh=False)
        frame = scene.frames[min(frame_index, len(scene.frames) - 1)]
        color = read_color(frame_image_path(scene, frame, "color"))
        depth = read_depth(frame_image_path(scene, frame, "depth"), scene.depth_scale)
        instance = read_instance(frame_image_path(scene, frame, "instance"))
        valid = depth > 0
        top = np.percentile(depth[valid], 98) if valid.any() else 1.0
        depth_u8 = (np.clip(depth / top, 0, 1) * 255).astype(np.uint8)
        depth_rgb = cv2.applyColorMap(depth_u8, cv2.COLORMAP_VIRIDIS)[:, :, ::-1].copy()
        depth_rgb[~valid] = 0
        rng = np.random.default_rng(0)
        lut = rng.integers(40, 255, (int(instance.max()) + 2, 3)).astype(np.uint8)
        inst_rgb = lut[instance + 1]
        inst_rgb[instance < 0] = 0
        tiles = [
            cv2.resize(t, (width, width * t.shape[0] // t.shape[1]), interpolation=cv2.INTER_AREA)
            for t in (color, depth_rgb, inst_rgb)
        ]
        rows.append(np.hstack(tiles))
    picture = np.vstack(rows)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), picture[:, :, ::-1])
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("scenes", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--frame", type=int, default=0)
    args = parser.parse_args()
    print(preview(args.scenes, args.out, args.frame))
