"""The camera model against OpenCV: projection, undistortion run to convergence, rays and their
round trips, and errors; the boxes-in-view test against points sampled in each box.

Cost: about 15 s on one test worker."""

import cv2
import numpy as np
import pytest

from tests.helpers import image_grid_with_corners, random_camera, random_pose
from workbench.camera import (
    boxes_in_view,
    in_image,
    pixel_rays,
    project,
    transform_points,
    undistort_pixels,
)
from workbench.fuse.giou import upright_corners
from workbench.structs import Box3D, Camera, Distortion, Intrinsics

STRONG_BARREL = Distortion(k1=-0.4)


def cv2_project(camera: Camera, points: np.ndarray) -> np.ndarray:
    T = camera.T_cam_from_world
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    uv, _ = cv2.projectPoints(
        points.reshape(-1, 1, 3),
        rvec,
        T[:3, 3].copy(),
        camera.intrinsics.K,
        camera.distortion.coeffs,
    )
    return uv.reshape(-1, 2)


def cv2_undistort(camera: Camera, uv: np.ndarray) -> np.ndarray:
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100000, 1e-14)
    out = cv2.undistortPoints(
        uv.reshape(-1, 1, 2), camera.intrinsics.K, camera.distortion.coeffs, criteria=criteria
    )
    return out.reshape(-1, 2)


def points_in_front(camera: Camera, rng, n=500) -> np.ndarray:
    """World points that land in (and a bit beyond) the image."""
    K = camera.intrinsics
    xy = rng.uniform(-0.6, 0.6, (n, 2)) * [K.width / K.fx, K.height / K.fy]
    z = rng.uniform(0.3, 30.0, n)
    cam = np.column_stack([xy * z[:, None], z])
    return transform_points(camera.T_world_from_cam, cam)


def strong_barrel_camera(rng) -> Camera:
    # 640x480 with f = 700: the image corners sit at r_d = 0.57, inside the invertible region
    # of k1 = -0.4 (its fold is at r_d = 0.609).
    return Camera(Intrinsics(700, 700, 319.5, 239.5, 640, 480), STRONG_BARREL, random_pose(rng))


# ----------------------------------------------------------------------------- projection


@pytest.mark.parametrize("trial", range(40))
def test_project_matches_opencv(trial):
    rng = np.random.default_rng(trial)
    camera = strong_barrel_camera(rng) if trial % 5 == 0 else random_camera(rng)
    points = points_in_front(camera, rng)
    uv, valid = project(camera, points)
    assert valid.all()
    np.testing.assert_allclose(uv, cv2_project(camera, points), rtol=0, atol=1e-9)


def test_project_shapes_and_single_point(rng):
    camera = random_camera(rng)
    uv, valid = project(camera, camera.center + camera.T_world_from_cam[:3, 2])  # 1 m ahead
    assert uv.shape == (1, 2) and valid.shape == (1,) and valid[0]
    K = camera.intrinsics
    np.testing.assert_allclose(uv[0], [K.cx, K.cy], atol=1e-9)
    uv, valid = project(camera, np.zeros((0, 3)))
    assert uv.shape == (0, 2) and valid.shape == (0,)


def test_project_behind_camera_is_invalid_not_wrapped(rng):
    camera = random_camera(rng)
    ahead = camera.T_world_from_cam[:3, 2]
    points = np.stack([camera.center + ahead, camera.center - ahead, camera.center])
    points = np.vstack([points, camera.center + camera.T_world_from_cam[:3, 0]])  # on the plane
    uv, valid = project(camera, points)
    assert valid.tolist() == [True, False, False, False]
    assert np.isnan(uv[1:]).all()


def test_project_errors():
    camera = Camera(Intrinsics(500, 500, 320, 240, 640, 480))
    with pytest.raises(ValueError, match=r"expected shape \(N, 3\)"):
        project(camera, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="row 1 is not finite"):
        project(camera, [[0, 0, 1], [np.nan, 0, 1]])
    bad = Camera(camera.intrinsics, T_world_from_cam=np.full((4, 4), -np.inf))
    with pytest.raises(ValueError, match="non-finite"):
        project(bad, [[0, 0, 1]])


# ----------------------------------------------------------------------------- undistortion


@pytest.mark.parametrize("trial", range(40))
def test_undistort_matches_opencv_run_to_convergence(trial):
    rng = np.random.default_rng(1000 + trial)
    camera = strong_barrel_camera(rng) if trial % 4 == 0 else random_camera(rng)
    uv = image_grid_with_corners(camera, 300, rng)
    ours = undistort_pixels(camera, uv)
    ref = cv2_undistort(camera, uv)
    K = camera.intrinsics
    err_px = np.abs(ours - ref) * [K.fx, K.fy]
    assert err_px.max() < 1e-6


def test_undistort_is_exact_where_opencv_default_is_not(rng):
    camera = strong_barrel_camera(rng)
    K = camera.intrinsics
    corner = np.array([[0.0, 0.0]])
    ours = undistort_pixels(camera, corner)
    # Re-distorting our answer lands on the input pixel.
    T = camera.T_world_from_cam
    world = transform_points(T, np.array([[ours[0, 0], ours[0, 1], 1.0]]))
    back, _ = project(camera, world)
    assert np.abs(back - corner).max() < 1e-9
    # OpenCV's default (5 fixed-point iterations) leaves a visible error there.
    default = cv2.undistortPoints(corner.reshape(-1, 1, 2), K.K, camera.distortion.coeffs).reshape(
        -1, 2
    )
    assert np.abs((default - ours) * K.fx).max() > 0.05


