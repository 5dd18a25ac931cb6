"""The floor under the objects: a tilted plane recovered exactly from up-facing background
faces (walls, a raised shelf and objects ignored), none without them; boxes extended to it
by the closed form, left alone outside the gap range; config errors.

Cost: under 1 s on one test worker."""

import numpy as np
import pytest

from data_recipes.common import box as box_mesh
from data_recipes.common import placed
from workbench.boxes import Box3D
from workbench.labels.floor import Floor, FloorConfig, extend_to_floor, fit_floor

PLANE = (0.02, -0.01, 0.05)  # z = a x + b y + c: about 1.3 degrees of tilt


def floor_grid(n=9, extent=3.0, plane=PLANE):
    """A tilted floor of 2 (n-1)^2 triangles facing up, over [-extent, extent]^2."""
    xs = np.linspace(-extent, extent, n)
    x, y = np.meshgrid(xs, xs)
    z = plane[0] * x + plane[1] * y + plane[2]
    vertices = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    faces = []
    for r in range(n - 1):
        for c in range(n - 1):
            i = r * n + c
            faces += [(i, i + 1, i + n + 1), (i, i + n + 1, i + n)]
    return vertices, np.array(faces)


def room(with_shelf=True):
    """Floor, a wall, an optional up-facing shelf 0.8 m up (background) and a crate (an object
    whose top faces up, lower than the shelf)."""
    parts = [(floor_grid(), True), (placed(box_mesh((0.1, 6, 2.5), 2), t=(3, 0, 1.25)), True)]
    if with_shelf:
        parts.append((placed(box_mesh((0.4, 2, 0.02), 2), t=(2.7, 0, 0.8)), True))
    parts.append((placed(box_mesh((0.5, 0.5, 0.3), 2), t=(0, 0, 0.2)), False))
    vertices, faces, background, n = [], [], [], 0
    for (v, f), is_background in parts:
        vertices.append(v)
        faces.append(f + n)
        background.append(np.full(len(v), is_background))
        n += len(v)
    return np.vstack(vertices), np.vstack(faces), np.concatenate(background)


def test_a_tilted_floor_is_recovered_among_walls_shelves_and_objects():
    vertices, faces, background = room()
    floor = fit_floor(vertices, faces, background)
    np.testing.assert_allclose([floor.a, floor.b, floor.c], PLANE, atol=1e-9)
    assert floor.n_vertices == 81
    assert floor.height(1.0, 2.0) == pytest.approx(PLANE[0] + 2 * PLANE[1] + PLANE[2])


def test_no_up_facing_background_is_no_floor():
    vertices, faces, background = room()
    assert fit_floor(vertices, faces, np.zeros_like(background)) is None
    wall = placed(box_mesh((0.1, 6, 2.5), 2), t=(3, 0, 1.25))
    # A box's top faces up: only vertical faces (a wall without its top and bottom) give none.
    v, f = wall
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    sides = f[np.abs(normals[:, 2]) < 1e-9]
    assert fit_floor(v, sides, np.ones(len(v), bool)) is None
    assert fit_floor(v, np.zeros((0, 3), int), np.ones(len(v), bool)) is None


def test_a_floating_box_is_extended_down_to_the_floor():
    floor = Floor(*PLANE, n_vertices=81)
    box = Box3D.from_upright([1.0, 2.0, 0.75], [0.5, 0.4, 0.5], 0.3)  # bottom at 0.5 m
    extended, gap = extend_to_floor(box, floor)
    floor_z = floor.height(1.0, 2.0)
    assert gap == pytest.approx(0.5 - floor_z)
    np.testing.assert_allclose(extended.size, [0.5, 0.4, 1.0 - floor_z])
    np.testing.assert_allclose(extended.center, [1.0, 2.0, (1.0 + floor_z) / 2])
    np.testing.assert_allclose(extended.R, box.R)
    # Its top stays where it was; its bottom is on the floor.
    assert extended.center[2] + extended.size[2] / 2 == pytest.approx(1.0)
    assert extended.center[2] - extended.size[2] / 2 == pytest.approx(floor_z)


@pytest.mark.parametrize("bottom", [PLANE[2], PLANE[2] - 0.05, PLANE[2] + 0.005, 2.0])
def test_a_box_on_below_or_far_above_the_floor_is_left_as_fitted(bottom):
    floor = Floor(0.0, 0.0, PLANE[2], n_vertices=81)
    box = Box3D.from_upright([0.0, 0.0, bottom + 0.25], [0.5, 0.5, 0.5], 0.0)
    extended, gap = extend_to_floor(box, floor)
    assert gap == 0.0 and extended is box


def test_a_tilted_box_and_bad_configs_are_refused():
    tilted = Box3D(np.zeros(3), np.ones(3), np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]]))
    with pytest.raises(ValueError, match="upright"):
        extend_to_floor(tilted, Floor(0, 0, 0, 3))
    for kwargs, words in (({"max_tilt_deg": 0}, "max_tilt_deg"), ({"band_m": 0}, "band_m"),
                          ({"min_gap_m": 2.0, "max_gap_m": 1.0}, "min_gap_m")):  # fmt: skip
        with pytest.raises(ValueError, match=words):
            FloorConfig(**kwargs)
