"""Frame images on disk: colour (8-bit RGB PNG/JPEG), depth (16-bit PNG, ``depth_scale`` units
per metre, 0 = no measurement) and instance masks (16-bit PNG holding instance_id + 1, so 0
is "no instance"; read back as int32 with -1 for none)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np

from workbench.dataio.atomic import atomic_file
from workbench.dataio.errors import DataFormatError


def _imread(path: Path, flags: int) -> np.ndarray:

    if not path.is_file():
        raise DataFormatError(path, "image file not found")
    image = cv2.imread(str(path), flags)
    if image is None:
        raise DataFormatError(path, "cannot decode image (truncated or not an image)")
    return image


def _imwrite(path: Path, image: np.ndarray) -> None:

    with atomic_file(path) as tmp:
        ok, buffer = cv2.imencode(path.suffix or ".png", image)
        if not ok:
            raise DataFormatError(path, "OpenCV could not encode the image")
        tmp.write_bytes(buffer.tobytes())


def check_distinct_images(paths) -> None:
    """Refuse the same image given twice (by path or as a byte-identical copy): each view of
    a calibration or a reconstruction must be a view of its own. ValueError naming both."""
    seen: dict[str, Path] = {}
    for path in map(Path, paths):
        try:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError as error:
            raise DataFormatError(
                path, f"cannot read the image ({error.strerror or error})"
            ) from None
        if digest in seen:
            same = "given twice" if seen[digest].resolve() == path.resolve() else f"the same bytes as {seen[digest]}"  # fmt: skip
            raise ValueError(f"{path}: {same}; every view must be an image of its own")
        seen[digest] = path


def read_color(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB."""

    image = _imread(Path(path), cv2.IMREAD_COLOR)
    return image[:, :, ::-1].copy()


def read_gray(path: str | Path) -> np.ndarray:
    """(H, W) uint8 grey (OpenCV's luminance of a colour file)."""

    return _imread(Path(path), cv2.IMREAD_GRAYSCALE)


def write_color(path: str | Path, rgb: np.ndarray) -> None:
    """Write (H, W, 3) uint8 RGB as PNG / JPEG (by the suffix), atomically."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(
            f"{path}: colour image must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}"
        )
    _imwrite(Path(path), rgb[:, :, ::-1])


def read_depth(path: str | Path, depth_scale: float) -> np.ndarray:
    """(H, W) float32 metres; 0 where the sensor gave no value."""

    raw = _imread(Path(path), cv2.IMREAD_UNCHANGED)
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise DataFormatError(
            path, f"depth must be a 16-bit single-channel PNG, got {raw.dtype} {raw.shape}"
        )
    return (raw.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)


def write_depth(path: str | Path, depth_m: np.ndarray, depth_scale: float) -> None:
    """Write metres as uint16 (rounded to 1 / depth_scale); NaN, inf and <= 0 become 0."""
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"{path}: depth must be (H, W), got {depth.shape}")
    scaled = np.where(np.isfinite(depth) & (depth > 0), np.round(depth * depth_scale), 0)
    if scaled.max(initial=0) > 65535:
        raise ValueError(
            f"{path}: depth {depth[np.isfinite(depth)].max():.3f} m does not fit 16 bits at "
            f"depth_scale {depth_scale}"
        )
    _imwrite(Path(path), scaled.astype(np.uint16))


def read_instance(path: str | Path) -> np.ndarray:
    """(H, W) int32 instance ids, -1 for none."""

    raw = _imread(Path(path), cv2.IMREAD_UNCHANGED)
    if raw.ndim != 2:
        raise DataFormatError(path, f"instance mask must be single-channel, got shape {raw.shape}")
    return raw.astype(np.int32) - 1


def write_instance(path: str | Path, instance_id: np.ndarray) -> None:
    """Write (H, W) instance ids (-1 none, up to 65534) as a 16-bit PNG of id + 1, atomically."""
    ids = np.asarray(instance_id)
    if ids.ndim != 2:
        raise ValueError(f"{path}: instance mask must be (H, W), got {ids.shape}")
    if ids.min(initial=0) < -1 or ids.max(initial=0) > 65534:
        raise ValueError(f"{path}: instance ids must lie in [-1, 65534]")
    _imwrite(Path(path), (ids.astype(np.int64) + 1).astype(np.uint16))
