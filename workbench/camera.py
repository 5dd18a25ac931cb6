"""Camera model, numpy float64, batched over N points (the pose helpers live in
``workbench.transforms`` and are re-exported here).

The model is OpenCV's pinhole camera with the 5-coefficient Brown-Conrady distortion
(k1, k2, p1, p2, k3), the one the coral paper means (its printed tangential terms have
typos). For a point (X, Y, Z) in the camera frame with Z > 0, x = X / Z, y = Y / Z,
r^2 = x^2 + y^2 and

    x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
    y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y
    u = fx x_d + cx,  v = fy y_d + cy.

``project`` agrees with cv2.projectPoints to floating-point rounding. ``undistort_pixels``
inverts the distortion with Newton's method on the analytic Jacobian, iterated until the
re-distorted pixel is within ``tol_px`` of the input; unlike OpenCV's default (a fixed 5
fixed-point iterations) it converges on strong lenses too. Points outside the lens model's
invertible region (past the fold of strong barrel distortion) have no pre-image: they come
back as NaN with a warning, never as a wrong value.

Written by hand because OpenCV offers no batched float64 inverse with a convergence test
and no pose helpers in TUM order; cv2 is the test oracle.
"""

from __future__ import annotations

import functools
import warnings
from typing import Any

import numpy as np

from workbench.structs import Camera, Distortion, Intrinsics
from workbench.transforms import (  # re-exported: the pose helpers' long-standing home
    as_points,
    check_rigid_transform,
    check_rotation,
    compose_poses,
    invert_pose,
    is_rigid_transform,
    is_rotation,
    matrix_to_quat,
    nearest_rotation,
    pose_from_Rt,
    pose_from_tum,
    pose_to_tum,
    quat_to_matrix,
    transform_points,
)

__all__ = [
    "as_points",
    "invert_pose",
    "compose_poses",
    "transform_points",
    "is_rotation",
    "check_rotation",
    "is_rigid_transform",
    "check_rigid_transform",
    "nearest_rotation",
    "quat_to_matrix",
    "matrix_to_quat",
    "pose_from_tum",
    "pose_to_tum",
    "pose_from_Rt",
    "distort_normalized",
    "undistort_normalized",
    "project_camera_points",
    "project",
    "project_to_frames",
    "undistort_pixels",
    "pixel_rays",
    "pixel_centre_rays",
    "pixel_centre_rays_complete",
    "pixel_centre_xy",
    "in_image",
    "boxes_in_view",
]


# --------------------------------------------------------------------------- the image


def in_image(uv: Any, width: int, height: int) -> np.ndarray:
    """(..., 2) pixels -> (...) bool: inside the image.

    Pixel (0, 0) is the centre of the top-left pixel (OpenCV), so the image covers
    [-0.5, width - 0.5) x [-0.5, height - 0.5): a point is inside when it falls on one of the
    width x height pixels (each pixel owns its top and left edges). NaN is outside. The one
    definition of the test every stage uses."""
    uv = np.asarray(uv, np.float64)
    u, v = uv[..., 0], uv[..., 1]
    return (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)


def boxes_in_view(camera: Camera, corners_world: Any) -> np.ndarray:
    """(N, 8, 3) box corners in the world -> (N,) bool: whether part of each box may be in
    the image, the frustum culling test: a box is out of view when all its corners lie
    outside one of the five planes of the image's pinhole frustum (left, right, top and
    bottom edges, and the camera plane). Conservative: a box in view is always True; a box
    just outside near an edge of the frustum can be True too. The frustum is the pinhole
    one, so the camera must have no distortion."""
    if not camera.distortion.is_zero:
        raise ValueError("boxes_in_view: the camera has distortion; the test is for pinhole (rectified) cameras")  # fmt: skip
    corners = np.asarray(corners_world, np.float64)
    if corners.ndim != 3 or corners.shape[1:] != (8, 3):
        raise ValueError(f"boxes_in_view: corners must be (N, 8, 3), got {corners.shape}")
    if not np.all(np.isfinite(corners)):
        raise ValueError("boxes_in_view: corners are not finite")
    T = camera.T_world_from_cam
    points = (corners - T[:3, 3]) @ T[:3, :3]  # in the camera frame
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    K = camera.intrinsics
    # The image covers u in [-0.5, width - 0.5), v in [-0.5, height - 0.5) (``in_image``).
    left, right = (-0.5 - K.cx) / K.fx, (K.width - 0.5 - K.cx) / K.fx
    top, bottom = (-0.5 - K.cy) / K.fy, (K.height - 0.5 - K.cy) / K.fy
    outside = [x < left * z, x > right * z, y < top * z, y > bottom * z, z <= 0]
    return ~np.any([side.all(axis=1) for side in outside], axis=0)


# --------------------------------------------------------------------------- distortion


