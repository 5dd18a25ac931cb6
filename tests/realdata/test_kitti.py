"""KITTI object and tracking on the real files in ../shared/data.

Cost: under 1 s on one test worker."""

import numpy as np

from workbench.boxes import box2d_from_points, iou_2d
from workbench.camera import project
from workbench.dataio.images import read_color
from workbench.dataio.kitti import (
    boxes_from_labels,
    camera_from_projection,
    read_calib,
    read_object_labels,
    read_tracking_labels,
)


def projected_box_ious(labels, calib, width, height):
    camera = camera_from_projection(calib["P2"], width, height)
    objects = labels[labels["type"] != "DontCare"]
    ious = []
    for box, row in zip(boxes_from_labels(labels), objects.itertuples(index=False), strict=True):
        uv, valid = project(camera, box.corners())
        assert valid.all()
        projected = box2d_from_points(uv)
        projected = np.clip(projected, [0, 0, 0, 0], [width - 1, height - 1, width - 1, height - 1])
        ious.append(iou_2d(projected, [row.x1, row.y1, row.x2, row.y2])[0, 0])
    return ious


def test_kitti_object_projection_matches_2d_boxes(shared_data):
    root = shared_data / "kitti_object"
    ious = []
    for frame in ("000000", "000001", "000002"):
        labels = read_object_labels(root / "label_2" / f"{frame}.txt")
        calib = read_calib(root / "calib" / f"{frame}.txt")
        height, width = read_color(root / "image_2" / f"{frame}.png").shape[:2]
        assert calib["P2"].shape == (3, 4) and calib["R0_rect"].shape == (3, 3)
        ious += projected_box_ious(labels, calib, width, height)
    assert len(ious) >= 3
    assert np.median(ious) >= 0.9


def test_kitti_object_labels_parse(shared_data):
    labels = read_object_labels(shared_data / "kitti_object" / "label_2" / "000001.txt")
    assert labels["type"].tolist()[:3] == ["Truck", "Car", "Cyclist"]
    assert (labels["type"] == "DontCare").sum() == 4
    np.testing.assert_allclose(labels.iloc[0][["h", "w", "l"]].astype(float), [2.85, 2.63, 12.34])
    # alpha = rotation_y - atan2(x, z) (KITTI's definition), up to wrapping.
    cars = labels[labels["type"] != "DontCare"]
    alpha = cars["rotation_y"] - np.arctan2(cars["x"], cars["z"])
    diff = np.angle(np.exp(1j * (alpha - cars["alpha"])))
    assert np.abs(diff).max() < 0.02


def test_kitti_tracking_sequence_parses(shared_data):
    root = shared_data / "kitti_tracking"
    labels = read_tracking_labels(root / "label_02" / "0001.txt")
    assert labels["frame"].nunique() == 447
    tracks = labels.loc[labels["track_id"] >= 0, "track_id"]
    assert tracks.nunique() == 98
    assert len(labels) == 4271
    calib = read_calib(root / "calib" / "0001.txt")
    for frame in (10, 15, 20):
        rows = labels[labels["frame"] == frame]
        height, width = read_color(root / "image_02" / "0001" / f"{frame:06d}.png").shape[:2]
        ious = projected_box_ious(rows, calib, width, height)
        assert np.median(ious) >= 0.9
