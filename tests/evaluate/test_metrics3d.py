"""3D metrics against hand cases: 3D AP per scene and class, scene precision and recall,
orientation score, MSE, symmetric corner orders, keypoint accuracy and pose errors.

Cost: under 1 s on one test worker."""

import math

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from tests.helpers import random_pose
from workbench.box_table import boxes_to_table
from workbench.boxes import Box3D
from workbench.evaluate.metrics3d import (
    evaluate_3d,
    keypoint_accuracy,
    mean_reprojection_error,
    mse_dimensions,
    mse_translation,
    orientation_error,
    orientation_score,
    pose_errors,
    scene_precision_recall,
    symmetric_control_point_error,
    yaw_difference,
)


def table(boxes, classes, scene="s", scores=None):
    extra = {} if scores is None else {"score": scores}
    return boxes_to_table(boxes, scene, list(range(len(boxes))), classes, **extra)


def test_3d_ap_hand_case():
    gt = table([Box3D([0, 0, 0], [1, 1, 1]), Box3D([5, 0, 0], [1, 1, 1])], ["a", "a"])
    # perfect; shifted by 0.5 along x (IoU 1/3); turned half way round (IoU 1); false positive.
    det = table(
        [
            Box3D([0, 0, 0], [1, 1, 1]),
            Box3D([5.5, 0, 0], [1, 1, 1]),
            Box3D.from_upright([0, 0, 0], [1, 1, 1], math.pi),
            Box3D([9, 9, 9], [1, 1, 1]),
        ],
        ["a"] * 4,
        scores=[0.9, 0.8, 0.7, 0.6],
    )
    result = evaluate_3d(gt, det)
    per = result.per_class.set_index("iou_threshold")
    assert per.loc[0.25, "tp"] == 2 and per.loc[0.5, "tp"] == 1
    # @0.25: TP, TP, FP (duplicate), FP -> all-point AP 1; @0.5: TP, FP, FP, FP -> 0.5
    assert per.loc[0.25, "ap"] == pytest.approx(1.0)
    assert per.loc[0.5, "ap"] == pytest.approx(0.5)
    ious = result.matches[result.matches["iou_threshold"] == 0.25]["iou"].to_numpy()
    np.testing.assert_allclose(ious[:3], [1.0, 1 / 3, 1.0], atol=1e-12)
    assert result.mean_ap(0.5) == pytest.approx(0.5)


def test_3d_ap_separates_scenes_and_classes():
    gt = pd.concat(
        [
            table([Box3D([0, 0, 0], [1, 1, 1])], ["a"], "s1"),
            table([Box3D([0, 0, 0], [1, 1, 1])], ["b"], "s2"),
        ]
    )
    det = pd.concat(
        [
            table(
                [Box3D([0, 0, 0], [1, 1, 1])], ["a"], "s2", scores=[0.9]
            ),  # right place, wrong scene
            table([Box3D([0, 0, 0], [1, 1, 1])], ["a"], "s1", scores=[0.5]),
        ]
    )
    per = evaluate_3d(gt, det).per_class
    a = per[(per["class"] == "a") & (per["iou_threshold"] == 0.5)].iloc[0]
    assert (a.tp, a.fp) == (1, 1)
    b = per[(per["class"] == "b") & (per["iou_threshold"] == 0.5)].iloc[0]
    assert b.ap == 0.0 and b.n_det == 0


def test_scene_precision_recall():
    gt = table(
        [Box3D([0, 0, 0], [1, 1, 1]), Box3D([5, 0, 0], [1, 1, 1]), Box3D([9, 0, 0], [1, 1, 1])],
        ["a", "a", "b"],
    )
    pred = table(
        [Box3D([0.1, 0, 0], [1, 1, 1]), Box3D([0, 0, 0], [1, 1, 1]), Box3D([5.6, 0, 0], [1, 1, 1])],
        ["a", "a", "a"],
    )
    result = scene_precision_recall(gt, pred).set_index("class")
    assert result.loc["a", ["tp", "fp", "fn"]].tolist() == [1, 2, 1]
    assert result.loc["b", ["tp", "fp", "fn"]].tolist() == [0, 0, 1]
    assert np.isnan(result.loc["b", "precision"]) and result.loc["b", "recall"] == 0.0
    assert result.loc["all", "precision"] == pytest.approx(1 / 3) and result.loc[
        "all", "recall"
    ] == pytest.approx(1 / 3)
    assert result.loc["all", "f1"] == pytest.approx(1 / 3)


