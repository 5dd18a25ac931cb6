"""Calibration on OpenCV's own chessboard set (left01..14, 9x6, 25 mm) against OpenCV's
reference calibration (left_intrinsics.yml) and OpenCV's calibrateCamera on our corners.

Cost: under 1 s on one test worker."""

import cv2
import numpy as np
import pytest

from workbench.cli import main
from workbench.dataio.camera_file import read_camera
from workbench.dataio.images import read_gray
from workbench.sfm.calibrate import ChessboardConfig, board_points, calibrate, find_corners

pytestmark = pytest.mark.realdata
# the reference was made with CALIB_FIX_ASPECT_RATIO (flags: 2 in its YAML)
CONFIG = ChessboardConfig(9, 6, 0.025, fix_aspect_ratio=True)


@pytest.fixture(scope="module")
def board(shared_data):
    folder = shared_data / "chessboard_opencv_left"
    paths = sorted(folder.glob("left*.jpg"))
    images = [read_gray(p) for p in paths]
    corners = [find_corners(image, CONFIG) for image in images]
    return folder, paths, images, corners


def test_against_opencvs_reference_calibration(board):
    folder, paths, images, corners = board
    result = calibrate(corners, [(640, 480)] * len(paths), [p.name for p in paths], CONFIG)
    reference = read_camera(folder / "left_intrinsics.yml")
    ours, ref = result.camera.intrinsics, reference.intrinsics
    assert len(result.used) == 13
    assert abs(ours.fx - ref.fx) / ref.fx < 1e-4 and ours.fx == ours.fy
    assert abs(ours.cx - ref.cx) < 0.05 and abs(ours.cy - ref.cy) < 0.05
    np.testing.assert_allclose(
        result.camera.distortion.coeffs, reference.distortion.coeffs, atol=2e-3
    )
    storage = cv2.FileStorage(str(folder / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    reference_rms = storage.getNode("avg_reprojection_error").real()
    reference_views = storage.getNode("per_view_reprojection_errors").mat().ravel()
    reference_extrinsics = storage.getNode("extrinsic_parameters").mat()
    storage.release()
    assert result.rms == pytest.approx(reference_rms, abs=1e-3)
    np.testing.assert_allclose(result.per_image["error_px"], reference_views, atol=2e-3)
    columns = [f"rvec{k}" for k in range(3)] + [f"tvec{k}" for k in range(3)]
    np.testing.assert_allclose(
        result.per_image[columns].to_numpy(), reference_extrinsics, atol=2e-3
    )


def test_equals_opencvs_calibratecamera_on_the_same_corners(board):
    _, paths, _, corners = board
    result = calibrate(corners, [(640, 480)] * len(paths), [p.name for p in paths], CONFIG)
    objects = [board_points(CONFIG).astype(np.float32)] * len(corners)
    points = [c.astype(np.float32).reshape(-1, 1, 2) for c in corners]
    rms, K, dist, _, _ = cv2.calibrateCamera(
        objects, points, (640, 480), np.eye(3), None, flags=CONFIG.flags
    )
    assert result.rms == pytest.approx(rms, rel=1e-12)
    np.testing.assert_allclose(result.camera.intrinsics.K, K, rtol=1e-12)
    np.testing.assert_allclose(
        result.camera.distortion.coeffs, dist.ravel(), rtol=1e-12, atol=1e-15
    )


def test_the_command_writes_both_files_readable_back(board, tmp_path, capsys):
    folder, paths, _, _ = board
    out = tmp_path / "camera.json"
    args = [str(p) for p in paths[:6]] + [str(folder / "left_intrinsics.yml")]
    assert main(["calibrate", *args, "--board", "9x6", "--square", "0.025", "--fix-aspect-ratio",
                 "--out", str(out), "--quiet"]) == 2  # fmt: skip
    assert "left_intrinsics.yml: cannot decode image" in capsys.readouterr().err
    assert main(["calibrate", *map(str, paths[:6]), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "RMS reprojection error" in printed and "left06.jpg" in printed
    assert read_camera(out) == read_camera(out.with_suffix(".yml"))
    # a second run replaces its own files; a foreign file is never replaced
    assert main(["calibrate", *map(str, paths[:6]), "--out", str(out), "--quiet"]) == 0
    foreign = tmp_path / "mine.json"
    foreign.write_text("{}")
    assert main(["calibrate", *map(str, paths[:6]), "--out", str(foreign), "--quiet"]) == 2
    assert foreign.read_text() == "{}"
    # The same view given twice, or a copy of it, is not a second view (it would count as
    # one and shift the focal length); a sub-pixel window larger than the image is named.
    copy = tmp_path / "copy.jpg"
    copy.write_bytes(paths[0].read_bytes())
    capsys.readouterr()
    for repeated in ([paths[0], paths[0]], [paths[0], copy]):
        assert main(["calibrate", *map(str, paths[1:5]), *map(str, repeated), "--out", str(tmp_path / "dup.json"), "--quiet"]) == 2  # fmt: skip
        assert "every view must be an image of its own" in capsys.readouterr().err
    assert main(["calibrate", *map(str, paths[:6]), "--subpix-window", "100000", "--out", str(tmp_path / "w.json"), "--quiet"]) == 2  # fmt: skip
    assert "--subpix-window) 100000 is too large for a 640x480 image" in capsys.readouterr().err
    assert not (tmp_path / "dup.json").exists() and not (tmp_path / "w.json").exists()
