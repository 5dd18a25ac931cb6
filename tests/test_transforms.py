"""Pose, rotation and quaternion helpers against scipy and closed forms.

Cost: under 1 s on one test worker."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.helpers import random_pose, random_rotation
from workbench.transforms import (
    check_rigid_transform,
    check_rotation,
    compose_poses,
    invert_pose,
    is_rotation,
    matrix_to_quat,
    pose_from_tum,
    pose_to_tum,
    quat_to_matrix,
    transform_points,
)


def test_camera_re_exports_the_pose_helpers():
    import workbench.camera as camera
    import workbench.transforms as transforms

    for name in transforms.__all__:
        assert getattr(camera, name) is getattr(transforms, name)


def test_invert_and_compose(rng):
    A, B = random_pose(rng), random_pose(rng)
    np.testing.assert_allclose(compose_poses(A, invert_pose(A)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(invert_pose(A), np.linalg.inv(A), atol=1e-12)
    np.testing.assert_allclose(compose_poses(A, B), A @ B, atol=0)
    points = rng.normal(size=(10, 3))
    np.testing.assert_allclose(
        transform_points(compose_poses(A, B), points),
        transform_points(A, transform_points(B, points)),
        atol=1e-12,
    )
    np.testing.assert_array_equal(compose_poses(), np.eye(4))


def test_quaternions_match_scipy(rng):
    for _ in range(200):
        q = rng.normal(size=4)
        R = quat_to_matrix(q)
        np.testing.assert_allclose(R, Rotation.from_quat(q).as_matrix(), atol=1e-12)
        back = matrix_to_quat(R)
        assert back[3] >= 0
        q_unit = q / np.linalg.norm(q)
        assert min(np.abs(back - q_unit).max(), np.abs(back + q_unit).max()) < 1e-12


def test_quaternion_edge_cases():
    for R in (np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])):
        np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-15)
    with pytest.raises(ValueError, match="zero norm"):
        quat_to_matrix([0, 0, 0, 0])
    with pytest.raises(ValueError, match="4 finite values"):
        quat_to_matrix([0, 0, 1])


def test_tum_round_trip(rng):
    T = random_pose(rng)
    np.testing.assert_allclose(pose_from_tum(pose_to_tum(T)), T, atol=1e-12)
    values = [1, 2, 3, 0, 0, np.sin(0.25), np.cos(0.25)]  # 0.5 rad about z
    T = pose_from_tum(values)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(T[:2, :2], [[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]])
    with pytest.raises(ValueError, match="expected 7 values"):
        pose_from_tum([1, 2, 3])


def test_rotation_checks(rng):
    R = random_rotation(rng)
    assert is_rotation(R)
    assert not is_rotation(-R)  # a reflection
    assert not is_rotation(2 * R)
    assert not is_rotation(np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="det"):
        check_rotation(-R, "pose.txt")
    with pytest.raises(ValueError, match="pose.txt: not a rotation"):
        check_rotation(R * 1.01, "pose.txt")
    T = random_pose(rng)
    T[3, 0] = 1
    with pytest.raises(ValueError, match="last row"):
        check_rigid_transform(T)


def test_wrap_angle_known_values():
    from workbench.transforms import wrap_angle

    np.testing.assert_allclose(wrap_angle([0.0, np.pi, -np.pi, 3 * np.pi / 2, -7.0, 7.0]),
                               [0.0, -np.pi, -np.pi, -np.pi / 2, -7.0 + 2 * np.pi, 7.0 - 2 * np.pi])  # fmt: skip
