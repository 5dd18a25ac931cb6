"""Camera poses from 2D-3D correspondences: OpenCV's EPnP inside RANSAC, then
Levenberg-Marquardt refinement on the inliers (``solvePnPRansac`` with SOLVEPNP_EPNP,
``solvePnPRefineLM``), with the camera's lens distortion. This is the localisation
thesis' last step: the 9 control points (8 corners and the centre) of objects whose boxes
are known in the scene, seen in one image, give the camera's pose in the scene.

Written here: the bookkeeping around OpenCV's solver. All seen objects go into one PnP,
and each failure is refused with its reason (too few points, RANSAC without a pose, too
few inliers) instead of a wrong pose. Nothing reads files.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from workbench.camera import project
from workbench.structs import Box3D, Camera
from workbench.transforms import invert_pose, pose_from_Rt

# Why a pose is refused ("" when it is given).
TOO_FEW_POINTS = "too few points"
NO_RANSAC_POSE = "RANSAC found no pose"
TOO_FEW_INLIERS = "too few inliers"


@dataclass(frozen=True)
class PnPConfig:
    """At least ``min_points`` finite correspondences (EPnP needs 4); RANSAC (``ransac``)
    with a ``reprojection_px`` threshold, ``confidence`` and at most ``iterations``,
    seeded by ``seed`` through OpenCV's RNG; a pose needs ``min_inliers``; ``refine`` runs
    LM on the inliers."""

    min_points: int = 6
    ransac: bool = True
    reprojection_px: float = 8.0
    confidence: float = 0.999
    iterations: int = 200
    min_inliers: int = 5
    refine: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.min_points < 4:
            raise ValueError(f"PnPConfig.min_points must be >= 4 (EPnP), got {self.min_points}")
        if not self.reprojection_px > 0:
            raise ValueError(f"PnPConfig.reprojection_px must be > 0, got {self.reprojection_px}")
        if not 0 < self.confidence < 1:
            raise ValueError(f"PnPConfig.confidence must be in (0, 1), got {self.confidence}")
        if self.iterations < 1 or self.min_inliers < 4:
            raise ValueError("PnPConfig: iterations >= 1 and min_inliers >= 4")


@dataclass(frozen=True, eq=False)
class PnPResult:
    """``T_cam_from_points`` (4, 4) maps the 3D points' frame into the camera (None when
    refused); ``inliers`` (N,) bool; ``status`` "" or why the pose was refused, with the
    count; ``error_px`` the mean reprojection error over the inliers (NaN when refused)."""

    T_cam_from_points: np.ndarray | None
    inliers: np.ndarray
    status: str
    error_px: float

    @property
    def ok(self) -> bool:
        return self.status == ""


def solve_pnp(
    points_3d: np.ndarray, points_2d: np.ndarray, camera: Camera, config: PnPConfig | None = None
) -> PnPResult:
    """The pose of ``camera`` (its intrinsics and distortion; its pose is ignored) that
    projects ``points_3d`` (N, 3) onto the distorted pixels ``points_2d`` (N, 2). Rows with
    a non-finite pixel (a point not predicted) are left out and are never inliers."""

    config = config or PnPConfig()
    X = np.asarray(points_3d, np.float64)
    uv = np.asarray(points_2d, np.float64)
    if X.ndim != 2 or X.shape[1] != 3 or uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(
            f"solve_pnp: points_3d (N, 3) and points_2d (N, 2), got {X.shape}, {uv.shape}"
        )
    if len(X) != len(uv):
        raise ValueError(f"solve_pnp: {len(X)} 3D points for {len(uv)} pixels")
    finite = np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(uv), axis=1)
    inliers = np.zeros(len(X), bool)
    n = int(finite.sum())
    if n < config.min_points:
        return PnPResult(None, inliers, f"{TOO_FEW_POINTS} ({n} < {config.min_points})", np.nan)
    index = np.flatnonzero(finite)
    K, dist = camera.intrinsics.K, camera.distortion.coeffs
    objects, pixels = X[index].astype(np.float64), uv[index].astype(np.float64)
    if config.ransac:
        cv2.setRNGSeed(config.seed)
        ok, rvec, tvec, found = cv2.solvePnPRansac(
            objects, pixels, K, dist, iterationsCount=config.iterations,
            reprojectionError=config.reprojection_px, confidence=config.confidence,
            flags=cv2.SOLVEPNP_EPNP,
        )  # fmt: skip
        if not ok or found is None:
            return PnPResult(None, inliers, NO_RANSAC_POSE, np.nan)
        chosen = np.zeros(n, bool)
        chosen[np.asarray(found).ravel()] = True
    else:
        ok, rvec, tvec = cv2.solvePnP(objects, pixels, K, dist, flags=cv2.SOLVEPNP_EPNP)
        if not ok:
            return PnPResult(None, inliers, NO_RANSAC_POSE, np.nan)
        chosen = np.ones(n, bool)
    if chosen.sum() < config.min_inliers:
        status = f"{TOO_FEW_INLIERS} ({int(chosen.sum())} < {config.min_inliers})"
        return PnPResult(None, inliers, status, np.nan)
    if config.refine:
        # LM to convergence (OpenCV's default stops after 20 steps at float precision)
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-15)
        rvec, tvec = cv2.solvePnPRefineLM(
            objects[chosen], pixels[chosen], K, dist, rvec, tvec, criteria
        )
    T = pose_from_Rt(cv2.Rodrigues(rvec)[0], np.ravel(tvec))
    # The inliers after refinement: within the threshold under the final pose.
    projected, valid = project(
        Camera(camera.intrinsics, camera.distortion, invert_pose(T)), objects
    )
    errors = np.where(valid, np.linalg.norm(np.nan_to_num(projected) - pixels, axis=1), np.inf)
    if config.ransac:
        chosen = errors <= config.reprojection_px
    inliers[index[chosen]] = True
    return PnPResult(T, inliers, "", float(np.mean(errors[chosen])) if chosen.any() else np.nan)


@dataclass(frozen=True, eq=False)
class CameraPose:
    """A camera localised against known boxes: T_world_from_cam (None when refused), how
    many objects and points went in, how many points were inliers, the status ("" or why
    refused) and the mean reprojection error of the inliers."""

    T_world_from_cam: np.ndarray | None
    n_objects: int
    n_points: int
    n_inliers: int
    status: str
    error_px: float


def localize_camera(
    boxes: Sequence[Box3D],
    keypoints: np.ndarray,
    camera: Camera,
    config: PnPConfig | None = None,
) -> CameraPose:
    """The camera's pose in the world from objects with known world boxes: ``keypoints``
    (K, 9, 2) the 9 control points of each of the K boxes in the image (the box's corner
    order, then the centre; NaN where not predicted), all in one PnP."""
    keypoints = np.asarray(keypoints, np.float64)
    if keypoints.shape != (len(boxes), 9, 2):
        raise ValueError(
            f"localize_camera: keypoints must be ({len(boxes)}, 9, 2), got {keypoints.shape}"
        )
    if not len(boxes):
        return CameraPose(None, 0, 0, 0, f"{TOO_FEW_POINTS} (0 objects)", np.nan)
    world = np.concatenate([box.control_points() for box in boxes])
    result = solve_pnp(world, keypoints.reshape(-1, 2), camera, config)
    n_points = int(np.all(np.isfinite(keypoints.reshape(-1, 2)), axis=1).sum())
    T = None if result.T_cam_from_points is None else invert_pose(result.T_cam_from_points)
    return CameraPose(
        T, len(boxes), n_points, int(result.inliers.sum()), result.status, result.error_px
    )


def object_in_camera(box: Box3D, T_world_from_cam: np.ndarray) -> np.ndarray:
    """(4, 4) T_cam_from_object of a world box seen from a camera at T_world_from_cam (the
    object frame: the box's centre and axes)."""
    T_world_from_object = pose_from_Rt(box.R, box.center)
    return invert_pose(T_world_from_cam) @ T_world_from_object
