"""The lidar's measurement of a detection: clustering, L-shape orientation, the fitted
centre, the gates, against closed forms and brute force.

Cost: under 1 s on one test worker."""

import math

import numpy as np
import pytest

from workbench.lift import lidar_cluster as lc


def rectangle_sides(centre, length, width, yaw, sides=("front", "left"), n=60):
    """Points on the named sides of a rectangle (front: +x end, left: +y side)."""
    t = np.linspace(-0.5, 0.5, n)
    local = []
    if "front" in sides:
        local.append(np.c_[np.full(n, length / 2), t * width])
    if "left" in sides:
        local.append(np.c_[t * length, np.full(n, width / 2)])
    if "right" in sides:
        local.append(np.c_[t * length, np.full(n, -width / 2)])
    c, s = math.cos(yaw), math.sin(yaw)
    return np.vstack(local) @ np.array([[c, s], [-s, c]]) + centre


@pytest.mark.parametrize("yaw", [0.1, 0.7, -1.2, 2.9])
def test_l_shape_axis_recovers_the_rectangle_orientation(yaw):
    points = rectangle_sides([50.0, 20.0], 30.0, 10.0, yaw)
    points += np.random.default_rng(0).normal(0, 0.02, points.shape)
    axis, along, across = lc.footprint_axis(points)
    diff = (axis - yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4
    assert abs(diff) < math.radians(1.0) and max(along, across) == pytest.approx(30.0, abs=0.3)
    assert lc.resolve_quarter_turn(axis, yaw + 0.3) == pytest.approx(lc.resolve_quarter_turn(yaw, yaw), abs=math.radians(1.0))  # fmt: skip


def test_footprint_centre_from_the_sides_seen():
    centre, yaw = np.array([40.0, -10.0]), 0.4
    # A sensor ahead and to the left sees the front and the left side: both near ends known.
    c, s = math.cos(yaw), math.sin(yaw)
    sensor = centre + np.array([[c, s], [-s, c]]).T @ [60.0, 40.0]
    front = rectangle_sides(centre, 30.0, 10.0, yaw, ("front",))
    left = rectangle_sides(centre, 30.0, 10.0, yaw, ("left",))[30:]  # its front half only
    points = np.vstack([front, left])
    np.testing.assert_allclose(lc.footprint_centre(points, yaw, 30.0, 10.0, sensor), centre, atol=1e-9)  # fmt: skip
    # Broadside: only the left side, the whole of it: the middle along the length.
    sensor = centre + np.array([[c, s], [-s, c]]).T @ [0.0, 60.0]
    side = rectangle_sides(centre, 30.0, 10.0, yaw, ("left",))
    np.testing.assert_allclose(lc.footprint_centre(side, yaw, 30.0, 10.0, sensor), centre, atol=1e-9)  # fmt: skip


def test_largest_cluster_is_a_connected_component():
    rng = np.random.default_rng(2)
    a = rng.normal([0, 0, 20], 0.3, (50, 3))
    b = rng.normal([10, 0, 20], 0.3, (80, 3))
    idx = lc.largest_cluster(np.vstack([a, b]), radius=1.5)
    np.testing.assert_array_equal(idx, np.arange(50, 130))
    assert len(lc.largest_cluster(np.zeros((0, 3)), 1.0)) == 0


def test_measure_gates_and_reasons():
    P = np.array([[500.0, 0, 320, 0], [0, 500.0, 240, 0], [0, 0, 1, 0]])
    T_cam_from_world = np.eye(4)
    # Camera frame = world frame here; the "sea" is z = 0 of the world, so put points above it.
    near = np.c_[np.linspace(-2, 2, 40), np.full(40, 1.0), np.full(40, 20.0)]
    box = np.array([[260.0, 200.0, 380.0, 280.0]])  # u from 270 to 370 for the points
    m = lc.measure(near, T_cam_from_world, box, P, [0.0], np.array([[4.0, 2.0]]), np.array([20.0]))
    assert m.reason[0] == "" and np.isfinite(m.centre[0]).all() and len(m.points[0]) == 40
    far = lc.measure(near, T_cam_from_world, box, P, [0.0], None, np.array([80.0]))
    assert "camera's range" in far.reason[0] and np.isnan(far.centroid[0]).all()
    narrow = lc.measure(near[:5], T_cam_from_world, box, P, [0.0], None, None, lc.LidarClusterConfig(min_points=3))  # fmt: skip
    assert "covers" in narrow.reason[0]
    few = lc.measure(near[:3], T_cam_from_world, box, P, [0.0])
    assert few.reason[0].startswith("too few lidar points (3")


def test_a_long_footprint_fixes_the_quarter_turn_against_a_poor_reference():
    P = np.array([[500.0, 0, 320, 0], [0, 500.0, 240, 0], [0, 0, 1, 0]])
    yaw = 0.3  # the ship's heading in the ground plane (x, y); here the "world" is camera-like
    side = rectangle_sides([0.0, 0.0], 30.0, 8.0, yaw, ("left",), n=80)
    # Put the ground plane (x, y) of the points at camera x and depth z, height above the sea.
    points = np.c_[side[:, 0], side[:, 1] + 60.0, np.full(len(side), 2.0)]
    T = np.array(
        [[1.0, 0, 0, 0], [0, 0, -1, 5.0], [0, 1, 0, 0], [0, 0, 0, 1]]
    )  # z up -> y down, y -> z
    cam = points @ T[:3, :3].T + T[:3, 3]
    h = cam @ P[:, :3].T
    uv = h[:, :2] / h[:, 2:]
    box = np.r_[uv.min(0) - 2, uv.max(0) + 2][None]
    poor = yaw + 1.3  # a camera yaw 75 deg off: the quarter turn alone would be wrong
    m = lc.measure(points, T, box, P, [poor], np.array([[30.0, 8.0]]))
    assert m.reason[0] == ""
    assert abs((m.yaw[0] - yaw + math.pi / 2) % math.pi - math.pi / 2) < math.radians(1.0)
