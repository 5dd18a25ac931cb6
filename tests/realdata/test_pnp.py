"""PnP on real cameras: OpenCV's chessboard views against their reference extrinsics, and
BOP LM-O objects' control points against the ground-truth poses.

Cost: under 1 s on one test worker."""

import cv2
import numpy as np
import pytest

from workbench.camera import project_camera_points, transform_points
from workbench.dataio.bop import read_bop_scene, read_models_info
from workbench.dataio.camera_file import read_camera
from workbench.dataio.images import read_gray
from workbench.pose.pnp import PnPConfig, solve_pnp
from workbench.sfm.calibrate import ChessboardConfig, board_points, find_corners
from workbench.structs import Box3D

pytestmark = pytest.mark.realdata


def test_chessboard_views_give_the_reference_extrinsics(shared_data):
    folder = shared_data / "chessboard_opencv_left"
    camera = read_camera(folder / "left_intrinsics.yml")
    storage = cv2.FileStorage(str(folder / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    reference = storage.getNode("extrinsic_parameters").mat()
    storage.release()
    config = ChessboardConfig(9, 6, 0.025)
    for path, row in zip(sorted(folder.glob("left*.jpg")), reference, strict=True):
        corners = find_corners(read_gray(path), config)
        # Every corner, as the calibration's own extrinsics use (no RANSAC: left02's corners
        # are off by up to several pixels, its RMS 1.18 px in the reference)
        result = solve_pnp(board_points(config), corners, camera, PnPConfig(ransac=False))
        assert result.ok and result.inliers.all(), path.name
        rvec = cv2.Rodrigues(result.T_cam_from_points[:3, :3])[0].ravel()
        np.testing.assert_allclose(rvec, row[:3], atol=2e-3, err_msg=path.name)
        np.testing.assert_allclose(
            result.T_cam_from_points[:3, 3], row[3:], atol=2e-3, err_msg=path.name
        )


def test_bop_control_points_give_the_ground_truth_poses(shared_data):
    root = shared_data / "bop_lmo"
    scene = read_bop_scene(root / "test" / "000002")
    info = read_models_info(root / "models_eval" / "models_info.json").set_index("obj_id")
    staged = [3, 8, 17, 27]  # the frames whose images are staged (scene_gt lists all 1,517 poses)
    gt = scene.gt[scene.gt["im_id"].isin(staged)]
    assert len(gt) == 8 * len(staged)
    for row in gt.itertuples(index=False):
        model = info.loc[row.obj_id]
        low = model[["min_x", "min_y", "min_z"]].to_numpy(float)
        size = model[["size_x", "size_y", "size_z"]].to_numpy(float)
        box = Box3D(low + size / 2, size)  # the model's box, in the model's frame
        T = scene.object_pose(row)
        camera = scene.cameras[row.im_id]
        uv, valid = project_camera_points(camera, transform_points(T, box.control_points()))
        assert valid.all()
        result = solve_pnp(box.control_points(), uv, camera)
        assert result.ok and result.inliers.all()
        np.testing.assert_allclose(result.T_cam_from_points, T, atol=1e-6)
