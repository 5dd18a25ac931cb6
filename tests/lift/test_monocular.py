"""The correspondence constraint (ship thesis Eq. 3.19-3.25) against a per-configuration
numpy loop, closed-form recoveries, truncation and the choice criteria.

Cost: under 1 s on one test worker."""

import numpy as np
import pytest

from workbench.lift import monocular as mono
from workbench.transforms import wrap_angle

K = np.array([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]])
P = np.hstack([K, K @ np.array([[0.06], [-0.001], [0.003]])])  # KITTI-like P2 = K [I | t]
IMAGE = (1242, 375)


def projected_box(location, hwl, rotation_y, P=P):
    corners = mono.box_corners(np.atleast_2d(hwl), np.atleast_1d(rotation_y))[0] + location
    h = corners @ P[:, :3].T + P[:, 3]
    uv = h[:, :2] / h[:, 2:]
    return np.r_[uv.min(0), uv.max(0)]


def random_objects(rng, n):
    hwl = np.c_[rng.uniform(1.4, 1.8, n), rng.uniform(1.5, 1.9, n), rng.uniform(3.5, 4.8, n)]
    location = np.c_[rng.uniform(-8, 8, n), rng.uniform(1.4, 1.8, n), rng.uniform(8, 40, n)]
    rotation_y = rng.uniform(-np.pi, np.pi, n)
    boxes = np.stack([projected_box(location[i], hwl[i], rotation_y[i]) for i in range(n)])
    return boxes, hwl, rotation_y, location


def test_configuration_tables_nest():
    tables = {c: mono.configuration_table(c) for c in mono.CONFIGURATION_SETS}
    for c, table in tables.items():
        assert table.shape == (c, 4)
        assert len({tuple(row) for row in table}) == c
    as_set = {c: {tuple(row) for row in t} for c, t in tables.items()}
    assert as_set[256] <= as_set[1024] <= as_set[4096]
    assert set(tables[256][:, 1]) == set(mono.TOP_CORNERS)
    assert set(tables[256][:, 3]) == set(mono.BOTTOM_CORNERS)
    with pytest.raises(ValueError, match="configurations"):
        mono.configuration_table(64)


def test_box_corners_are_box3d_corners():
    from workbench.dataio.kitti import box_from_kitti

    hwl, ry, loc = np.array([1.5, 1.7, 4.2]), 0.7, np.array([2.0, 1.6, 20.0])
    corners = mono.box_corners(hwl[None], [ry])[0] + loc
    box = box_from_kitti(*hwl, *loc, ry)
    np.testing.assert_allclose(corners, box.corners(), atol=1e-12)
    assert np.allclose(corners[list(mono.BOTTOM_CORNERS), 1], loc[1])  # y down: bottom at y
    assert np.allclose(corners[list(mono.TOP_CORNERS), 1], loc[1] - hwl[0])


def loop_solution(box, corners, P, configuration, used=(True,) * 4):
    """Eq. 3.24-3.25 written out, one configuration at a time."""
    A, b = [], []
    for r, (corner, side) in enumerate(zip(configuration, box, strict=True)):
        if not used[r]:
            continue
        i = mono.SIDE_ROW[r]
        M = np.hstack([np.eye(3), corners[corner][:, None]])
        M = np.vstack([M, [0, 0, 0, 1]])
        KM = P @ M  # 3 x 4: P [I, R X; 0, 1]
        A.append(KM[i, :3] - KM[2, :3] * side)
        b.append(KM[2, 3] * side - KM[i, 3])
    return np.linalg.lstsq(np.array(A), np.array(b), rcond=None)[0]


