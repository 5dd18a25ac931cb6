"""camera.json and OpenCV's calibration YAML: round trips, OpenCV reads ours, bad files
are refused by name.

Cost: under 1 s on one test worker."""

import cv2
import numpy as np
import pandas as pd
import pytest

from workbench.dataio.camera_file import (
    camera_json_text,
    is_camera_file,
    opencv_yaml_text,
    read_camera,
)
from workbench.dataio.errors import DataFormatError
from workbench.structs import Camera, Distortion, Intrinsics

CAMERA = Camera(
    Intrinsics(535.9, 536.2, 342.3, 235.6, 640, 480),
    Distortion(-0.266, -0.039, 0.0018, -0.0003, 0.238),
)
PER_IMAGE = pd.DataFrame(
    {
        "name": ["a.jpg", "b.jpg", "c.jpg"], "found": [True, False, True],
        "reason": ["", "chessboard 9x6 not found", ""], "error_px": [0.2, np.nan, 0.3],
        "rvec0": [0.1, np.nan, 0.2], "rvec1": [0.0, np.nan, 0.1], "rvec2": [0.0, np.nan, 0.0],
        "tvec0": [0.0, np.nan, 0.1], "tvec1": [0.0, np.nan, 0.0], "tvec2": [0.5, np.nan, 0.6],
    }
)  # fmt: skip


def test_json_and_yaml_round_trip_exactly(tmp_path):
    json_path, yaml_path = tmp_path / "camera.json", tmp_path / "camera.yml"
    json_path.write_text(camera_json_text(CAMERA, 0.25, PER_IMAGE))
    yaml_path.write_text(opencv_yaml_text(CAMERA, 0.25, PER_IMAGE, (9, 6), 0.025, 2))
    assert read_camera(json_path) == CAMERA
    assert read_camera(yaml_path) == CAMERA
    assert is_camera_file(json_path) and is_camera_file(yaml_path)


def test_opencv_reads_our_yaml_as_its_own(tmp_path):
    path = tmp_path / "camera.yml"
    path.write_text(opencv_yaml_text(CAMERA, 0.25, PER_IMAGE, (9, 6), 0.025, 2))
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(storage.getNode("camera_matrix").mat(), CAMERA.intrinsics.K)
    np.testing.assert_array_equal(
        storage.getNode("distortion_coefficients").mat().ravel(), CAMERA.distortion.coeffs
    )
    assert storage.getNode("nframes").real() == 2  # the images that were used
    assert storage.getNode("extrinsic_parameters").mat().shape == (2, 6)
    storage.release()


def test_other_files_are_not_ours(tmp_path):
    foreign = tmp_path / "camera.json"
    foreign.write_text('{"fx": 1}')
    yaml = tmp_path / "other.yml"
    yaml.write_text("%YAML:1.0\n---\ncamera_matrix: 1\n")
    assert not is_camera_file(foreign) and not is_camera_file(yaml)
    assert not is_camera_file(tmp_path / "missing.json")


@pytest.mark.parametrize(
    "text, match",
    [
        ('{"fx": 500, "fy": 500, "cx": 1, "cy": 1, "width": 640}', "missing key"),
        ('{"fx": -5, "fy": 500, "cx": 1, "cy": 1, "width": 640, "height": 480}', r"\[fx\]: focal"),
        (
            '{"fx": 500, "fy": 500, "cx": 1, "cy": 1, "width": 0, "height": 480}',
            r"\[width\]: must be >= 1",
        ),
        ('{"fx": 500, "fy": 500, "cx": "a", "cy": 1, "width": 640, "height": 480}', r"\[cx\]"),
        (
            '{"fx": 500, "fy": 500, "cx": 1, "cy": 1, "width": 640, "height": 480, "k1": NaN}',
            r"\[k1\]: must be finite",
        ),
        ("[1, 2]", "expected"),
    ],
)
def test_bad_camera_json_names_the_key(tmp_path, text, match):
    path = tmp_path / "camera.json"
    path.write_text(text)
    with pytest.raises(DataFormatError, match=match) as info:
        read_camera(path)
    assert str(path) in str(info.value)


def test_bad_yaml_names_the_key(tmp_path):
    path = tmp_path / "camera.yml"
    path.write_text("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n")
    with pytest.raises(DataFormatError, match=r"\[camera_matrix\]: missing"):
        read_camera(path)
    path.write_text("not yaml at all: [")
    with pytest.raises(DataFormatError, match="OpenCV YAML"):
        read_camera(path)
    with pytest.raises(DataFormatError, match="camera file not found"):
        read_camera(tmp_path / "absent.yml")
