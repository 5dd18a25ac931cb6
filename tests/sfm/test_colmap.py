"""The workbench's cameras as COLMAP's: the same projection (with COLMAP's half-pixel
shift), round trips, and COLMAP's two-view geometry on exact matches.

Cost: under 1 s on one test worker."""

import numpy as np
import pycolmap
import pytest

from workbench.camera import project_camera_points
from workbench.evaluate.poses import relative_pose_error
from workbench.sfm.colmap import PIXEL_CENTRE, camera_from_colmap, colmap_camera, colmap_two_view
from workbench.structs import Camera, Distortion, Intrinsics
from workbench.transforms import pose_from_Rt

K = Intrinsics(520.0, 515.0, 321.3, 238.7, 640, 480)


@pytest.mark.parametrize(
    "distortion, model",
    [
        (Distortion(), "PINHOLE"),
        (Distortion(-0.2, 0.05, 0.001, -0.0007), "OPENCV"),
        (Distortion(-0.2, 0.05, 0.001, -0.0007, 0.01), "FULL_OPENCV"),
    ],
)
def test_colmap_projects_as_we_do_and_round_trips(rng, distortion, model):
    camera = Camera(K, distortion)
    colmap = colmap_camera(camera)
    assert colmap.model.name == model
    points = np.column_stack([rng.uniform(-1, 1, (50, 2)), rng.uniform(1.5, 4, 50)])
    ours, _ = project_camera_points(camera, points)
    theirs = np.array([colmap.img_from_cam(p) for p in points])
    np.testing.assert_allclose(theirs - PIXEL_CENTRE, ours, atol=1e-9)
    assert camera_from_colmap(colmap) == camera


def test_unsupported_models_are_refused():
    camera = pycolmap.Camera(
        model="SIMPLE_RADIAL_FISHEYE", width=640, height=480, params=[500, 320, 240, 0.1]
    )
    with pytest.raises(ValueError, match="SIMPLE_RADIAL_FISHEYE"):
        camera_from_colmap(camera)


def test_colmap_two_view_on_exact_matches(rng):
    camera = Camera(K, Distortion(-0.2, 0.05, 0.001, -0.0007))
    points = np.column_stack(
        [rng.uniform(-1.5, 1.5, 200), rng.uniform(-1, 1, 200), rng.uniform(2, 6, 200)]
    )
    angle = np.radians(6.0)
    R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    T = pose_from_Rt(R, [0.5, 0.02, 0.1])
    uv1, _ = project_camera_points(camera, points)
    uv2, _ = project_camera_points(camera, points @ R.T + T[:3, 3])
    T_est, inliers = colmap_two_view(uv1, uv2, camera, camera)
    assert inliers.all()
    rotation, direction = relative_pose_error(T_est, T)
    assert rotation < 1e-4 and direction < 1e-4


def test_full_opencv_with_rational_terms_is_refused():
    camera = pycolmap.Camera(
        model="FULL_OPENCV", width=640, height=480,
        params=[500, 500, 320, 240, -0.1, 0.01, 0, 0, 0.001, 0.2, 0, 0],
    )  # fmt: skip
    with pytest.raises(ValueError, match="k4, k5 or k6 set"):
        camera_from_colmap(camera)
