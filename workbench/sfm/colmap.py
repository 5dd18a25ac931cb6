"""COLMAP through pycolmap: the workbench's cameras as pycolmap's, its two-view geometry on
given matches, and a pycolmap Reconstruction as arrays (poses, points) in the workbench's
conventions.

COLMAP puts pixel (0, 0) at the top-left pixel's corner, the workbench (as OpenCV) at its
centre: principal points and keypoints are shifted by 0.5 px crossing over. Its OPENCV
camera model is the workbench's with k3 = 0; a camera with k3 != 0 goes over as
FULL_OPENCV (the rational model) with k4 = k5 = k6 = 0, which is the same model.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from workbench.structs import Camera, Distortion, Intrinsics
from workbench.transforms import invert_pose

PIXEL_CENTRE = 0.5  # workbench pixel + 0.5 = COLMAP pixel


def colmap_camera(camera: Camera):
    """pycolmap.Camera of ``camera``: PINHOLE without distortion, OPENCV when k3 = 0,
    otherwise FULL_OPENCV with k4 = k5 = k6 = 0."""
    import pycolmap  # heavy: loaded on first use, so importing this module stays cheap

    K, d = camera.intrinsics, camera.distortion
    cx, cy = K.cx + PIXEL_CENTRE, K.cy + PIXEL_CENTRE
    if d.is_zero:
        return pycolmap.Camera(
            model="PINHOLE", width=K.width, height=K.height, params=[K.fx, K.fy, cx, cy]
        )
    params = [K.fx, K.fy, cx, cy, d.k1, d.k2, d.p1, d.p2]
    if d.k3 != 0:
        params = params + [d.k3, 0.0, 0.0, 0.0]
        return pycolmap.Camera(model="FULL_OPENCV", width=K.width, height=K.height, params=params)
    return pycolmap.Camera(model="OPENCV", width=K.width, height=K.height, params=params)


def camera_from_colmap(camera) -> Camera:
    """The workbench Camera (identity pose) of a pycolmap camera of a supported model."""
    model = camera.model.name
    p = np.asarray(camera.params, np.float64)
    if model == "SIMPLE_PINHOLE":
        (f, cx, cy), dist = p, Distortion()
        fx = fy = f
    elif model == "PINHOLE":
        (fx, fy, cx, cy), dist = p, Distortion()
    elif model == "SIMPLE_RADIAL":
        f, cx, cy, k = p
        fx = fy = f
        dist = Distortion(k1=k)
    elif model == "RADIAL":
        f, cx, cy, k1, k2 = p
        fx = fy = f
        dist = Distortion(k1=k1, k2=k2)
    elif model == "OPENCV":
        fx, fy, cx, cy, k1, k2, p1, p2 = p
        dist = Distortion(k1, k2, p1, p2)
    elif model == "FULL_OPENCV" and not np.any(p[9:]):
        fx, fy, cx, cy, k1, k2, p1, p2, k3 = p[:9]
        dist = Distortion(k1, k2, p1, p2, k3)
    else:
        raise ValueError(
            f"camera_from_colmap: model {model} (with these parameters) has no OpenCV 5-coefficient form"
        )
    intrinsics = Intrinsics(
        fx, fy, cx - PIXEL_CENTRE, cy - PIXEL_CENTRE, camera.width, camera.height
    )
    return Camera(intrinsics, dist)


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
