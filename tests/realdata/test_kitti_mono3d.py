"""The ship thesis' KITTI checks on the real labels: translation from the true 2D box,
dimensions and yaw; fusion with the thesis' simulated camera and lidar (Table 4.3's shape).

Cost: about 3 s on one test worker."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from workbench.dataio.kitti import read_calib, read_object_labels, read_tracking_labels
from workbench.evaluate.mono3d import fusion_table
from workbench.lift.monocular import MonocularConfig, kitti_translation
from workbench.pipelines import kitti_mono3d as km

IMAGE = (1242, 375)


@pytest.fixture(scope="module")
def sequence(shared_data):
    root = shared_data / "kitti_tracking"
    labels = read_tracking_labels(root / "label_02" / "0001.txt")
    return labels, read_calib(root / "calib" / "0001.txt")["P2"]


def test_translation_from_true_boxes_on_the_tracking_sequence(sequence):
    labels, P = sequence
    clean = km.clean_labels(labels)
    check = km.translation_check(clean, P, image_size=IMAGE)
    summary = km.translation_summary(check).set_index("class")
    assert summary.loc["Car", "n"] == 697
    # KITTI's "untruncated" still lets a box reach the image corner; those are refused.
    refused = check["reason"] != ""
    assert refused.mean() < 0.05 and check.loc[refused, "reason"].str.startswith("truncated").all()
    # Cars and vans: the fit criterion lands within decimetres (median) of the truth.
    for name in ("Car", "Van"):
        assert summary.loc[name, "median_m"] < 0.15
        assert summary.loc[name, "p90_m"] < 0.5
    # The chosen candidate is never closer than the nearest (a consistency check), and for
    # pedestrians (2D boxes include limbs the 3D box does not) the fit picks poorly.
    solved = check[~refused]
    assert (solved["error_m"] >= solved["nearest_m"] - 1e-9).all()
    assert summary.loc["Pedestrian", "median_m"] > summary.loc["Pedestrian", "nearest_median_m"]


def test_the_lidar_criterion_picks_the_nearest_candidate_more_often(sequence):
    labels, P = sequence
    clean = km.clean_labels(labels)
    fit = km.translation_check(clean, P, MonocularConfig(), IMAGE)
    lidar = km.translation_check(clean, P, MonocularConfig(criterion="lidar"), IMAGE, km.simulated_lidar_positions(clean))  # fmt: skip
    by_fit, by_lidar = km.translation_summary(fit).set_index("class"), km.translation_summary(lidar).set_index("class")  # fmt: skip
    # Pedestrians: the 2D box fits badly (limbs), a lidar position fixes the choice.
    assert by_lidar.loc["Pedestrian", "median_m"] < by_fit.loc["Pedestrian", "median_m"] / 2
    assert by_lidar.loc["Pedestrian", "picked_nearest"] > by_fit.loc["Pedestrian", "picked_nearest"]


def test_configuration_sets_agree_on_upright_kitti_boxes(sequence):
    labels, P = sequence
    clean = km.clean_labels(labels).iloc[::5]
    args = (clean[["x1", "y1", "x2", "y2"]], clean[["h", "w", "l"]], clean["rotation_y"], P)
    loc256 = kitti_translation(*args, configurations=256)
    loc1024 = kitti_translation(*args, configurations=1024)
    truth = clean[["x", "y", "z"]].to_numpy()
    # A superset can only fit the 2D box better; on upright boxes it rarely changes the answer.
    same = np.isclose(loc256, loc1024, atol=1e-6).all(axis=1)
    assert same.mean() > 0.9
    assert np.median(np.linalg.norm(loc1024 - truth, axis=1)) < 0.15


def test_translation_on_the_object_frames(shared_data):
    root = shared_data / "kitti_object"
    errors = []
    for frame in ("000000", "000001", "000002"):
        labels = km.clean_labels(read_object_labels(root / "label_2" / f"{frame}.txt"))
        P = read_calib(root / "calib" / f"{frame}.txt")["P2"]
        check = km.translation_check(labels, P, MonocularConfig(), IMAGE)
        errors.append(check)
    check = pd.concat(errors)
    assert len(check) == 3  # two cars and a pedestrian are fully visible
    assert check.loc[check["class"] == "Car", "error_m"].max() < 0.3


def test_fusion_with_simulated_sensors_beats_the_camera(sequence):
    labels, P = sequence
    measurements = km.simulated_measurements(labels, P, IMAGE, seed=0)
    assert measurements["camera_x"].notna().mean() > 0.85  # most labels solve
    config = replace(km.thesis_fusion_config(), acceleration_std=km.acceleration_std_from_tracks(labels))  # fmt: skip
    table = fusion_table(km.fusion_check(measurements, config)).set_index(["class", "source"])
    for name in ("Car", "Van", "Pedestrian"):
        camera, fused = table.loc[(name, "camera")], table.loc[(name, "fusion")]
        assert fused["angle_error_deg"] < camera["angle_error_deg"]
        assert fused["MSE_z"] < camera["MSE_z"]
    # The camera's 18 deg pedestrian yaw error is what the lidar fixes (the thesis' cyclist case).
    ped = table.loc["Pedestrian"]
    assert ped.loc["camera", "angle_error_deg"] > 10
    assert ped.loc["fusion", "angle_error_deg"] < ped.loc["camera", "angle_error_deg"] / 4
