"""Boxes: the corner order, yaw round trips, transforms, validation, and 2D / 3D IoU against
closed forms and Monte Carlo.

Cost: about 3 s on one test worker."""

import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.helpers import random_pose, random_rotation
from workbench.boxes import (
    Box3D,
    intersection_volume,
    iou_2d,
    iou_3d,
    iou_3d_matrix,
    iou_3d_upright,
    nms_2d,
    nms_3d,
    rotated_rectangle_intersection_area,
)
from workbench.camera import transform_points


def random_box(rng, upright=False, spread=1.0) -> Box3D:
    center = rng.uniform(-spread, spread, 3)
    size = rng.uniform(0.3, 3.0, 3)
    if upright:
        return Box3D.from_upright(center, size, rng.uniform(-np.pi, np.pi))
    return Box3D(center, size, random_rotation(rng))


# ----------------------------------------------------------------------------- Box3D


def test_corner_order_follows_architecture():
    box = Box3D([0, 0, 0], [2, 4, 6])
    expected = np.array(
        [
            [-1, -2, -3],
            [1, -2, -3],
            [1, 2, -3],
            [-1, 2, -3],
            [-1, -2, 3],
            [1, -2, 3],
            [1, 2, 3],
            [-1, 2, 3],
        ],
        dtype=float,
    )
    np.testing.assert_array_equal(box.corners(), expected)
    cp = box.control_points()
    assert cp.shape == (9, 3)
    np.testing.assert_array_equal(cp[8], [0, 0, 0])


def test_upright_yaw_round_trip(rng):
    for yaw in rng.uniform(-np.pi, np.pi, 50):
        box = Box3D.from_upright([1, 2, 3], [1, 2, 3], yaw)
        assert box.is_upright()
        assert math.isclose(box.yaw, yaw, abs_tol=1e-12)
        np.testing.assert_allclose(box.R, Rotation.from_euler("z", yaw).as_matrix(), atol=1e-15)
    tilted = Box3D([0, 0, 0], [1, 1, 1], Rotation.from_euler("x", 0.3).as_matrix())
    assert not tilted.is_upright()
    with pytest.raises(ValueError, match="not upright"):
        _ = tilted.yaw


def test_transform_by_pose_moves_corners(rng):
    box = random_box(rng)
    T = random_pose(rng)
    moved = box.transformed(T)
    np.testing.assert_allclose(moved.corners(), transform_points(T, box.corners()), atol=1e-12)
    assert math.isclose(iou_3d(box, moved.transformed(np.linalg.inv(T))), 1.0, rel_tol=1e-12)


def test_box_validation():
    with pytest.raises(ValueError, match="non-negative"):
        Box3D([0, 0, 0], [1, -1, 1])
    with pytest.raises(ValueError, match="not a rotation"):
        Box3D([0, 0, 0], [1, 1, 1], np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="finite"):
        Box3D([0, np.nan, 0], [1, 1, 1])
    with pytest.raises(ValueError, match="shape"):
        Box3D([0, 0], [1, 1, 1])


# ----------------------------------------------------------------------------- 2D IoU


