"""One object's 9 predicted points made those of a box: the cuboid (pose and size, in the
camera's frame) whose projection under the frame's calibrated camera lies closest to the
points in least squares, and its projected points in their place.

Why: a keypoint network predicts each of the 9 points (8 corners, then the centre;
``structs.CORNER_SIGNS``) on its own, so its 18 numbers need not be the projection of any
box, while every labelled object's are, exactly: a box seen by a pinhole camera has 9
degrees of freedom (3 of rotation, 3 of position, 3 of size), of which the projection sees 8
(a box twice the size twice as far projects the same). The closest box's projection is the
maximum-likelihood estimate of the points under independent Gaussian pixel noise. With each
point's expected error (``point_sigma``: the localisation passes the crop stage's measured
validation error of that point for that class), each distance is divided by it, the
maximum-likelihood box when the noise differs from point to point: the points a network
places worst (a bed's top corners at its foot, which stand in the air above the mattress)
then follow the others most.

The fit: the box starts from OpenCV's SQPnP pose of a unit cube (``cv2.solvePnP``, with the
camera's distortion), then scipy's Levenberg-Marquardt (``scipy.optimize.least_squares``)
moves its rotation vector, its centre and its size, whose logarithms sum to that of the
start (the projection's one unseen degree of freedom held fixed). Written here: only the
parametrisation, the residual and its forward-difference Jacobian (scipy's own steps, the 8
moved boxes projected in one vectorised call rather than 8); both solvers are the
libraries'. A fit with a point on or behind the camera plane, or not finite, is refused
(None): the caller keeps the network's points.

``fit_predictions`` fits every prediction of a frame, keeping the network's points beside.

Shapes: points (9, 2) distorted frame pixels, pixel centres at integers (the workbench
convention); the camera's pose is ignored.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from workbench.camera import project_camera_points
from workbench.structs import CORNER_SIGNS, Camera

N_POINTS = 9
# The 9 control points of a box of unit size centred at its origin: 8 corners, the centre.
UNIT_POINTS = np.vstack([0.5 * CORNER_SIGNS, np.zeros((1, 3))])
# Depths under which a point counts as on the camera plane during the fit.
MIN_DEPTH = 1e-6


@dataclass(frozen=True)
class BoxFit:
    """The box fitted to one object's points: ``points`` (9, 2) its projection (pixels),
    ``R`` (3, 3) and ``center`` (3,) its pose in the camera's frame and ``size`` (3,) its
    sides, both up to the one scale the projection does not see, and ``rms_px`` the root
    mean square distance from the network's points to ``points`` (unweighted)."""

    points: np.ndarray
    R: np.ndarray
    center: np.ndarray
    size: np.ndarray
    rms_px: float


def _box_points_cam(x: np.ndarray) -> np.ndarray:
    """(B, 8) boxes x = (rotation vector, centre, two log sides) -> (B, 9, 3) camera-frame
    points; the third log side makes the three sum to 0 (the held scale)."""
    log_size = np.stack([x[:, 6], x[:, 7], -x[:, 6] - x[:, 7]], axis=1)
    R = Rotation.from_rotvec(x[:, :3]).as_matrix()  # (B, 3, 3)
    local = UNIT_POINTS[None] * np.exp(log_size)[:, None, :]  # (B, 9, 3)
    return np.einsum("bij,bkj->bki", R, local) + x[:, None, 3:6]


def _project(camera: Camera, points_cam: np.ndarray) -> np.ndarray:
    """(..., 3) camera-frame points -> (..., 2) distorted pixels, depths held above
    ``MIN_DEPTH`` so the residual stays finite while the solver passes the camera plane."""
    flat = points_cam.reshape(-1, 3).copy()
    flat[:, 2] = np.maximum(flat[:, 2], MIN_DEPTH)
    uv, _ = project_camera_points(camera, flat)
    return uv.reshape(*points_cam.shape[:-1], 2)


