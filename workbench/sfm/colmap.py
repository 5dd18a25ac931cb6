"""COLMAP through pycolmap: the workbench's cameras as pycolmap's, its two-view geometry on
given matches, and a pycolmap Reconstruction as arrays (poses, points) in the workbench's
conventions.

COLMAP puts pixel (0, 0) at the top-left pixel's corner, the workbench (as OpenCV) at its
centre: principal points and keypoints are shifted by 0.5 px crossing over
(``workbench.colmap_cameras`` maps the camera models).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from workbench.colmap_cameras import PIXEL_CENTRE, camera_from_params, params_from_camera
from workbench.structs import Camera
from workbench.transforms import invert_pose


def colmap_camera(camera: Camera):
    """pycolmap.Camera of ``camera`` (``colmap_cameras.params_from_camera``'s model)."""
    import pycolmap  # heavy: loaded on first use, so importing this module stays cheap

    model, params = params_from_camera(camera.intrinsics, camera.distortion)
    K = camera.intrinsics
    return pycolmap.Camera(model=model, width=K.width, height=K.height, params=params)


def reader_options(camera: Camera):
    """pycolmap.ImageReaderOptions that give every image ``camera``'s model and parameters
    (with CameraMode.SINGLE: one fixed, calibrated camera)."""
    import pycolmap  # heavy: loaded on first use, so importing this module stays cheap

    model, params = params_from_camera(camera.intrinsics, camera.distortion)
    options = pycolmap.ImageReaderOptions()
    options.camera_model = model
    options.camera_params = ",".join(f"{v:.17g}" for v in params)
    return options


def camera_from_colmap(camera) -> Camera:
    """The workbench Camera (identity pose) of a pycolmap camera of a supported model."""
    model = camera.model.name
    intrinsics, distortion = camera_from_params(model, camera.width, camera.height, camera.params)
    return Camera(intrinsics, distortion)


def colmap_two_view(
    uv1: np.ndarray, uv2: np.ndarray, camera1: Camera, camera2: Camera, max_error_px: float = 4.0
) -> tuple[np.ndarray, np.ndarray]:
    """COLMAP's calibrated two-view geometry on matched pixels (M, 2) each (workbench
    convention): (T_cam2_from_cam1 (4, 4) with |t| = 1, inliers (M,) bool). Raises ValueError
    when COLMAP finds no calibrated configuration."""
    import pycolmap  # heavy: loaded on first use, so importing this module stays cheap

    options = pycolmap.TwoViewGeometryOptions()
    options.ransac.max_error = float(max_error_px)
    options.compute_relative_pose = True
    matches = np.stack([np.arange(len(uv1)), np.arange(len(uv1))], axis=1).astype(np.uint32)
    geometry = pycolmap.estimate_calibrated_two_view_geometry(
        colmap_camera(camera1), np.asarray(uv1, np.float64) + PIXEL_CENTRE,
        colmap_camera(camera2), np.asarray(uv2, np.float64) + PIXEL_CENTRE,
        matches, options,
    )  # fmt: skip
    if geometry.config != pycolmap.TwoViewGeometryConfiguration.CALIBRATED:
        raise ValueError(f"COLMAP two-view geometry: {geometry.config.name}, not CALIBRATED")
    pose = geometry.cam2_from_cam1.matrix()
    T = np.eye(4)
    T[:3] = pose
    T[:3, 3] /= np.linalg.norm(T[:3, 3])
    inliers = np.zeros(len(uv1), bool)
    inliers[np.asarray(geometry.inlier_matches)[:, 0]] = True
    return T, inliers


def reconstruction_arrays(reconstruction) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A pycolmap Reconstruction as (images, points): images one row per registered image
    (name, camera: a workbench Camera with T_world_from_cam), sorted by name; points one row
    per 3D point (x, y, z, r, g, b, error_px, track_length), sorted by point id."""
    rows = []
    for image in reconstruction.images.values():
        if not image.has_pose:
            continue
        camera = camera_from_colmap(reconstruction.cameras[image.camera_id])
        T_cam_from_world = np.eye(4)
        T_cam_from_world[:3] = image.cam_from_world().matrix()
        T = invert_pose(T_cam_from_world)
        rows.append({"name": image.name, "camera": Camera(camera.intrinsics, camera.distortion, T)})
    images = pd.DataFrame(rows, columns=["name", "camera"]).sort_values("name", ignore_index=True)
    ids = sorted(reconstruction.points3D.keys())
    points = [reconstruction.points3D[i] for i in ids]
    xyz = np.array([p.xyz for p in points], np.float64).reshape(-1, 3)
    rgb = np.array([p.color for p in points], np.uint8).reshape(-1, 3)
    table = pd.DataFrame(
        {
            "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
            "r": rgb[:, 0], "g": rgb[:, 1], "b": rgb[:, 2],
            "error_px": np.array([p.error for p in points], np.float64),
            "track_length": np.array([p.track.length() for p in points], np.int64),
        }
    )  # fmt: skip
    return images, table