def test_undistort_outside_lens_model_is_nan_with_warning():
    # Past the fold of k1 = -0.4 (r_d > 0.609) no ideal point maps there.
    camera = Camera(Intrinsics(300, 300, 320, 240, 640, 480), STRONG_BARREL)
    with pytest.warns(RuntimeWarning, match="no pre-image"):
        xy = undistort_pixels(camera, [[320, 240], [0, 0]])
    assert np.isfinite(xy[0]).all() and np.isnan(xy[1]).all()


def test_undistort_without_distortion_is_pinhole():
    camera = Camera(Intrinsics(500, 400, 320, 240, 640, 480))
    xy = undistort_pixels(camera, [[820, 640]])
    np.testing.assert_allclose(xy, [[1.0, 1.0]], atol=0)


@pytest.mark.parametrize("trial", range(20))
def test_pixel_ray_pixel_round_trip(trial):
    rng = np.random.default_rng(2000 + trial)
    camera = strong_barrel_camera(rng) if trial % 3 == 0 else random_camera(rng)
    uv = image_grid_with_corners(camera, 300, rng)
    origins, directions = pixel_rays(camera, uv)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(origins, np.broadcast_to(camera.center, origins.shape), atol=0)
    depth = rng.uniform(0.5, 50.0, (len(uv), 1))
    back, valid = project(camera, origins + depth * directions)
    assert valid.all()
    assert np.abs(back - uv).max() < 1e-6


# ----------------------------------------------------------------------------- poses


def test_project_to_frames_equals_project_per_camera(rng):
    from data_recipes.common import look_at
    from workbench.camera import project_to_frames

    intr = Intrinsics(400, 410, 319.5, 239.5, 640, 480)
    dist = Distortion(-0.2, 0.05, 0.001, -0.001, 0.0)
    poses = np.stack([look_at(rng.uniform(-5, 5, 3) + [0, 0, 6], [0, 0, 0]) for _ in range(7)])
    points = rng.uniform(-2, 2, (50, 3))
    uv, valid = project_to_frames(poses, intr, dist, points)
    assert uv.shape == (7, 50, 2) and valid.shape == (7, 50)
    for k, T in enumerate(poses):
        one_uv, one_valid = project(Camera(intr, dist, T), points)
        np.testing.assert_array_equal(valid[k], one_valid)
        np.testing.assert_allclose(uv[k][one_valid], one_uv[one_valid], rtol=0, atol=1e-9)


def test_boxes_in_view_against_points_sampled_in_the_boxes(rng):
    """Every box with a sampled point in the image is in view (the test is conservative), and
    the boxes it calls out of view have none; most of those out of view are found."""
    camera = Camera(Intrinsics(500.0, 480.0, 310.0, 250.0, 640, 480), T_world_from_cam=random_pose(rng))  # fmt: skip
    n = 600
    centres_cam = rng.uniform([-20, -15, -6], [20, 15, 25], (n, 3))
    sizes, yaws = rng.uniform(0.3, 5.0, (n, 3)), rng.uniform(-np.pi, np.pi, n)
    corners_cam = upright_corners(centres_cam, sizes, yaws)
    corners = transform_points(camera.T_world_from_cam, corners_cam.reshape(-1, 3)).reshape(n, 8, 3)
    ours = boxes_in_view(camera, corners)
    local = rng.uniform(-0.5, 0.5, (4000, 3))
    seen = np.zeros(n, bool)
    for k in range(n):
        box = Box3D.from_upright(centres_cam[k], sizes[k], yaws[k])
        inside = box.center + (local * box.size) @ box.R.T
        uv, valid = project(camera, transform_points(camera.T_world_from_cam, inside))
        seen[k] = np.any(valid & in_image(uv, 640, 480))
    assert seen.sum() > 100 and (~seen).sum() > 100
    assert np.all(ours[seen])
    assert (~ours[~seen]).mean() > 0.8
    # The corners' order is irrelevant; a box around the camera is in view.
    np.testing.assert_array_equal(boxes_in_view(camera, corners[:, ::-1]), ours)
    around = upright_corners(np.zeros((1, 3)), np.full((1, 3), 4.0), np.zeros(1))
    assert boxes_in_view(camera, transform_points(camera.T_world_from_cam, around[0])[None])[0]


def test_boxes_in_view_errors():
    camera = Camera(Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480))
    with pytest.raises(ValueError, match=r"corners must be \(N, 8, 3\)"):
        boxes_in_view(camera, np.zeros((2, 4, 3)))
    with pytest.raises(ValueError, match="corners are not finite"):
        boxes_in_view(camera, np.full((1, 8, 3), np.nan))
    distorted = Camera(Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480), Distortion(k1=0.1))
    with pytest.raises(ValueError, match="has distortion"):
        boxes_in_view(distorted, np.zeros((1, 8, 3)))
