"""The noisy oracle and the truth 2D boxes it starts from.

Cost: under 1 s on one test worker."""

import numpy as np
import pandas as pd

from tests.lift.test_backprojection import oracle_detections, two_cube_scene
from workbench.detect.oracle import NoisyOracle, OracleConfig, truth_boxes_2d
from workbench.structs import Camera, Frame, Intrinsics, Scene


def test_oracle_rates_are_seeded_and_configurable():
    scene = two_cube_scene()
    truth, _ = oracle_detections(scene)
    a = NoisyOracle(OracleConfig(seed=3, false_positives_per_frame=2.0))(scene, truth)
    b = NoisyOracle(OracleConfig(seed=3, false_positives_per_frame=2.0))(scene, truth)
    pd.testing.assert_frame_equal(a, b)
    assert (a["truth_object_id"] == -1).sum() > 0
    none = NoisyOracle(OracleConfig(miss_rate=1.0, false_positives_per_frame=0))(scene, truth)
    assert len(none) == 0


def test_truth_boxes_are_the_outer_edges_of_each_objects_pixels():
    mask = np.full((20, 30), -1)
    mask[4:9, 10:16] = 3  # rows 4..8, columns 10..15
    mask[0:2, 0:2] = 5  # 4 pixels: below min_pixels
    frames = (
        Frame(0, Camera(Intrinsics(30, 30, 14.5, 9.5, 30, 20))),
        Frame(1, Camera(Intrinsics(30, 30, 14.5, 9.5, 30, 20))),
    )
    truth = pd.DataFrame({"object_id": [3, 5], "class": ["chair", "bed"]})
    scene = Scene("s", None, frames, ("chair", "bed"), truth=truth)
    boxes = truth_boxes_2d(scene, lambda f: mask if f.frame_id == 0 else None, min_pixels=5)
    assert len(boxes) == 1
    row = boxes.iloc[0]
    assert (row.frame_id, row.object_id, row["class"], row.n_pixels) == (0, 3, "chair", 30)
    assert [row.x1, row.y1, row.x2, row.y2] == [9.5, 3.5, 15.5, 8.5]


def test_oracle_needs_truth_boxes():
    import pytest

    with pytest.raises(ValueError, match="pass the truth 2D boxes"):
        NoisyOracle("perfect")(two_cube_scene(), None)
