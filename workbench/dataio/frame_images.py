"""The images of a scene folder's frames: where they are (confined to the folder), whether
they match the index (present, of the intrinsics' size, 16-bit where they must be), and
reading them: decoded arrays for the stages, encoded bytes for recordings."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.dataio import images
from workbench.dataio.checks import confined_path
from workbench.dataio.errors import DataFormatError
from workbench.structs import Frame, Scene

SIXTEEN_BIT_MODES = ("I;16", "I;16B", "I;16L", "I")


def image_size(path: Path) -> tuple[int, int, str]:
    """(width, height, mode) from the image header (no decoding); DataFormatError if unreadable."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            return image.width, image.height, image.mode
    except (UnidentifiedImageError, OSError, ValueError) as err:
        raise DataFormatError(path, f"not a readable image: {err}") from err


def check_frame_images(scene_dir: Path, frames: list[Frame], index_path: Path) -> None:
    """Every image a frame names: inside ``scene_dir``, present, of its camera's size."""
    for row, frame in enumerate(frames):
        K = frame.camera.intrinsics
        for kind, rel in (
            ("color", frame.color_path),
            ("depth", frame.depth_path),
            ("instance", frame.instance_path),
        ):
            if not rel:
                continue
            key = f"{kind}_path"
            where = f"row {row} (frame {frame.frame_id})"
            path = confined_path(scene_dir, rel, index_path, key=key)
            if not path.is_file():
                raise DataFormatError(index_path, f"{where}: image {rel!r} not found", key=key)
            width, height, mode = image_size(path)
            if (width, height) != (K.width, K.height):
                raise DataFormatError(
                    path,
                    f"{kind} image is {width}x{height}, but frame {frame.frame_id}'s intrinsics "
                    f"say {K.width}x{K.height}",
                )
            if kind != "color" and mode not in SIXTEEN_BIT_MODES:
                raise DataFormatError(
                    path, f"{kind} image must be a 16-bit single-channel PNG, got mode {mode}"
                )


def frame_image_path(scene: Scene, frame: Frame, kind: str) -> Path | None:
    """Path of a frame's "color", "depth" or "instance" image (inside the scene folder), or None."""
    rel = {"color": frame.color_path, "depth": frame.depth_path, "instance": frame.instance_path}[
        kind
    ]
    if not rel:
        return None
    if scene.root is None:
        raise ValueError(f"scene {scene.name!r} has no root folder")
    return confined_path(
        scene.root, rel, Path(scene.root) / "frames" / "index.parquet", f"{kind}_path"
    )


def read_frame_images(scene: Scene, frame: Frame) -> tuple[np.ndarray | None, np.ndarray | None]:
    """A frame's depth ((H, W) float32 metres, 0 = no measurement) and instance mask ((H, W)
    int32 ids, -1 = none) from its scene folder; None for each the frame does not have."""
    depth = instance = None
    if frame.depth_path and scene.root is not None:
        depth = images.read_depth(frame_image_path(scene, frame, "depth"), scene.depth_scale)
    if frame.instance_path and scene.root is not None:
        instance = images.read_instance(frame_image_path(scene, frame, "instance"))
    return depth, instance


# Without a mesh, what an RGB-D sensor measures (metres); with one, a median depth beyond ten
# times the mesh's extent or below a thousandth of it means a wrong depth_scale (mm against m).
SENSOR_DEPTH_RANGE = (0.02, 100.0)


def plausible_depth_range(scene: Scene) -> tuple[float, float]:
    """The median depths (metres) a frame of ``scene`` can have: from its mesh's extent (the
    bounding box's diagonal) when it has one, else an RGB-D sensor's range."""
    if scene.mesh is None or not scene.mesh.n_vertices:
        return SENSOR_DEPTH_RANGE
    extent = max(float(np.linalg.norm(np.ptp(scene.mesh.vertices, axis=0))), 1.0)
    return extent / 1000.0, 10.0 * extent


def check_depth_units(scene: Scene, frame: Frame, depth: np.ndarray) -> None:
    """Refuse a depth image whose median measured depth (metres, by the scene's
    ``depth_scale``) the scene cannot hold (``plausible_depth_range``), naming scene.json's
    key and the likely cause."""
    valid = depth[np.isfinite(depth) & (depth > 0)]
    if not len(valid):
        return
    median = float(np.median(valid))
    low, high = plausible_depth_range(scene)
    if not low <= median <= high:
        within = (
            "the mesh allows"
            if scene.mesh is not None and scene.mesh.n_vertices
            else "an RGB-D sensor measures"
        )
        where = (scene.root / "scene.json") if scene.root is not None else scene.name
        raise DataFormatError(where, f"frame {frame.frame_id}'s median depth is {median:g} m with depth_scale "
                              f"{scene.depth_scale:g} units per metre; {within} {low:g}-{high:g} m "
                              "(is depth_scale off by 1000?)", key="depth_scale")  # fmt: skip


def first_depth_checked(scene: Scene) -> None:
    """``check_depth_units`` on the scene's first valid frame with a depth image (read from
    its folder): a stage that reads depth checks its units once before the work."""
    for frame in scene.frames:
        if frame.valid and frame.depth_path and scene.root is not None:
            depth, _ = read_frame_images(scene, frame)
            check_depth_units(scene, frame, depth)
            return


def read_frame_arrays(scene: Scene, frame: Frame) -> dict[str, np.ndarray]:
    """Every image a frame has, by kind: "color" (H, W, 3) uint8 RGB, "depth" (H, W) metres,
    "instance" (H, W) ids (for recordings and previews)."""
    out = {}
    if scene.root is None:
        return out
    if frame.color_path:
        out["color"] = images.read_color(frame_image_path(scene, frame, "color"))
    depth, instance = read_frame_images(scene, frame)
    if depth is not None:
        out["depth"] = depth
    if instance is not None:
        out["instance"] = instance
    return out


MEDIA_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}


def read_frame_media(
    scene: Scene, frame: Frame, kinds: tuple[str, ...] = ("color", "depth", "instance")
) -> dict:
    """A frame's images for a recording (``viz.log_images`` arguments), those of ``kinds``
    only: the colour file's bytes with its media type (``rgb_encoded``), the depth PNG's
    bytes (``depth_encoded``) with ``depth_scale``, and the instance mask decoded
    (``instance``, (H, W) ids)."""
    out: dict = {"depth_scale": scene.depth_scale}
    if scene.root is None:
        return out
    if frame.color_path and "color" in kinds:
        path = frame_image_path(scene, frame, "color")
        out["rgb_encoded"] = (path.read_bytes(), MEDIA_TYPES.get(path.suffix.lower(), "image/png"))
    if frame.depth_path and "depth" in kinds:
        out["depth_encoded"] = frame_image_path(scene, frame, "depth").read_bytes()
    if frame.instance_path and "instance" in kinds:
        out["instance"] = images.read_instance(frame_image_path(scene, frame, "instance"))
    return out
