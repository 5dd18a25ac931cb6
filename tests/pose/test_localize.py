"""Association by pose consensus against exact projections: four chairs of one class, a
2-fold cabinet seen in its swapped order, an outlier, and the refusals.

Cost: under 1 s on one test worker."""

import numpy as np
import pytest

from tests.pose.test_pnp import keypoints_of, room
from workbench.models.keypoints import symmetric_orders
from workbench.pose.localize import (
    AMBIGUOUS,
    NOTHING_PREDICTED,
    LocalizeConfig,
    associate,
    localize_from_objects,
)
from workbench.structs import Box3D


def upright_room(rng, n_chairs=4):
    """Chairs (class 0, no symmetry) and a cabinet (class 1, 2-fold) in front of a camera."""
    boxes, camera = room(rng, 1)
    chairs = [
        Box3D.from_upright([x, rng.uniform(3.0, 4.5), -0.4], [0.5, 0.5, 0.9], rng.uniform(-3, 3))
        for x in np.linspace(-1.2, 1.2, n_chairs)
    ]
    cabinet = Box3D.from_upright([0.2, 5.0, 0.3], [0.8, 0.45, 1.4], 0.3)
    return (
        chairs + [cabinet],
        np.array([0] * n_chairs + [1]),
        ["none"] * n_chairs + ["2-fold"],
        camera,
    )


def test_predictions_in_any_order_find_their_boxes_and_the_pose(rng):
    for _ in range(3):
        boxes, classes, symmetry, camera = upright_room(rng)
        points = keypoints_of(boxes, camera)
        # The cabinet predicted in its half-turned corner order, the objects shuffled.
        half_turn = symmetric_orders("2-fold")[1].numpy()
        points[-1] = points[-1][half_turn]
        shuffle = rng.permutation(len(boxes))
        found = localize_from_objects(
            points[shuffle], classes[shuffle], boxes, classes, symmetry, camera
        )
        assert found.pose.status == ""
        np.testing.assert_array_equal(found.box_index, shuffle)
        np.testing.assert_array_equal(found.orders[list(shuffle).index(len(boxes) - 1)], half_turn)
        np.testing.assert_allclose(found.pose.T_world_from_cam, camera.T_world_from_cam, atol=1e-6)
        assert found.pose.n_objects == len(boxes) and found.pose.n_inliers == 9 * len(boxes)


def test_an_outlier_prediction_is_left_unassociated(rng):
    boxes, classes, symmetry, camera = upright_room(rng)
    points = keypoints_of(boxes, camera)
    junk = rng.uniform([0, 0], [640, 480], (1, 9, 2))
    found = localize_from_objects(
        np.concatenate([points, junk]), np.append(classes, 0), boxes, classes, symmetry, camera
    )
    assert found.pose.status == "" and found.box_index[-1] == -1
    np.testing.assert_allclose(found.pose.T_world_from_cam, camera.T_world_from_cam, atol=1e-6)


def test_one_chair_of_four_is_ambiguous_and_nothing_is_refused(rng):
    boxes, classes, symmetry, camera = upright_room(rng)
    points = keypoints_of(boxes, camera)
    lone = localize_from_objects(points[:1], classes[:1], boxes, classes, symmetry, camera)
    assert lone.pose.T_world_from_cam is None and lone.pose.status.startswith(AMBIGUOUS)
    assert (lone.box_index == -1).all()
    empty = localize_from_objects(np.zeros((0, 9, 2)), [], boxes, classes, symmetry, camera)
    assert empty.pose.status == NOTHING_PREDICTED and empty.n_hypotheses == 0


def test_a_lone_symmetric_object_is_ambiguous_but_a_unique_one_is_not(rng):
    boxes, classes, symmetry, camera = upright_room(rng, n_chairs=1)
    points = keypoints_of(boxes, camera)
    chair = localize_from_objects(points[:1], classes[:1], boxes, classes, symmetry, camera)
    np.testing.assert_allclose(chair.pose.T_world_from_cam, camera.T_world_from_cam, atol=1e-6)
    cabinet = localize_from_objects(points[1:], classes[1:], boxes, classes, symmetry, camera)
    assert cabinet.pose.status.startswith(AMBIGUOUS)  # two corner orders, two camera poses


def test_associate_respects_the_gate_and_is_one_to_one(rng):
    boxes, classes, symmetry, camera = upright_room(rng)
    projected = keypoints_of(boxes, camera)
    # Two predictions on the same chair: only one may take it.
    twice = np.stack([projected[0], projected[0] + 1.0])
    index, _, cost = associate(twice, np.array([0, 0]), projected, classes, symmetry, 20.0)
    assert sorted(index.tolist()) == [-1, 0] and cost <= 1.5
    far = projected[:1] + 25.0
    index, _, _ = associate(far, np.array([0]), projected, classes, symmetry, 20.0)
    assert index.tolist() == [-1]
    with pytest.raises(ValueError, match="gate_px"):
        LocalizeConfig(gate_px=0.0)
    with pytest.raises(ValueError, match="ransac_px"):
        LocalizeConfig(ransac_px=float("nan"))
    with pytest.raises(ValueError, match="ambiguity_margin"):
        LocalizeConfig(ambiguity_margin=-0.1)


def test_a_rival_association_is_ambiguous_only_within_the_margin(rng):
    boxes, classes, symmetry, camera = upright_room(rng)
    points = keypoints_of(boxes, camera)[:2]  # two chairs of four, exact
    # A gate this wide lets the swapped and shifted associations fit both chairs too, at a
    # cost of tens of pixels; the right one costs nothing.
    clear = LocalizeConfig(gate_px=400.0, ambiguity_margin=0.0)
    found = localize_from_objects(points, classes[:2], boxes, classes, symmetry, camera, clear)
    assert found.pose.status == "" and found.box_index.tolist() == [0, 1]
    np.testing.assert_allclose(found.pose.T_world_from_cam, camera.T_world_from_cam, atol=1e-6)
    strict = LocalizeConfig(gate_px=400.0, ambiguity_margin=1e9)
    refused = localize_from_objects(points, classes[:2], boxes, classes, symmetry, camera, strict)
    assert refused.pose.status.startswith(AMBIGUOUS) and (refused.box_index == -1).all()


def test_the_final_pnp_keeps_the_points_within_its_ransac_threshold(rng):
    boxes, classes, symmetry, camera = upright_room(rng)
    points = keypoints_of(boxes, camera) + rng.normal(0.0, 4.0, (len(boxes), 9, 2))
    inliers = {}
    for threshold in (4.0, 40.0):
        config = LocalizeConfig(gate_px=60.0, ransac_px=threshold)
        found = localize_from_objects(points, classes, boxes, classes, symmetry, camera, config)
        assert found.pose.status == ""
        inliers[threshold] = found.pose.n_inliers
    # 4 px noise: a 4 px threshold leaves out a share of the points, 40 px (10 sigma) every one of them.
    assert inliers[4.0] < 0.8 * 9 * len(boxes) and inliers[40.0] == 9 * len(boxes)
