"""Pose and surface errors against closed forms.

Cost: under 1 s on one test worker."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench.evaluate.poses import (
    aligned_pose_errors,
    relative_pose_error,
    rotation_angle_deg,
    similarity_alignment,
    surface_distances,
)
from workbench.transforms import pose_from_Rt


def test_rotation_and_relative_pose_errors_known_values():
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    assert rotation_angle_deg(R) == pytest.approx(30.0)
    T_true = pose_from_Rt(np.eye(3), [1.0, 0, 0])
    T_est = pose_from_Rt(R, [2.0, 2.0, 0])  # direction 45 degrees off, length ignored
    rotation, direction = relative_pose_error(T_est, T_true)
    assert rotation == pytest.approx(30.0) and direction == pytest.approx(45.0)
    with pytest.raises(ValueError, match="translation is zero"):
        relative_pose_error(np.eye(4), T_true)


def test_similarity_alignment_recovers_a_known_similarity(rng):
    source = rng.normal(size=(30, 3))
    R = Rotation.random(random_state=rng).as_matrix()
    target = 2.5 * source @ R.T + [1.0, -2.0, 0.5]
    S = similarity_alignment(source, target)
    np.testing.assert_allclose(S[:3, :3], 2.5 * R, atol=1e-9)
    np.testing.assert_allclose(S[:3, 3], [1.0, -2.0, 0.5], atol=1e-9)
    with pytest.raises(ValueError, match="at least 3"):
        similarity_alignment(source[:2], target[:2])


def test_aligned_pose_errors_are_zero_for_a_similar_trajectory(rng):
    true = np.array(
        [
            pose_from_Rt(Rotation.random(random_state=rng).as_matrix(), rng.normal(size=3))
            for _ in range(6)
        ]
    )
    R = Rotation.random(random_state=rng).as_matrix()
    S = np.eye(4)
    S[:3, :3], S[:3, 3] = R, [0.3, 0.1, -0.2]
    estimated = np.array([S @ T for T in true])
    estimated[:, :3, 3] *= 0.4  # another scale
    errors = aligned_pose_errors(estimated, true)
    assert errors["position"].max() < 1e-9 and errors["rotation_deg"].max() < 1e-5
    assert errors["scale"] == pytest.approx(2.5)


def test_aligned_pose_errors_on_a_straight_line_use_the_orientations(rng):
    # Centres on one line fix the similarity only up to a turn about it: a camera rig
    # turned 180 degrees about that line has the same centres. The orientations decide.
    true = np.array(
        [pose_from_Rt(Rotation.random(random_state=rng).as_matrix(), [x, 0.0, 2.0])
         for x in (0.0, 0.5, 1.0, 1.5)]
    )  # fmt: skip
    R = Rotation.from_rotvec([0.2, -0.4, 0.9]).as_matrix()
    S = np.eye(4)
    S[:3, :3], S[:3, 3] = 0.5 * R, [1.0, 2.0, 3.0]
    estimated = np.array(
        [pose_from_Rt(R @ T[:3, :3], S[:3, :3] @ T[:3, 3] + S[:3, 3]) for T in true]
    )
    errors = aligned_pose_errors(estimated, true)
    assert errors["position"].max() < 1e-9 and errors["rotation_deg"].max() < 1e-5
    assert errors["scale"] == pytest.approx(2.0)
    # The rig turned 180 degrees about the line is the same trajectory (a similarity of it)
    # with the same centres: aligning the centres alone would call every camera 180
    # degrees off.
    flip = pose_from_Rt(Rotation.from_rotvec([np.pi, 0.0, 0.0]).as_matrix(), [0.0, 0.0, 4.0])
    flipped = np.array([flip @ T for T in true])
    np.testing.assert_allclose(flipped[:, :3, 3], true[:, :3, 3], atol=1e-12)
    assert aligned_pose_errors(flipped, true)["rotation_deg"].max() < 1e-5


def test_surface_distances_to_a_square():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    points = np.array([[0.5, 0.5, 0.3], [2.0, 0.5, 0.0], [0.2, 0.7, -1.0]])
    np.testing.assert_allclose(
        surface_distances(points, vertices, faces), [0.3, 1.0, 1.0], atol=1e-6
    )
