"""Occlusion estimates of the label stage against closed forms: a square seen head-on,
half covered in the instance mask or behind a nearer depth.

Cost: under 1 s on one test worker."""

import math

import numpy as np
import pytest

from workbench.labels.visibility import (
    SilhouetteCaster,
    silhouette_grid,
    visible_fraction_depth,
    visible_fraction_mask,
)
from workbench.structs import Camera, Intrinsics

CAMERA = Camera(Intrinsics(100, 100, 49.5, 49.5, 100, 100))  # at the origin, looking along +z


def square(z: float, half: float = 0.5, n: int = 21):
    """A square of side 2 * half at depth z facing the camera: vertices on an n x n grid and
    its two triangles."""
    xs = np.linspace(-half, half, n)
    X, Y = np.meshgrid(xs, xs)
    grid = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z)])
    corners = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return grid, corners, np.array([[0, 1, 2], [0, 2, 3]])


def test_mask_fraction_counts_vertices_on_the_objects_pixels():
    vertices, _, _ = square(2.0)  # spans u, v in 49.5 +- 25
    mask = np.full((100, 100), 7)
    mask[:, :50] = 3  # the left half of the image shows another object
    fraction = visible_fraction_mask(CAMERA, vertices, mask, 7)
    uv = vertices[:, 0] / 2.0 * 100 + 49.5
    assert fraction == pytest.approx(np.mean(np.round(uv) >= 50))


def test_mask_fraction_is_nan_outside_the_image():
    vertices, _, _ = square(2.0)
    assert math.isnan(visible_fraction_mask(CAMERA, vertices + [10, 0, 0], np.zeros((100, 100)), 0))


@pytest.mark.parametrize("covered", [0.0, 0.25, 0.5])
def test_depth_fraction_against_a_nearer_surface(covered):
    _, corners, faces = square(2.0)
    caster = SilhouetteCaster(corners, faces)
    box_uv = corners[:, :2] / 2.0 * 100 + 49.5
    depth = np.full((100, 100), 5.0, np.float32)  # behind the square: it is visible there
    columns = int(round(24.5 + 50 * covered))  # cover the left `covered` of the square
    depth[:, :columns] = 1.0  # a nearer surface
    fraction, n = visible_fraction_depth(caster, CAMERA, box_uv, depth, max_rays=100_000)
    assert n > 2000
    assert fraction == pytest.approx(1 - covered, abs=0.03)


def test_depth_fraction_counts_no_measurement_as_visible():
    _, corners, faces = square(2.0)
    caster = SilhouetteCaster(corners, faces)
    box_uv = corners[:, :2] / 2.0 * 100 + 49.5
    fraction, _ = visible_fraction_depth(caster, CAMERA, box_uv, np.zeros((100, 100), np.float32))
    assert fraction == 1.0


def test_silhouette_grid_respects_the_ray_budget():
    grid = silhouette_grid(np.array([[-400.0, -400.0], [500.0, 500.0]]), 100, 100, max_rays=1000)
    assert len(grid) <= 1100 and grid.min() >= -300 and grid.max() <= 400


def test_keypoint_flags_from_the_depth_image():
    """COCO flags of the 9 control points: 2 seen, 1 behind a nearer surface or off the image."""
    from workbench.camera import project
    from workbench.labels.pipeline import keypoint_visibility
    from workbench.structs import Box3D

    camera = Camera(Intrinsics(100.0, 100.0, 49.5, 49.5, 100, 100))  # at the origin, looking +z
    box = Box3D([0.0, 0.0, 3.0], [0.4, 0.4, 0.4])  # corners at z 2.8 (front) and 3.2 (back)
    uv, _ = project(camera, box.control_points())
    assert keypoint_visibility(camera, box, uv, None, 0.015).tolist() == [2] * 9
    far_wall = np.full((100, 100), 5.0)
    assert keypoint_visibility(camera, box, uv, far_wall, 0.015).tolist() == [2] * 9
    surface = np.full((100, 100), 3.0)  # the box's own middle: front corners seen, back hidden
    flags = keypoint_visibility(camera, box, uv, surface, 0.015)
    z = box.control_points()[:, 2]
    assert flags[z < 3.0].tolist() == [2, 2, 2, 2] and flags[z > 3.0].tolist() == [1, 1, 1, 1]
    assert flags[8] == 2  # the centre lies on that surface, within the tolerance
    shifted = Box3D([3.0, 0.0, 3.0], [0.4, 0.4, 0.4])  # out of the 90 degree view
    uv_out, _ = project(camera, shifted.control_points())
    assert keypoint_visibility(camera, shifted, uv_out, far_wall, 0.015).tolist() == [1] * 9