# The forward-difference step of the Jacobian, scipy's default for float64.
JACOBIAN_STEP = np.sqrt(np.finfo(np.float64).eps)


def fit_box_points(
    points: np.ndarray, camera: Camera, point_sigma: np.ndarray | None = None
) -> BoxFit | None:
    """The box whose projection under ``camera`` lies closest to the (9, 2) ``points`` in
    least squares, each point's distance divided by its ``point_sigma`` (9,) pixels (its
    expected error; None: the same for all); None when no box in front of the camera is
    found."""
    points = np.asarray(points, np.float64)
    if points.shape != (N_POINTS, 2):
        raise ValueError(f"fit_box_points: points must be (9, 2), got {points.shape}")
    weights = np.ones(N_POINTS)
    if point_sigma is not None:
        point_sigma = np.asarray(point_sigma, np.float64)
        if point_sigma.shape != (N_POINTS,) or not (np.isfinite(point_sigma) & (point_sigma > 0)).all():  # fmt: skip
            raise ValueError(f"fit_box_points: point_sigma must be 9 positive numbers, got {point_sigma}")  # fmt: skip
        weights = 1.0 / point_sigma
    weights = np.repeat(weights, 2)
    if not np.isfinite(points).all():
        return None
    K, dist = camera.intrinsics.K, camera.distortion.coeffs
    ok, rvec, tvec = cv2.solvePnP(UNIT_POINTS, points, K, dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok or not (np.isfinite(rvec).all() and np.isfinite(tvec).all()):
        return None
    start = np.concatenate([rvec.ravel(), tvec.ravel(), np.zeros(2)])
    target = points.ravel()

    def residual(x: np.ndarray) -> np.ndarray:
        return (_project(camera, _box_points_cam(x[None]))[0].ravel() - target) * weights

    def jacobian(x: np.ndarray) -> np.ndarray:
        # scipy's 2-point differences, the 8 steps projected in one call.
        steps = JACOBIAN_STEP * np.maximum(1.0, np.abs(x))
        moved = x[None] + np.diag(steps)
        both = _project(camera, _box_points_cam(np.vstack([x[None], moved]))).reshape(9, -1)
        return ((both[1:] - both[0]) / steps[:, None]).T * weights[:, None]

    x = least_squares(residual, start, jac=jacobian, method="lm").x
    box_cam = _box_points_cam(x[None])[0]
    if not (np.isfinite(x).all() and (box_cam[:, 2] > MIN_DEPTH).all()):
        return None
    projected = _project(camera, box_cam)
    rms = float(np.sqrt(np.mean(np.sum((projected - points) ** 2, axis=1))))
    size = np.exp([x[6], x[7], -x[6] - x[7]])
    return BoxFit(projected, Rotation.from_rotvec(x[:3]).as_matrix(), x[3:6].copy(), size, rms)


def fit_predictions(
    found: list[dict], camera: Camera, point_sigmas: dict[int, np.ndarray] | None = None
) -> list[dict]:
    """One frame's predictions ({"class": index, "points": (9, 2), ...}) with each one's
    points replaced by its fitted box's (``fit_box_points``, weighted by its class's
    ``point_sigmas`` when given), the network's kept as ``network_points``; a prediction
    the fit refuses is left as it is."""
    out = []
    for prediction in found:
        sigma = (point_sigmas or {}).get(int(prediction["class"]))
        fit = fit_box_points(prediction["points"], camera, sigma)
        if fit is None:
            out.append(prediction)
        else:
            out.append({**prediction, "points": fit.points, "network_points": prediction["points"]})
    return out


def moved_px(prediction: dict) -> float:
    """The mean distance (pixels) the box fit moved a prediction's points; NaN when it was
    not fitted."""
    if "network_points" not in prediction:
        return float("nan")
    return float(np.linalg.norm(prediction["points"] - prediction["network_points"], axis=1).mean())
