"""PnP localisation against closed forms: exact projections give back the pose, outliers
are rejected, and every refusal says why.

Cost: under 1 s on one test worker."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.helpers import random_rotation
from workbench.camera import project
from workbench.pose.pnp import (
    NO_RANSAC_POSE,
    TOO_FEW_INLIERS,
    PnPConfig,
    localize_camera,
    object_in_camera,
    solve_pnp,
)
from workbench.structs import Box3D, Camera, Distortion, Intrinsics
from workbench.transforms import invert_pose, pose_from_Rt

INTRINSICS = Intrinsics(600.0, 605.0, 322.0, 238.0, 640, 480)
LENS = Distortion(-0.25, 0.08, 0.001, -0.0005, -0.01)


def room(rng, n_boxes=3):
    """Boxes a few metres in front of a camera looking along +y, and that camera."""
    boxes = [
        Box3D(
            rng.uniform([-1.5, 3.0, -0.5], [1.5, 5.0, 0.5]),
            rng.uniform(0.3, 1.0, 3),
            random_rotation(rng),
        )
        for _ in range(n_boxes)
    ]
    R = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # x right, y down = -z, z forward = +y
    R = R @ Rotation.from_euler("xyz", rng.uniform(-8, 8, 3), degrees=True).as_matrix()
    camera = Camera(
        INTRINSICS, LENS, pose_from_Rt(R, rng.uniform([-0.3, -0.5, -0.2], [0.3, 0.0, 0.2]))
    )
    return boxes, camera


def keypoints_of(boxes, camera):
    uv, valid = project(camera, np.concatenate([b.control_points() for b in boxes]))
    assert valid.all()
    return uv.reshape(len(boxes), 9, 2)


@pytest.mark.parametrize("n_boxes", [1, 3])
def test_exact_projections_give_back_the_pose(rng, n_boxes):
    for _ in range(5):
        boxes, camera = room(rng, n_boxes)
        pose = localize_camera(boxes, keypoints_of(boxes, camera), camera)
        assert pose.status == "" and pose.n_inliers == 9 * n_boxes and pose.n_objects == n_boxes
        np.testing.assert_allclose(pose.T_world_from_cam, camera.T_world_from_cam, atol=1e-6)
        assert pose.error_px < 1e-6


def test_outliers_are_rejected_and_the_pose_survives(rng):
    boxes, camera = room(rng, 3)
    keypoints = keypoints_of(boxes, camera)
    keypoints[0, 2] += [60.0, -45.0]  # two badly predicted corners
    keypoints[2, 5] += [-80.0, 30.0]
    keypoints[1, 1] = np.nan  # one point not predicted
    pose = localize_camera(boxes, keypoints, camera)
    assert pose.status == "" and pose.n_points == 26 and pose.n_inliers == 24
    np.testing.assert_allclose(pose.T_world_from_cam, camera.T_world_from_cam, atol=1e-6)
    result = solve_pnp(
        np.concatenate([b.control_points() for b in boxes]), keypoints.reshape(-1, 2), camera
    )
    assert not result.inliers[[2, 9 + 1, 18 + 5]].any()


def test_refusals_say_why(rng):
    boxes, camera = room(rng, 1)
    keypoints = keypoints_of(boxes, camera)
    few = keypoints.copy()
    few[0, 5:] = np.nan
    assert localize_camera(boxes, few, camera).status == "too few points (5 < 6)"
    assert localize_camera([], np.zeros((0, 9, 2)), camera).status == "too few points (0 objects)"
    scrambled = rng.uniform([0, 0], [640, 480], (1, 9, 2))
    pose = localize_camera(boxes, scrambled, camera, PnPConfig(reprojection_px=1.0))
    assert pose.T_world_from_cam is None
    assert pose.status == NO_RANSAC_POSE or pose.status.startswith(TOO_FEW_INLIERS)
    with pytest.raises(ValueError, match=r"keypoints must be \(1, 9, 2\)"):
        localize_camera(boxes, keypoints[:, :8], camera)
    with pytest.raises(ValueError, match="min_points must be >= 4"):
        PnPConfig(min_points=3)


def test_without_ransac_and_the_object_in_camera_pose(rng):
    boxes, camera = room(rng, 2)
    pose = localize_camera(boxes, keypoints_of(boxes, camera), camera, PnPConfig(ransac=False))
    np.testing.assert_allclose(pose.T_world_from_cam, camera.T_world_from_cam, atol=1e-6)
    T = object_in_camera(boxes[0], camera.T_world_from_cam)
    # the box's centre and a corner, mapped from the box frame into the camera
    corner = 0.5 * boxes[0].size * [-1, -1, -1]
    in_camera = invert_pose(camera.T_world_from_cam) @ np.append(boxes[0].corners()[0], 1.0)
    np.testing.assert_allclose(T @ np.append(corner, 1.0), in_camera, atol=1e-12)


def test_the_final_pose_is_least_squares_over_all_its_inliers(rng):
    """Noisy points and outliers: the pose returned is OpenCV's LM fixed point over exactly
    the inliers it reports (refining once more over them moves nothing)."""
    import cv2

    for _ in range(5):
        boxes, camera = room(rng, 3)
        keypoints = keypoints_of(boxes, camera) + rng.normal(0, 5.0, (3, 9, 2))
        keypoints[0, :3] += rng.uniform(30, 60, (3, 2))
        X = np.concatenate([b.control_points() for b in boxes])
        uv = keypoints.reshape(-1, 2)
        result = solve_pnp(X, uv, camera, PnPConfig(iterations=20))
        assert result.ok
        T = result.T_cam_from_points
        rvec, tvec = cv2.Rodrigues(T[:3, :3])[0], T[:3, 3].copy()
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-15)
        K, dist = camera.intrinsics.K, camera.distortion.coeffs
        again_r, again_t = cv2.solvePnPRefineLM(
            X[result.inliers], uv[result.inliers], K, dist, rvec, tvec, criteria
        )
        np.testing.assert_allclose(np.ravel(again_t), T[:3, 3], atol=1e-6)
        np.testing.assert_allclose(np.ravel(again_r), np.ravel(rvec), atol=1e-6)
