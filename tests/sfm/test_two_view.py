"""The two-view pipeline's steps against closed forms: exact projections give back the
pose and the points, each point filter drops what it names, Delaunay faces as built.

Cost: under 1 s on one test worker."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench.camera import project_camera_points
from workbench.evaluate.poses import relative_pose_error
from workbench.sfm.meshing import delaunay_faces
from workbench.sfm.two_view import (
    TwoViewConfig,
    detect_features,
    filter_points,
    match_features,
    preprocess,
    reconstruct_two_view,
    relative_pose,
    triangulate,
)
from workbench.structs import Camera, Distortion, Intrinsics
from workbench.transforms import pose_from_Rt

CAMERA = Camera(
    Intrinsics(520.0, 515.0, 321.3, 238.7, 640, 480), Distortion(-0.21, 0.05, 0.001, -0.0007, 0.01)
)


def scene_points(rng, n=300):
    """Points in front of camera 1 (2 to 6 m) that camera 2 sees too, and the relative pose."""
    points = np.column_stack(
        [rng.uniform(-1.5, 1.5, n), rng.uniform(-1, 1, n), rng.uniform(2, 6, n)]
    )
    R = Rotation.from_euler("xyz", [2.0, -8.0, 1.5], degrees=True).as_matrix()
    t = np.array([0.6, 0.05, 0.1])
    return points, pose_from_Rt(R, t)


def observe(points, T):
    uv1, ok1 = project_camera_points(CAMERA, points)
    uv2, ok2 = project_camera_points(CAMERA, points @ T[:3, :3].T + T[:3, 3])
    assert ok1.all() and ok2.all()
    return uv1, uv2


# Through the five-point solver exact data give the pose to ~1e-5 degrees (USAC's final
# fit is iterative); through E = K^T F K only to ~1e-3 degrees: OpenCV's F comes from a
# fit in pixel units, whose errors E = K^T F K carries into the pose.
@pytest.mark.parametrize(
    "essential, degrees, metres", [("direct", 1e-4, 1e-4), ("fundamental", 1e-2, 1e-3)]
)
def test_exact_projections_give_back_the_pose_and_the_points(rng, essential, degrees, metres):
    points, T = scene_points(rng)
    uv1, uv2 = observe(points, T)
    config = TwoViewConfig(essential=essential, ransac_px=0.5)
    T_est, ransac, inliers = relative_pose(uv1, uv2, CAMERA, CAMERA, config)
    assert inliers.all() and ransac.all()
    rotation, direction = relative_pose_error(T_est, T)
    assert rotation < degrees and direction < degrees
    scale = np.linalg.norm(T[:3, 3])
    T_scaled = T_est.copy()
    T_scaled[:3, 3] *= scale
    recovered = triangulate(uv1, uv2, CAMERA, CAMERA, T_scaled)
    np.testing.assert_allclose(recovered, points, atol=metres)


def test_outlier_matches_are_not_inliers(rng):
    points, T = scene_points(rng)
    uv1, uv2 = observe(points, T)
    wrong = rng.permutation(len(uv2))[:60]
    uv2 = uv2.copy()
    uv2[wrong] = rng.uniform([0, 0], [639, 479], (60, 2))
    T_est, _, inliers = relative_pose(uv1, uv2, CAMERA, CAMERA, TwoViewConfig(ransac_px=0.5))
    assert relative_pose_error(T_est, T)[0] < 1e-2
    # a random pixel may fall on its epipolar line by chance; nearly all must be rejected
    assert inliers[wrong].sum() <= 3
    assert inliers[np.setdiff1d(np.arange(len(uv1)), wrong)].mean() > 0.99


def test_each_point_filter_drops_what_it_names(rng):
    points, T = scene_points(rng, 200)
    uv1, uv2 = observe(points, T)
    points = points.copy()
    uv2 = uv2.copy()
    points[0] = [0.0, 0.0, -3.0]  # behind camera 1
    uv2[1] += [6.0, 0.0]  # its match is 6 px off in view 2
    points[2] = [40.0, 30.0, 60.0]  # far from every other point; projects where it is seen
    uv1[2], _ = project_camera_points(CAMERA, points[2:3])
    uv2[2], _ = project_camera_points(CAMERA, points[2:3] @ T[:3, :3].T + T[:3, 3])
    reasons, errors = filter_points(points, uv1, uv2, CAMERA, CAMERA, T, TwoViewConfig())
    assert reasons[0] == "behind camera"
    assert reasons[1] == "reprojection" and errors[1] == pytest.approx(6.0, abs=1e-6)
    assert reasons[2] == "isolated"
    assert (reasons[3:] == "").all()
    assert errors[3:].max() < 1e-6


def test_delaunay_faces_of_a_square_and_the_long_edge_cut():
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    flat = np.column_stack([uv, np.full(4, 5.0)])
    faces = delaunay_faces(uv, flat, max_edge_factor=0)
    assert faces.shape == (2, 3)
    # oriented towards the camera at the origin: normals point back along -z
    a, b, c = (flat[faces[:, k]] for k in range(3))
    assert (np.cross(b - a, c - a)[:, 2] < 0).all()
    # a far vertex: the triangles that reach it are cut
    uv5 = np.vstack([uv, [[2, 0.5]]])
    points5 = np.vstack([flat, [[2, 0.5, 50.0]]])
    faces5 = delaunay_faces(uv5, points5, max_edge_factor=2.0)
    assert len(faces5) == 2 and 4 not in faces5
    assert delaunay_faces(uv[:2], flat[:2]).shape == (0, 3)
    assert delaunay_faces(np.array([[0, 0], [1, 1], [2, 2]], float), np.zeros((3, 3))).shape == (
        0,
        3,
    )


def test_detected_features_are_matched_across_a_shifted_image(rng):
    import cv2

    noise = cv2.GaussianBlur(rng.random((240, 320)).astype(np.float32), (0, 0), 2.0)
    image = np.rint((noise - noise.min()) / np.ptp(noise) * 255).astype(np.uint8)
    shifted = np.roll(image, (3, 7), axis=(0, 1))
    config = TwoViewConfig()
    kp1, d1 = detect_features(preprocess(image, config), config)
    kp2, d2 = detect_features(preprocess(shifted, config), config)
    matches = match_features(d1, d2, config)
    assert len(matches) > 0.5 * min(len(kp1), len(kp2)) > 500
    offsets = kp2[matches[:, 1]] - kp1[matches[:, 0]]
    assert np.mean(np.all(np.abs(offsets - [7, 3]) < 1.0, axis=1)) > 0.99
    # same config, same matches
    np.testing.assert_array_equal(matches, match_features(d1, d2, config))


def test_filters_and_config_checks():
    image = np.zeros((20, 30, 3), np.uint8)
    image[:, 15:] = 200
    assert preprocess(image, TwoViewConfig(median_kernel=9, gaussian_kernel=5)).shape == (20, 30)
    for bad in (
        {"median_kernel": 4}, {"gaussian_kernel": 1}, {"detector": "harris"},
        {"descriptor": "brief"}, {"essential": "svd"}, {"ratio": 0}, {"ransac_px": 0},
    ):  # fmt: skip
        with pytest.raises(ValueError, match="TwoViewConfig"):
            TwoViewConfig(**bad)
    paper = TwoViewConfig.paper()
    assert (paper.median_kernel, paper.gaussian_kernel, paper.essential) == (9, 5, "fundamental")


def test_blank_images_fail_with_the_counts():
    blank = np.full((480, 640), 90, np.uint8)
    with pytest.raises(ValueError, match="0 matches between 0 and 0 features"):
        reconstruct_two_view(blank, blank, CAMERA)
    with pytest.raises(ValueError, match="camera is 640x480"):
        reconstruct_two_view(blank[:100], blank, CAMERA)