def test_iou_2d_known_values():
    a = np.array([[0, 0, 2, 2], [0, 0, 1, 1]], dtype=float)
    b = np.array([[1, 1, 3, 3], [0, 0, 2, 2], [5, 5, 6, 6], [1, 1, 1, 1]], dtype=float)
    iou = iou_2d(a, b)
    assert iou.shape == (2, 4)
    np.testing.assert_allclose(iou[0], [1 / 7, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(iou[1], [0.0, 0.25, 0.0, 0.0])


def test_iou_2d_errors():
    with pytest.raises(ValueError, match="row 0 has x2 < x1"):
        iou_2d([[2, 0, 1, 1]], [[0, 0, 1, 1]])
    with pytest.raises(ValueError, match=r"expected shape \(N, 4\)"):
        iou_2d(np.zeros((2, 3)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="not finite"):
        iou_2d([[0, 0, np.nan, 1]], [[0, 0, 1, 1]])


# ----------------------------------------------------------------------------- 3D IoU


def test_axis_aligned_closed_form(rng):
    for _ in range(200):
        ca, cb = rng.uniform(-1, 1, (2, 3))
        sa, sb = rng.uniform(0.2, 2.0, (2, 3))
        overlap = np.clip(
            np.minimum(ca + sa / 2, cb + sb / 2) - np.maximum(ca - sa / 2, cb - sb / 2), 0, None
        )
        inter = float(np.prod(overlap))
        expected = inter / (np.prod(sa) + np.prod(sb) - inter)
        got = iou_3d(Box3D(ca, sa), Box3D(cb, sb))
        assert math.isclose(got, expected, rel_tol=1e-12, abs_tol=1e-15)


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_rotated_square_closed_form(axis):
    # A cube and the same cube turned 45 degrees about one axis: the cross-section is a
    # regular octagon of area 2 (sqrt 2 - 1) s^2, so IoU = 1 / sqrt(2).
    cube = Box3D([3.0, -2.0, 1.0], [2.0, 2.0, 2.0])
    turned = Box3D(cube.center, cube.size, Rotation.from_euler(axis, 45, degrees=True).as_matrix())
    assert math.isclose(
        intersection_volume(cube, turned), 2 * (math.sqrt(2) - 1) * 8, rel_tol=1e-12
    )
    assert math.isclose(iou_3d(cube, turned), 1 / math.sqrt(2), rel_tol=1e-12)


def monte_carlo_intersection(a: Box3D, b: Box3D, n: int, rng) -> float:
    local = rng.uniform(-0.5, 0.5, (n, 3)) * a.size
    points = local @ a.R.T + a.center
    in_b = np.abs((points - b.center) @ b.R) <= 0.5 * b.size
    return a.volume * float(np.mean(np.all(in_b, axis=1)))


def test_matches_monte_carlo_on_random_oriented_pairs(rng):
    checked = 0
    while checked < 6:
        a, b = random_box(rng, spread=0.5), random_box(rng, spread=0.5)
        exact = intersection_volume(a, b)
        if exact < 0.1 * min(a.volume, b.volume):
            continue  # too little overlap for a 1 % Monte Carlo estimate
        mc = monte_carlo_intersection(a, b, 1_000_000, rng)
        assert abs(exact - mc) <= 0.01 * mc
        iou_mc = mc / (a.volume + b.volume - mc)
        assert abs(iou_3d(a, b) - iou_mc) <= 0.01 * iou_mc
        checked += 1


def test_identity_is_exactly_one_also_far_from_origin(rng):
    for offset in (0.0, 1e5):
        for _ in range(20):
            box = random_box(rng)
            box = Box3D(box.center + offset, box.size, box.R)
            assert iou_3d(box, box) == 1.0
            copy = Box3D(box.center.copy(), box.size.copy(), box.R.copy())
            assert iou_3d(box, copy) == 1.0
            # A nearly identical box far from the origin: no precision lost to the offset.
            shift = np.array([1e-6, 0, 0])
            moved = Box3D(box.center + box.R @ shift, box.size, box.R)
            expected = (box.size[0] - 1e-6) / (box.size[0] + 1e-6)
            assert math.isclose(iou_3d(box, moved), expected, rel_tol=1e-8)


def test_degenerate_and_disjoint_give_zero(rng):
    flat = Box3D([0, 0, 0], [1, 1, 0])
    cube = Box3D([0, 0, 0], [1, 1, 1])
    assert iou_3d(flat, cube) == 0.0
    assert iou_3d(flat, flat) == 0.0
    assert iou_3d(Box3D([0, 0, 0], [0, 0, 0]), cube) == 0.0
    touching = Box3D([1, 0, 0], [1, 1, 1])
    assert iou_3d(cube, touching) == 0.0
    far = Box3D([10, 0, 0], [1, 1, 1], random_rotation(rng))
    assert iou_3d(cube, far) == 0.0
    v = iou_3d_upright([[0, 0, 0]], [[1, 1, 0]], [0.0], [[0, 0, 0]], [[1, 1, 1]], [0.0])
    assert v.tolist() == [0.0]


def test_never_above_one_never_nan(rng):
    values = []
    for _ in range(300):
        a = random_box(rng, spread=0.3)
        # Nested and coincident-face cases alongside random ones.
        b = (
            random_box(rng, spread=0.3)
            if rng.random() < 0.7
            else Box3D(a.center, a.size * 0.5, a.R)
        )
        values.append(iou_3d(a, b))
    values = np.array(values)
    assert np.all(np.isfinite(values)) and values.max() <= 1.0 and values.min() >= 0.0


def test_nested_box_iou_is_volume_ratio(rng):
    for _ in range(20):
        outer = random_box(rng)
        inner = Box3D(outer.center, outer.size * 0.5, outer.R)
        assert math.isclose(iou_3d(outer, inner), 0.125, rel_tol=1e-12)


def test_upright_fast_path_matches_exact_path(rng):
    a = [random_box(rng, upright=True, spread=1.5) for _ in range(40)]
    b = [random_box(rng, upright=True, spread=1.5) for _ in range(30)]
    fast = iou_3d_matrix(a, b)
    assert fast.shape == (40, 30)
    exact = np.array([[iou_3d(x, y) for y in b] for x in a])
    np.testing.assert_allclose(fast, exact, atol=1e-12)
    assert (fast > 0).sum() > 100  # the comparison covers many overlapping pairs


def test_rotated_rectangle_area_matches_opencv(rng):
    n = 300
    ca, cb = rng.uniform(-1, 1, (2, n, 2))
    sa, sb = rng.uniform(0.5, 2.5, (2, n, 2))
    ta, tb = rng.uniform(-np.pi, np.pi, (2, n))
    ours = rotated_rectangle_intersection_area(ca, sa, ta, cb, sb, tb)
    for i in range(n):
        r1 = (tuple(ca[i]), tuple(sa[i]), math.degrees(ta[i]))
        r2 = (tuple(cb[i]), tuple(sb[i]), math.degrees(tb[i]))
        kind, pts = cv2.rotatedRectangleIntersection(r1, r2)
        ref = 0.0 if pts is None or len(pts) < 3 else cv2.contourArea(cv2.convexHull(pts))
        assert abs(ours[i] - ref) <= 1e-4 * max(ref, 1.0)  # cv2 works in float32


def test_iou_matrix_mixed_orientation_and_empty(rng):
    a = [random_box(rng), random_box(rng, upright=True)]
    b = [random_box(rng)]
    assert iou_3d_matrix(a, b).shape == (2, 1)
    assert iou_3d_matrix([], b).shape == (0, 1)


# ----------------------------------------------------------------------------- NMS


def test_nms_2d_greedy():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 10.5]], float)
    scores = np.array([0.9, 0.8, 0.7, 0.95])
    keep = nms_2d(boxes, scores, iou_threshold=0.5)
    assert keep.tolist() == [3, 2]
    # Class-aware: a box of another class is not suppressed.
    keep = nms_2d(boxes, scores, 0.5, classes=[0, 1, 0, 0])
    assert keep.tolist() == [3, 1, 2]
    # Threshold 1: nothing suppressed except exact duplicates above 1 (none).
    assert sorted(nms_2d(boxes, scores, 1.0).tolist()) == [0, 1, 2, 3]


