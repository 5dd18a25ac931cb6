"""Accumulation across a track's frames (fuse.accumulate) and the building model's fitted and
merged objects: thinning against a brute-force voxel count, a box seen from two sides
against its truth, the post-fit merge's bookkeeping, and the notebook's picture of a
detection's object points.

Cost: under 1 s on one test worker."""

import math

import numpy as np
import pytest

from workbench.boxes import iou_3d_upright
from workbench.fuse.accumulate import FusedPoints, thin
from workbench.fuse.building_model import BuildingModel
from workbench.lift.ground import GroundPlane
from workbench.lift.object_points import PointLiftConfig

FLOOR = GroundPlane(np.array([0.0, 0.0, 1.0]), 0.0, 1.0, 0.0)


def test_thin_keeps_one_point_per_voxel_whatever_the_order():
    rng = np.random.default_rng(1)
    points = rng.uniform(0, 0.1, (2000, 3))
    kept = thin(points, 0.02)
    keys = {tuple(k) for k in np.floor(points / 0.02).astype(int).tolist()}
    assert len(kept) == len(keys) == len({tuple(k) for k in np.floor(kept / 0.02).astype(int).tolist()})  # fmt: skip
    again = thin(points[::-1], 0.02)
    np.testing.assert_array_equal(np.floor(again / 0.02), np.floor(kept / 0.02))


def _face(x0, x1, y0, y1, n=400, rng=None):
    """Points of a vertical face from (x0, y0) to (x1, y1), 0 to 0.9 m high."""
    t, h = rng.uniform(0, 1, n), rng.uniform(0.0, 0.9, n)
    return np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0), h])


def test_two_views_of_two_faces_give_the_whole_box():
    rng = np.random.default_rng(0)
    fused = FusedPoints()
    # A 0.6 x 0.4 x 0.9 box at (3, 0): the front face seen from (0, 0), the side from (3, -3).
    fused.add(_face(2.7, 2.7, -0.2, 0.2, rng=rng), np.array([0.0, 0.0, 1.0]), 0.0, FLOOR, 0.01)
    fused.add(_face(2.7, 3.3, -0.2, -0.2, rng=rng), np.array([3.0, -3.0, 1.0]), 0.0, FLOOR, 0.01)
    box = fused.box(None, PointLiftConfig(robust_fraction=0.0))
    iou = iou_3d_upright(box.center[None], box.size[None], np.array([box.yaw]),
                         np.array([[3.0, 0.0, 0.45]]), np.array([[0.6, 0.4, 0.9]]), np.zeros(1))  # fmt: skip
    assert iou[0] > 0.9
    assert len(fused.origins) == 2 and fused.ground().offset == pytest.approx(0.0)
    assert FusedPoints().box(None, PointLiftConfig()) is None


def test_refit_and_merge_objects_keep_the_books():
    model = BuildingModel("s")
    a = model.spawn(3, 10, "bin", [0, 0, 0.5], [0.5, 0.5, 1.0], 0.0)
    b = model.spawn(4, 11, "bin", [2, 0, 0.5], [0.5, 0.5, 1.0], 0.0)
    model.spawn(4, 12, "cone", [0, 0, 0.3], [0.3, 0.3, 0.6], 0.0)
    assert model.best_overlap() is None  # the cone is another class, b is far
    model.refit(9, b, [0.05, 0.0, 0.5], [0.5, 0.5, 1.0], math.radians(3))
    assert model.best_overlap() == (a, b)
    model.merge_objects(9, a, b)
    table = model.table()
    assert list(table["object_id"]) == [0, 2] and table.loc[0, "track_ids"] == [10, 11]
    assert table.loc[0, "cx"] == pytest.approx(0.025) and table.loc[0, "first_frame"] == 3
    events = model.event_table()
    assert list(events["event"]) == ["spawned", "spawned", "spawned", "fitted", "merged"]
    assert events["iou"].iloc[-1] > 0.8
    model.update(10, 11, [0.0, 0.0, 0.5], [0.5, 0.5, 1.0])  # b's track now updates a
    assert model.event_table()["object_id"].iloc[-1] == a


def test_object_points_figure_draws_the_points_and_both_boxes():
    from workbench.fuse.plots import object_points_figure
    from workbench.structs import Box3D

    box = Box3D.from_upright([1.0, 2.0, 0.5], [0.4, 0.2, 1.0], 0.3)
    points = np.random.default_rng(0).normal([1.0, 2.0, 0.5], 0.05, (50, 3))
    fig = object_points_figure(points, box, box, "t")
    assert [t.name for t in fig.data] == ["object points", "geometric box", "truth"]
    edges = np.column_stack([fig.data[1].x, fig.data[1].y, fig.data[1].z]).astype(float)
    drawn = edges[np.all(np.isfinite(edges), axis=1)]
    assert len(drawn) == 24  # 12 edges, 2 ends each, each a corner of the box
    corners = box.corners()
    assert all(np.min(np.linalg.norm(corners - p, axis=1)) < 1e-9 for p in drawn)
    assert len(object_points_figure(np.zeros((0, 3)), box).data) == 1
