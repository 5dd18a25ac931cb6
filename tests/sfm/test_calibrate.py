"""Chessboard calibration on boards rendered through a known lens: the intrinsics and the
distortion come back, every image is accounted for, the per-image errors are what they say.

Cost: about 2 s on one test worker."""

import functools

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench.camera import project, undistort_pixels
from workbench.sfm.calibrate import ChessboardConfig, board_points, calibrate, find_corners
from workbench.structs import Camera, Distortion, Intrinsics
from workbench.transforms import invert_pose, pose_from_Rt

TRUE = Camera(
    Intrinsics(600.0, 602.0, 322.5, 241.0, 640, 480), Distortion(-0.18, 0.04, 0.0, 0.0, 0.0)
)
# k3 fixed: the true lens has none, and boards that do not reach the image's corners leave
# k2 and k3 trading off against each other.
CONFIG = ChessboardConfig(
    cols=7, rows=5, square=0.03, subpix_half_window=5, subpix_eps=0.01, fix_k3=True
)
SUPERSAMPLE = 2


@functools.cache
def sample_rays() -> list[np.ndarray]:
    """Each sub-pixel sample's undistorted ray (x, y, 1) through TRUE, the same for every view."""
    K = TRUE.intrinsics
    offsets = (np.arange(SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    rays = []
    for du in offsets:
        for dv in offsets:
            xy = undistort_pixels(TRUE, np.column_stack([u.ravel() + du, v.ravel() + dv]))
            rays.append(np.column_stack([xy, np.ones(len(xy))]))
    return rays


def render_board(T_cam_from_board: np.ndarray) -> np.ndarray:
    """The board (white margin of one square) seen through TRUE, by casting each
    sub-pixel's undistorted ray onto the board's plane: exact geometry, antialiased edges."""
    K = TRUE.intrinsics
    R, t = T_cam_from_board[:3, :3], T_cam_from_board[:3, 3]
    origin = -R.T @ t
    total = np.zeros(K.height * K.width)
    for rays in sample_rays():
        directions = rays @ R  # in the board's frame
        hit = origin + (-origin[2] / directions[:, 2])[:, None] * directions
        i = np.floor(hit[:, 0] / CONFIG.square).astype(int) + 1
        j = np.floor(hit[:, 1] / CONFIG.square).astype(int) + 1
        inside = (i >= 0) & (i <= CONFIG.cols) & (j >= 0) & (j <= CONFIG.rows)
        total += np.where(inside & ((i + j) % 2 == 0), 20.0, 235.0)
    return np.rint(total / len(sample_rays())).reshape(K.height, K.width).astype(np.uint8)


def board_poses(n: int, rng) -> list[np.ndarray]:
    centre = np.array(
        [(CONFIG.cols - 1) * CONFIG.square / 2, (CONFIG.rows - 1) * CONFIG.square / 2, 0]
    )
    poses = []
    for _ in range(n):
        R = Rotation.from_euler(
            "xyz", rng.uniform([-35, -35, -20], [35, 35, 20]), degrees=True
        ).as_matrix()
        t = np.array([rng.uniform(-0.12, 0.12), rng.uniform(-0.08, 0.08), rng.uniform(0.4, 0.55)])
        T = pose_from_Rt(R, t - R @ centre)
        poses.append(T)
    return poses


@pytest.fixture(scope="module")
def rendered():
    rng = np.random.default_rng(7)
    poses = board_poses(6, rng)
    return poses, [render_board(T) for T in poses]


def test_rendered_boards_give_back_the_lens(rendered):
    poses, images = rendered
    corners = [find_corners(image, CONFIG) for image in images]
    assert all(c is not None for c in corners)
    # the corners found are where the true lens puts the board's corners
    for T, found in zip(poses, corners, strict=True):
        truth, _ = project(
            Camera(TRUE.intrinsics, TRUE.distortion, invert_pose(T)), board_points(CONFIG)
        )
        assert np.median(np.linalg.norm(found - truth, axis=1)) < 0.2
    sizes = [(640, 480)] * len(images)
    result = calibrate(corners, sizes, [f"view{i}" for i in range(len(images))], CONFIG)
    K, d = result.camera.intrinsics, result.camera.distortion
    # within 4 standard deviations of OpenCV's own estimate of its uncertainty (about
    # 1 px on fx here: six views, corners found to ~0.1 px)
    for key, true in (("fx", 600.0), ("fy", 602.0), ("cx", 322.5), ("cy", 241.0), ("k1", -0.18)):
        value = getattr(K, key) if hasattr(K, key) else getattr(d, key)
        assert 0 < result.std[key] and abs(value - true) < 4 * result.std[key], key
    assert d.k3 == 0 and result.std["k3"] == 0
    assert result.rms < 0.2  # the corners are found to ~0.1 px (median)
    # each row's error is the RMS of its own corners' residuals, through its own pose
    for i, row in result.per_image.iterrows():
        projected, _ = cv2.projectPoints(
            board_points(CONFIG), row[["rvec0", "rvec1", "rvec2"]].to_numpy(float),
            row[["tvec0", "tvec1", "tvec2"]].to_numpy(float), K.K, d.coeffs,
        )  # fmt: skip
        rms = np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - corners[i]) ** 2, axis=1)))
        assert row.error_px == pytest.approx(rms, rel=1e-4)  # OpenCV keeps corners in float32


def test_images_without_a_board_or_of_another_size_are_listed_with_the_reason(rendered):
    _, images = rendered
    corners = [find_corners(image, CONFIG) for image in images[:4]]
    blank = np.full((480, 640), 128, np.uint8)
    assert find_corners(blank, CONFIG) is None
    corners += [None, corners[0]]
    sizes = [(640, 480)] * 5 + [(320, 240)]
    names = ["a", "b", "c", "d", "blank", "small"]
    result = calibrate(corners, sizes, names, CONFIG)
    table = result.per_image.set_index("name")
    assert table.loc["blank", "reason"] == "chessboard 7x5 not found"
    assert table.loc["small", "reason"] == "image is 320x240, the others 640x480"
    assert not table.loc[["blank", "small"], "found"].any()
    assert table.loc[["blank", "small"], "error_px"].isna().all()
    assert len(result.used) == 4


def test_too_few_boards_and_bad_configs_are_refused(rendered):
    _, images = rendered
    corners = [find_corners(image, CONFIG) for image in images[:2]]
    with pytest.raises(ValueError, match="found in 2 of 3 images; at least 3"):
        calibrate(corners + [None], [(640, 480)] * 3, ["a", "b", "c"], CONFIG)
    with pytest.raises(ValueError, match="one of each per image"):
        calibrate(corners, [(640, 480)], ["a", "b"], CONFIG)
    with pytest.raises(ValueError, match="at least 2 x 2"):
        ChessboardConfig(cols=1)
    with pytest.raises(ValueError, match="square must be > 0"):
        ChessboardConfig(square=0)


def test_board_points_are_in_findchessboardcorners_order():
    points = board_points(ChessboardConfig(cols=3, rows=2, square=0.5))
    np.testing.assert_array_equal(
        points, [[0, 0, 0], [0.5, 0, 0], [1, 0, 0], [0, 0.5, 0], [0.5, 0.5, 0], [1, 0.5, 0]]
    )