def distort_normalized(xy: np.ndarray, distortion: Distortion) -> np.ndarray:
    """(N, 2) ideal normalised coordinates -> (N, 2) distorted normalised coordinates."""
    k1, k2, p1, p2, k3 = distortion.coeffs
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    a1 = 2.0 * x * y
    xd = x * radial + p1 * a1 + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * a1
    return np.stack([xd, yd], axis=1)


def _distortion_jacobian(xy: np.ndarray, distortion: Distortion) -> np.ndarray:
    """(N, 2, 2) Jacobian d(x_d, y_d) / d(x, y)."""
    k1, k2, p1, p2, k3 = distortion.coeffs
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r^2
    J = np.empty((len(xy), 2, 2))
    J[:, 0, 0] = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
    J[:, 0, 1] = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    J[:, 1, 0] = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    J[:, 1, 1] = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
    return J


def undistort_normalized(
    xy_distorted: np.ndarray,
    distortion: Distortion,
    tol: float = 1e-13,
    max_iter: int = 50,
    initial: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Invert ``distort_normalized`` by damped Newton iteration.

    Args:
        xy_distorted: (N, 2) distorted normalised coordinates.
        tol: convergence threshold on |distort(x) - x_d| in normalised units.
        initial: (N, 2) starting points (default x_d); a close start saves iterations, the
            convergence test is the same.
    Returns:
        xy (N, 2) ideal normalised coordinates and converged (N,) bool. A point converges only
        on the invertible side of the lens (radial factor and its radial derivative positive,
        det J > 0), so a root beyond a barrel lens' fold is never returned.
    """
    target = np.asarray(xy_distorted, dtype=np.float64)
    xy = target.copy() if initial is None else np.array(initial, dtype=np.float64)
    if distortion.is_zero:
        return xy, np.ones(len(xy), dtype=bool)
    residual = distort_normalized(xy, distortion) - target
    err = np.linalg.norm(residual, axis=1)
    active = err > tol
    for _ in range(max_iter):
        if not active.any():
            break
        idx = np.flatnonzero(active)
        J = _distortion_jacobian(xy[idx], distortion)
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        safe = np.where(np.abs(det) < 1e-300, 1e-300, det)
        rx, ry = residual[idx, 0], residual[idx, 1]
        step = np.stack(
            [
                (J[:, 1, 1] * rx - J[:, 0, 1] * ry) / safe,
                (-J[:, 1, 0] * rx + J[:, 0, 0] * ry) / safe,
            ],
            axis=1,
        )
        # Backtrack: halve the step until the residual does not grow.
        scale = np.ones(len(idx))
        for _ in range(30):
            trial = xy[idx] - scale[:, None] * step
            trial_res = distort_normalized(trial, distortion) - target[idx]
            trial_err = np.linalg.norm(trial_res, axis=1)
            worse = ~(trial_err <= err[idx])
            if not worse.any():
                break
            scale[worse] *= 0.5
        xy[idx] = trial
        residual[idx] = trial_res
        err[idx] = trial_err
        active[idx] = trial_err > tol
    # A root counts only on the lens' invertible side: the radial factor and the radial
    # derivative d(r * radial)/dr both positive, and the 2D Jacobian not folded.
    k1, k2, _, _, k3 = distortion.coeffs
    r2 = np.sum(xy * xy, axis=1)
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    radial_slope = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
    J = _distortion_jacobian(xy, distortion)
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    converged = (
        (err <= tol)
        & (radial > 0)
        & (radial_slope > 0)
        & (det > 0)
        & np.all(np.isfinite(xy), axis=1)
    )
    return xy, converged


# --------------------------------------------------------------------------- projection


def project_camera_points(camera: Camera, points_cam: Any) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) points given in the camera frame.

    Returns:
        uv (N, 2) pixels (NaN where not valid) and valid (N,) bool, False for points behind
        or on the camera plane (Z <= 0).
    """
    points = as_points(points_cam, 3, "points_cam")
    z = points[:, 2]
    valid = z > 0.0
    uv = np.full((len(points), 2), np.nan)
    if valid.any():
        xy = points[valid, :2] / z[valid, None]
        xy_d = distort_normalized(xy, camera.distortion)
        K = camera.intrinsics
        uv[valid, 0] = K.fx * xy_d[:, 0] + K.cx
        uv[valid, 1] = K.fy * xy_d[:, 1] + K.cy
    return uv, valid


def project(camera: Camera, points_world: Any) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) world points to (N, 2) distorted pixels.

    Returns (uv, valid); valid is False for points behind or on the camera plane, whose uv is
    NaN (never a wrapped-around value as cv2.projectPoints gives).
    """
    points = as_points(points_world, 3, "points_world")
    T = camera.T_world_from_cam
    if not np.all(np.isfinite(T)):
        raise ValueError("project: camera pose has non-finite entries (an invalid frame?)")
    R, t = T[:3, :3], T[:3, 3]
    points_cam = (points - t) @ R  # R^T (X - t), row-wise
    return project_camera_points(camera, points_cam)


def project_to_frames(
    T_world_from_cam: np.ndarray, intrinsics, distortion: Distortion, points_world: Any
) -> tuple[np.ndarray, np.ndarray]:
    """Project (P, 3) world points into F cameras of one model at once.

    Args:
        T_world_from_cam: (F, 4, 4) camera poses.
    Returns:
        uv (F, P, 2) pixels (NaN where not valid) and valid (F, P), as ``project`` per camera.
    """
    points = as_points(points_world, 3, "points_world")
    T = np.asarray(T_world_from_cam, dtype=np.float64).reshape(-1, 4, 4)
    if not np.all(np.isfinite(T)):
        raise ValueError("project_to_frames: camera poses have non-finite entries")
    # R^T (X - t) for every camera: (F, P, 3).
    points_cam = np.einsum("fij,fpi->fpj", T[:, :3, :3], points[None] - T[:, None, :3, 3])
    uv, valid = project_camera_points(Camera(intrinsics, distortion), points_cam.reshape(-1, 3))
    return uv.reshape(len(T), len(points), 2), valid.reshape(len(T), len(points))


def undistort_pixels(
    camera: Camera,
    uv: Any,
    tol_px: float = 1e-9,
    max_iter: int = 50,
    initial: np.ndarray | None = None,
) -> np.ndarray:
    """(N, 2) distorted pixels -> (N, 2) ideal normalised image coordinates (x, y) = (X/Z, Y/Z).

    Iterates until re-distorting the result lands within ``tol_px`` pixels of the input.
    Pixels with no pre-image under the lens model come back as NaN, with a RuntimeWarning
    that says how many.
    """
    uv = as_points(uv, 2, "uv")
    K = camera.intrinsics
    xy_d = np.stack([(uv[:, 0] - K.cx) / K.fx, (uv[:, 1] - K.cy) / K.fy], axis=1)
    tol = tol_px / max(K.fx, K.fy)
    xy, converged = undistort_normalized(
        xy_d, camera.distortion, tol=tol, max_iter=max_iter, initial=initial
    )
    if not converged.all():
        n_bad = int((~converged).sum())
        first = uv[np.flatnonzero(~converged)[0]].tolist()
        warnings.warn(
            f"undistort_pixels: {n_bad} of {len(uv)} pixels have no pre-image under the lens "
            f"model (first: {first}); returned as NaN",
            RuntimeWarning,
            stacklevel=2,
        )
        xy[~converged] = np.nan
    return xy


def pixel_rays(camera: Camera, uv: Any, tol_px: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) distorted pixels -> world rays: origins (N, 3) (the camera centre) and unit
    directions (N, 3). Pixels with no pre-image get NaN directions (see undistort_pixels)."""
    xy = undistort_pixels(camera, uv, tol_px=tol_px)
    T = camera.T_world_from_cam
    if not np.all(np.isfinite(T)):
        raise ValueError("pixel_rays: camera pose has non-finite entries (an invalid frame?)")
    d_cam = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    directions = d_cam @ T[:3, :3].T
    origins = np.broadcast_to(T[:3, 3], directions.shape).copy()
    return origins, directions


