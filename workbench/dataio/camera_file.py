"""Camera files: the workbench's camera.json and OpenCV's calibration YAML.

camera.json holds fx, fy, cx, cy, width, height, k1, k2, p1, p2, k3 (OpenCV's conventions:
pixel (0, 0) the centre of the top-left pixel), the calibration's rms and its per-image
errors; ``read_camera`` reads it, or a YAML file in OpenCV's calibration-sample layout
(camera_matrix, distortion_coefficients, image_width, image_height), back into a Camera.
The YAML is written and parsed by OpenCV's own ``FileStorage``, so OpenCV programs read it
as theirs.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from workbench.dataio.atomic import owned_file
from workbench.dataio.checks import as_dict, as_float, as_int
from workbench.dataio.errors import DataFormatError, read_json
from workbench.structs import Camera, Distortion, Intrinsics

INTRINSIC_KEYS = ("fx", "fy", "cx", "cy")
DISTORTION_KEYS = ("k1", "k2", "p1", "p2", "k3")
WRITTEN_BY = "workbench calibrate"


def _finite_or_none(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def camera_json_text(
    camera: Camera, rms: float | None = None, per_image: pd.DataFrame | None = None, **extra
) -> str:
    """camera.json's text: the camera's keys, ``rms`` and one entry per image (name, found,
    reason, error_px) when given, and ``extra`` keys (for example the board)."""
    K, d = camera.intrinsics, camera.distortion
    data = {"written_by": WRITTEN_BY}
    data.update({key: float(getattr(K, key)) for key in INTRINSIC_KEYS})
    data.update({"width": K.width, "height": K.height})
    data.update({key: float(getattr(d, key)) for key in DISTORTION_KEYS})
    data["rms"] = None if rms is None else float(rms)
    if per_image is not None:
        data["per_image"] = [
            {
                "name": str(row.name),
                "found": bool(row.found),
                "reason": str(row.reason),
                "error_px": _finite_or_none(row.error_px),
            }
            for row in per_image.itertuples(index=False)
        ]
    data.update(extra)
    return json.dumps(data, indent=2) + "\n"


def opencv_yaml_text(
    camera: Camera,
    rms: float,
    per_image: pd.DataFrame,
    board: tuple[int, int],
    square: float,
    flags: int,
) -> str:
    """OpenCV's calibration YAML (the layout of its calibration sample's output, as
    left_intrinsics.yml) for the images of ``per_image`` that were used."""

    used = per_image[per_image["found"]]
    storage = cv2.FileStorage(
        "", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML
    )
    storage.write("written_by", WRITTEN_BY)
    storage.write("nframes", len(used))
    storage.write("image_width", camera.intrinsics.width)
    storage.write("image_height", camera.intrinsics.height)
    storage.write("board_width", int(board[0]))
    storage.write("board_height", int(board[1]))
    storage.write("square_size", float(square))
    storage.write("flags", int(flags))
    storage.write("camera_matrix", camera.intrinsics.K)
    storage.write("distortion_coefficients", camera.distortion.coeffs.reshape(5, 1))
    storage.write("avg_reprojection_error", float(rms))
    storage.write("per_view_reprojection_errors", used["error_px"].to_numpy(np.float64)[:, None])
    columns = [f"rvec{k}" for k in range(3)] + [f"tvec{k}" for k in range(3)]
    storage.write("extrinsic_parameters", used[columns].to_numpy(np.float64))
    return storage.releaseAndGetString()


def is_camera_file(path: str | Path) -> bool:
    """True when ``path`` is a camera.json or YAML file ``workbench calibrate`` wrote."""
    try:
        path = Path(path)
        if path.stat().st_size > 16 << 20:
            return False
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return False
    if text.startswith("%YAML"):  # OpenCV quotes the value in some versions, not in others
        lines = {line.strip() for line in text.splitlines()[:4]}
        return bool(lines & {f"written_by: {WRITTEN_BY}", f'written_by: "{WRITTEN_BY}"'})
    try:
        data = json.loads(text)
    except ValueError:
        return False
    return isinstance(data, dict) and data.get("written_by") == WRITTEN_BY


def _camera_from_json(path: Path) -> Camera:
    data = as_dict(path, read_json(path))
    missing = [k for k in (*INTRINSIC_KEYS, "width", "height") if k not in data]
    if missing:
        raise DataFormatError(path, f"missing key(s) {', '.join(missing)} of a camera")
    values = {k: as_float(path, data[k], key=k) for k in INTRINSIC_KEYS}
    size = {k: as_int(path, data[k], key=k, minimum=1) for k in ("width", "height")}
    dist = {k: as_float(path, data.get(k, 0.0), key=k) for k in DISTORTION_KEYS}
    for key in ("fx", "fy"):
        if values[key] <= 0:
            raise DataFormatError(path, f"focal length must be > 0, got {values[key]}", key=key)
    return Camera(Intrinsics(**values, **size), Distortion(**dist))


def _yaml_matrix(storage, path: Path, key: str, shapes) -> np.ndarray:
    node = storage.getNode(key)
    if node.empty():
        raise DataFormatError(path, "missing", key=key)
    matrix = node.mat()
    if matrix is None:
        raise DataFormatError(path, "expected an !!opencv-matrix", key=key)
    matrix = np.asarray(matrix, np.float64)
    if matrix.size not in shapes:
        raise DataFormatError(path, f"unexpected size {matrix.shape}", key=key)
    if not np.all(np.isfinite(matrix)):
        raise DataFormatError(path, "holds a value that is not finite", key=key)
    return matrix


def _camera_from_yaml(path: Path) -> Camera:

    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as err:  # OpenCV's parser errors surface as either
        raise DataFormatError(path, "not a readable OpenCV YAML file") from err
    try:
        if not storage.isOpened():
            raise DataFormatError(path, "not a readable OpenCV YAML file")
        K = _yaml_matrix(storage, path, "camera_matrix", (9,)).reshape(3, 3)
        dist = _yaml_matrix(storage, path, "distortion_coefficients", (4, 5, 8, 12, 14))
        size = {}
        for key, name in (("image_width", "width"), ("image_height", "height")):
            node = storage.getNode(key)
            if node.empty() or not node.isInt():
                raise DataFormatError(path, "missing or not an integer", key=key)
            size[name] = as_int(path, int(node.real()), key=key, minimum=1)
    finally:
        storage.release()
    coeffs = dist.ravel()
    if np.any(coeffs[5:] != 0):
        raise DataFormatError(
            path,
            f"{len(coeffs)} coefficients with k4.. set; the workbench's model has 5 "
            "(k1, k2, p1, p2, k3)",
            key="distortion_coefficients",
        )
    try:
        intrinsics = Intrinsics.from_K(K, size["width"], size["height"])
    except ValueError as err:
        raise DataFormatError(path, str(err), key="camera_matrix") from err
    padded = np.zeros(5)
    padded[: min(5, len(coeffs))] = coeffs[:5]
    return Camera(intrinsics, Distortion.from_coeffs(padded))


def read_camera(path: str | Path) -> Camera:
    """The camera (identity pose) in a camera.json or an OpenCV YAML file (.yml / .yaml)."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, "camera file not found")
    if path.suffix.lower() in (".yml", ".yaml"):
        return _camera_from_yaml(path)
    return _camera_from_json(path)


def write_calibration(out: str | Path, yaml_path: str | Path, result, config, inputs=()) -> None:
    """A calibration (``sfm.calibrate.Calibration`` of a ``ChessboardConfig``) as camera.json
    at ``out`` and OpenCV's YAML at ``yaml_path``, each owned and atomic."""
    board = {"cols": config.cols, "rows": config.rows, "square": config.square, "flags": config.flags}  # fmt: skip
    with owned_file(out, inputs, is_camera_file, "--out", "camera file") as tmp:
        tmp.write_text(camera_json_text(result.camera, result.rms, result.per_image, board=board))
    yaml_text = opencv_yaml_text(
        result.camera, result.rms, result.per_image, config.pattern, config.square, config.flags
    )
    with owned_file(yaml_path, inputs, is_camera_file, "--yaml", "camera file") as tmp:
        tmp.write_text(yaml_text)