@pytest.mark.parametrize("configurations", [256, 1024])
def test_batched_least_squares_equals_loop(configurations):
    rng = np.random.default_rng(3)
    boxes, hwl, ry, _ = random_objects(rng, 4)
    boxes = boxes + rng.normal(0, 2.0, boxes.shape)  # not exactly consistent: a real residual
    corners = mono.box_corners(hwl, ry)
    table = mono.configuration_table(configurations)
    used = np.array([[True, True, True, True], [False, True, True, True],
                     [True, True, True, False], [True, True, True, True]])  # fmt: skip
    T = mono.candidate_translations(boxes, corners, P, table, used)
    for n in range(len(boxes)):
        for c in rng.choice(len(table), 40, replace=False):
            ref = loop_solution(boxes[n], corners[n], P, table[c], used[n])
            np.testing.assert_allclose(T[n, c], ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("configurations", mono.CONFIGURATION_SETS)
def test_exact_boxes_give_the_true_location(configurations):
    boxes, hwl, ry, location = random_objects(np.random.default_rng(0), 12)
    found = mono.kitti_translation(boxes, hwl, ry, P, configurations=configurations)
    np.testing.assert_allclose(found, location, atol=1e-6)


def test_truncated_side_is_left_out_and_location_still_found():
    hwl, ry = np.array([1.5, 1.7, 4.2]), 0.4
    location = np.array([-9.0, 1.6, 12.0])  # left of the image: the box leaves at x = 0
    box = projected_box(location, hwl, ry)
    assert box[0] < 0
    clipped = box.copy()
    clipped[0] = 0.0
    config = mono.MonocularConfig()
    result = mono.solve_translation(clipped[None], hwl[None], [ry], P, config, image_size=IMAGE)
    assert result.sides_used[0].tolist() == [False, True, True, True]
    np.testing.assert_allclose(result.location[0], location, atol=1e-6)
    # Without the truncation handling the cut side pulls the solution away.
    naive = mono.solve_translation(clipped[None], hwl[None], [ry], P, config)
    assert np.linalg.norm(naive.location[0] - location) > 0.1


def test_box_cut_on_both_x_sides_is_refused_with_reason():
    box = np.array([0.0, 100.0, IMAGE[0] - 1.0, 300.0])
    result = mono.solve_translation(
        box[None], [[3, 2.5, 20]], [0.0], P, mono.MonocularConfig(), image_size=IMAGE
    )
    assert not result.valid[0] and np.isnan(result.location[0]).all()
    assert "truncated" in result.reason[0] and "x_min" in result.reason[0]


def test_lidar_reference_picks_nearest_candidate():
    boxes, hwl, ry, location = random_objects(np.random.default_rng(5), 6)
    config = mono.MonocularConfig(criterion="lidar")
    reference = location + np.random.default_rng(1).uniform(-0.3, 0.3, location.shape)
    result = mono.solve_translation(boxes, hwl, ry, P, config, reference=reference)
    distance = np.linalg.norm(result.candidates - reference[:, None], axis=-1)
    distance[~result.in_front] = np.inf
    np.testing.assert_array_equal(
        np.linalg.norm(result.location - reference, axis=1), distance.min(axis=1)
    )
    with pytest.raises(ValueError, match="reference or points"):
        mono.solve_translation(boxes, hwl, ry, P, config)


def test_lidar_points_on_the_true_box_choose_it():
    boxes, hwl, ry, location = random_objects(np.random.default_rng(8), 5)
    boxes = boxes + np.random.default_rng(2).normal(0, 3.0, boxes.shape)  # noisy 2D boxes
    points = []
    for i in range(5):
        corners = mono.box_corners(hwl[i][None], [ry[i]])[0] + location[i]
        points.append(corners[[2, 3, 6, 7]] * 0.5 + corners[[0, 1, 4, 5]] * 0.5)  # side midpoints
    config = mono.MonocularConfig(criterion="lidar")
    by_points = mono.solve_translation(boxes, hwl, ry, P, config, points=points)
    by_fit = mono.solve_translation(boxes, hwl, ry, P)
    err_points = np.linalg.norm(by_points.location - location, axis=1)
    err_fit = np.linalg.norm(by_fit.location - location, axis=1)
    assert err_points.mean() <= err_fit.mean()
    d = mono.point_box_distances(location[:, None], hwl, ry, points)
    np.testing.assert_allclose(d, 0.0, atol=1e-9)  # points on the true box: distance 0


def test_point_box_distance_known_values():
    d = mono.point_box_distances(
        np.array([[[0.0, 1.0, 10.0]]]), [[2.0, 2.0, 4.0]], [0.0],
        [np.array([[0.0, 0.0, 10.0], [3.0, 0.0, 10.0], [0.0, 0.0, 13.0]])],
    )  # fmt: skip
    np.testing.assert_allclose(d, [[(0.0 + 1.0 + 2.0) / 3]])


def test_yaw_conversions_round_trip_and_match_kitti_alpha():
    rng = np.random.default_rng(4)
    x, z = rng.uniform(-10, 10, 50), rng.uniform(5, 40, 50)
    u = K[0, 0] * x / z + K[0, 2]
    rotation_y = rng.uniform(-np.pi, np.pi, 50)
    Pc = np.hstack([K, np.zeros((3, 1))])
    alpha = mono.local_yaw(rotation_y, u, Pc)
    expected = wrap_angle(rotation_y - np.arctan2(x, z))  # KITTI's alpha
    np.testing.assert_allclose(alpha, expected, atol=1e-12)
    np.testing.assert_allclose(
        wrap_angle(mono.global_yaw(alpha, u, Pc) - rotation_y), 0, atol=1e-12
    )


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="not finite"):
        mono.kitti_translation([[0, 0, np.nan, 10]], [[1, 1, 1]], [0], P)
    with pytest.raises(ValueError, match="positive"):
        mono.kitti_translation([[0, 0, 10, 10]], [[1, 0, 1]], [0], P)
    with pytest.raises(ValueError, match="criterion"):
        mono.MonocularConfig(criterion="closest")


def test_world_camera_box_round_trip_and_projection():
    from workbench.structs import Box3D
    from workbench.transforms import invert_pose, pose_from_Rt

    body_to_cam = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    yaw_cam = 0.3
    Rz = np.array([[np.cos(yaw_cam), -np.sin(yaw_cam), 0], [np.sin(yaw_cam), np.cos(yaw_cam), 0], [0, 0, 1]])  # fmt: skip
    T_world_from_cam = pose_from_Rt(Rz @ body_to_cam.T, [5.0, -2.0, 8.0])
    center = np.array([[60.0, 10.0, 4.0], [30.0, -5.0, 1.0]])
    size = np.array([[30.0, 10.0, 8.0], [8.0, 3.0, 2.0]])
    yaw = np.array([1.0, -2.5])
    hwl, loc, ry = mono.camera_boxes_from_upright(center, size, yaw, invert_pose(T_world_from_cam))
    # The KITTI box's corners are the world box's corners seen from the camera.
    for i in range(2):
        world = Box3D.from_upright(center[i], size[i], yaw[i]).corners()
        cam = (world - T_world_from_cam[:3, 3]) @ T_world_from_cam[:3, :3]
        ours = mono.box_corners(hwl[i][None], [ry[i]])[0] + loc[i]
        distance = np.linalg.norm(ours[:, None] - cam[None], axis=-1)
        assert np.all(distance.min(axis=1) < 1e-9) and np.all(distance.min(axis=0) < 1e-9)
    c2, s2, y2 = mono.upright_from_camera_boxes(hwl, loc, ry, T_world_from_cam)
    np.testing.assert_allclose(c2, center, atol=1e-9)
    np.testing.assert_allclose(s2, size, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(y2 - yaw), 0, atol=1e-12)