def test_nms_2d_matches_bruteforce_reference(rng):
    for _ in range(20):
        xy = rng.uniform(0, 50, (60, 2))
        wh = rng.uniform(5, 30, (60, 2))
        boxes = np.hstack([xy, xy + wh])
        scores = rng.random(60)
        keep = nms_2d(boxes, scores, 0.4)
        # Reference straight from the definition.
        remaining = list(np.argsort(-scores, kind="stable"))
        ref = []
        while remaining:
            i = remaining.pop(0)
            ref.append(i)
            remaining = [j for j in remaining if iou_2d(boxes[i], boxes[j])[0, 0] <= 0.4]
        assert keep.tolist() == ref


def test_nms_3d_suppresses_duplicates(rng):
    base = [random_box(rng, upright=True, spread=0) for _ in range(1)][0]
    far = Box3D(base.center + [10, 0, 0], base.size, base.R)
    nudged = Box3D(base.center + [0.01, 0, 0], base.size, base.R)
    keep = nms_3d([base, nudged, far], [0.5, 0.9, 0.1], iou_threshold=0.5)
    assert keep.tolist() == [1, 2]
    keep = nms_3d([base, nudged, far], [0.5, 0.9, 0.1], 0.5, classes=["a", "b", "a"])
    assert keep.tolist() == [1, 0, 2]


def test_nms_errors():
    with pytest.raises(ValueError, match="2 boxes but 1 scores"):
        nms_2d([[0, 0, 1, 1], [0, 0, 1, 1]], [0.5])
    with pytest.raises(ValueError, match="not finite"):
        nms_2d([[0, 0, 1, 1]], [np.nan])
    with pytest.raises(ValueError, match="iou_threshold"):
        nms_2d([[0, 0, 1, 1]], [0.5], iou_threshold=1.5)
