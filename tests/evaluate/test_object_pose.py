"""The thesis' per-object metrics (ADD, ADD-S, diameter, pose errors, corner order) against
closed forms and brute force.

Cost: under 1 s on one test worker."""

import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench.boxes import symmetric_orders
from workbench.evaluate.object_pose import (
    add_error,
    add_s_error,
    corner_order_error,
    object_diameter,
    object_pose_errors,
)
from workbench.transforms import pose_from_Rt


def _square_ring(n: int = 40) -> np.ndarray:
    """Points on the four sides of a unit square at z = 0 and z = 1: 4-fold symmetric."""
    t = np.linspace(-0.5, 0.5, n, endpoint=False)
    sides = [np.c_[t, np.full(n, -0.5)], np.c_[np.full(n, 0.5), t],
             np.c_[-t, np.full(n, 0.5)], np.c_[np.full(n, -0.5), -t]]  # fmt: skip
    ring = np.concatenate(sides)
    return np.concatenate([np.c_[ring, np.zeros(len(ring))], np.c_[ring, np.ones(len(ring))]])


def test_add_of_a_translation_is_its_length_and_zero_for_the_true_pose():
    vertices = np.random.default_rng(0).normal(size=(50, 3))
    T = pose_from_Rt(Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix(), [1, 2, 3])
    shifted = T.copy()
    shifted[:3, 3] += [0.03, 0.0, 0.04]
    assert add_error(vertices, T, T) == pytest.approx(0.0, abs=1e-12)
    assert add_error(vertices, T, shifted) == pytest.approx(0.05)
    assert add_s_error(vertices, T, shifted) <= add_error(vertices, T, shifted)


def test_add_s_forgives_a_symmetric_turn_that_add_counts():
    vertices = _square_ring()
    turn = pose_from_Rt(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [0, 0, 0])
    identity = np.eye(4)
    assert add_s_error(vertices, identity, turn) == pytest.approx(0.0, abs=1e-9)
    assert add_error(vertices, identity, turn) > 0.3


def test_diameter_is_the_farthest_pair_by_brute_force():
    rng = np.random.default_rng(1)
    vertices = rng.normal(size=(300, 3)) * [1.0, 0.5, 0.2]
    brute = max(np.linalg.norm(a - b) for a, b in itertools.combinations(vertices, 2))
    assert object_diameter(vertices) == pytest.approx(brute)
    line = np.c_[np.linspace(0, 2, 7), np.zeros(7), np.zeros(7)]  # no hull: every pair
    assert object_diameter(line) == pytest.approx(2.0)
    assert object_diameter(np.zeros((1, 3))) == 0.0


def test_object_pose_errors_known_rotation_and_translation():
    T = pose_from_Rt(np.eye(3), [0, 0, 2])
    R = Rotation.from_euler("y", 25, degrees=True).as_matrix()
    estimated = pose_from_Rt(R, [0.1, 0, 2])
    rotation, translation = object_pose_errors(T, estimated, [0, 0, 0])
    assert rotation == pytest.approx(25.0)
    assert translation == pytest.approx(0.1)
    # The centre's camera position under a rotation about the camera: R c + t.
    _, moved = object_pose_errors(T, estimated, [0, 0, 1])
    assert moved == pytest.approx(np.linalg.norm(R @ [0, 0, 1] + [0.1, 0, 2] - [0, 0, 3]))


def test_corner_order_error_counts_corners_in_the_wrong_place():
    truth = np.array([[0, 0], [10, 0], [10, 10], [0, 10], [1, -20], [11, -20], [11, -10],
                      [1, -10], [5, -5]], float)  # fmt: skip
    assert corner_order_error(truth + 0.5, truth) == 0.0
    swapped = truth.copy()
    swapped[[0, 1]] = swapped[[1, 0]]
    assert corner_order_error(swapped, truth) == pytest.approx(2 / 8)
    turned = truth[symmetric_orders("4-fold")[1]]
    assert corner_order_error(turned, truth, "4-fold") == 0.0
    assert corner_order_error(turned, truth, "none") == 1.0


def test_errors_name_the_bad_input():
    with pytest.raises(ValueError, match="no vertices"):
        add_error(np.zeros((0, 3)), np.eye(4), np.eye(4))
    with pytest.raises(ValueError, match="vertices: row 1 is not finite"):
        add_s_error(np.array([[0, 0, 0], [np.nan, 0, 0]]), np.eye(4), np.eye(4))
    with pytest.raises(ValueError, match=r"expected shape \(N, 3\)"):
        object_diameter(np.zeros((4, 2)))