@functools.lru_cache(maxsize=16)
def pixel_centre_rays(intrinsics: Intrinsics, distortion: Distortion) -> np.ndarray:
    """(H * W, 3) float32 camera-frame ray directions (x, y, 1) through every pixel centre,
    row-major (index v * W + u), undistorted by ``undistort_pixels`` to 1e-9 px; rows of
    pixels with no pre-image under the lens are NaN. Computed once per camera model and
    read-only: stages that cast rays through pixel centres look them up."""
    u, v = np.meshgrid(
        np.arange(intrinsics.width, dtype=np.float64),
        np.arange(intrinsics.height, dtype=np.float64),
    )
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    if distortion.is_zero:
        xy = np.stack(
            [
                (uv[:, 0] - intrinsics.cx) / intrinsics.fx,
                (uv[:, 1] - intrinsics.cy) / intrinsics.fy,
            ],
            axis=1,
        )
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            xy = undistort_pixels(Camera(intrinsics, distortion), uv)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1).astype(np.float32)
    rays[~np.all(np.isfinite(rays), axis=1)] = np.nan
    rays.flags.writeable = False
    return rays


@functools.lru_cache(maxsize=16)
def pixel_centre_xy(intrinsics: Intrinsics, distortion: Distortion) -> np.ndarray:
    """(H * W, 2) float32: the x, y of ``pixel_centre_rays`` (z is 1), contiguous. Ray
    generation gathers from it: two thirds of the memory traffic of the full table."""
    xy = np.ascontiguousarray(pixel_centre_rays(intrinsics, distortion)[:, :2])
    xy.flags.writeable = False
    return xy


@functools.lru_cache(maxsize=16)
def pixel_centre_rays_complete(intrinsics: Intrinsics, distortion: Distortion) -> bool:
    """Whether every pixel centre has a ray (no pixel lies past the lens' fold)."""
    return not bool(np.isnan(pixel_centre_rays(intrinsics, distortion)[:, 0]).any())