def test_orientation_score_and_error():
    yaw_gt = np.zeros(4)
    assert orientation_score(yaw_gt, yaw_gt) == 1.0
    d = 0.3
    os_value = orientation_score(np.full(4, d), yaw_gt)
    assert os_value == pytest.approx((1 + math.cos(d)) / 2)
    assert orientation_error(os_value) == pytest.approx(d)
    # Half a turn: worst for an asymmetric class, perfect for a 2-fold symmetric one.
    assert orientation_score([math.pi], [0.0]) == pytest.approx(0.0)
    assert orientation_score([math.pi], [0.0], symmetry=2) == pytest.approx(1.0)
    assert yaw_difference([math.pi / 2 + 0.1], [0.0], symmetry=4)[0] == pytest.approx(0.1)
    assert yaw_difference([1.0], [0.0], symmetry="continuous")[0] == 0.0
    with pytest.raises(ValueError, match="symmetry"):
        yaw_difference([0], [0], symmetry=3)


def test_mse():
    assert mse_dimensions([[1, 2, 3]], [[1, 2, 6]]) == pytest.approx(3.0)
    assert mse_translation([[0, 0, 0], [1, 1, 1]], [[0, 0, 0], [0, 0, 0]]) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="equal shape"):
        mse_dimensions([[1, 2, 3]], [[1, 2]])


def test_symmetric_corner_orders_match_turned_boxes(rng):
    box = Box3D.from_upright(rng.normal(size=3), [2.0, 1.0, 0.7], 0.4)
    half = Box3D.from_upright(box.center, box.size, 0.4 + math.pi)
    square = Box3D.from_upright(box.center, [1.0, 1.0, 0.7], 0.4)
    quarter = Box3D.from_upright(square.center, square.size, 0.4 + math.pi / 2)
    # Use the corners directly as "keypoints" (in 3D, dropping z keeps them 2D).
    pts = lambda b: b.control_points()[None, :, :2]  # noqa: E731
    assert symmetric_control_point_error(pts(half), pts(box), 1)[0] > 0.5
    assert symmetric_control_point_error(pts(half), pts(box), 2)[0] == pytest.approx(0, abs=1e-12)
    assert symmetric_control_point_error(pts(quarter), pts(square), 2)[0] > 0.1
    assert symmetric_control_point_error(pts(quarter), pts(square), 4)[0] == pytest.approx(
        0, abs=1e-12
    )


def test_keypoint_accuracy():
    gt = np.zeros((4, 9, 2))
    pred = gt.copy()
    pred[1] += 3.0  # 4.24 px
    pred[2] += 4.0  # 5.66 px
    pred[3, 0, 0] += 40  # one corner far off: mean 4.44 px
    np.testing.assert_allclose(
        mean_reprojection_error(pred, gt), [0, 3 * 2**0.5, 4 * 2**0.5, 40 / 9]
    )
    assert keypoint_accuracy(pred, gt, 5.0) == 0.75
    with pytest.raises(ValueError, match="non-finite"):
        keypoint_accuracy(np.full((1, 9, 2), np.nan), gt[:1])


def test_pose_errors(rng):
    T = random_pose(rng)
    delta = Rotation.from_rotvec([0, 0, 0.2]).as_matrix()
    T2 = T.copy()
    T2[:3, :3] = T[:3, :3] @ delta
    T2[:3, 3] += [0.3, 0.4, 0]
    rot, trans = pose_errors(T2, T)
    assert rot[0] == pytest.approx(0.2) and trans[0] == pytest.approx(0.5)
