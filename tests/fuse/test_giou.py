"""GIoU of upright boxes against closed forms and a brute-force reference (the exact
polytope IoU and scipy's Qhull of the footprints); its reach bound; the per-class GIoU
assignment against a dense Hungarian on every pair; the tracker keeping a pedestrian that
moves further than its size each frame (by GIoU, or by the young tracks' speed gate and
two-point start), reporting coasting tracks, and filling the gaps a match closes.

Cost: about 3 s on one test worker."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.spatial import ConvexHull

from workbench.boxes import iou_3d, iou_3d_upright
from workbench.fuse.association import assign_per_class_giou
from workbench.fuse.giou import (
    footprint_corners,
    footprint_hull_area,
    giou_3d_upright,
    giou_reach,
    upright_corners,
)
from workbench.fuse.tracker import PRESETS, Detections3D, Tracker, TrackerConfig
from workbench.pipelines.tracking import track_boxes
from workbench.structs import Box3D


def _reference_giou(ca, sa, ya, cb, sb, yb):
    """IoU from the exact polytope clipping, hull from Qhull, heights by hand."""
    a, b = Box3D.from_upright(ca, sa, ya), Box3D.from_upright(cb, sb, yb)
    iou = iou_3d(a, b)
    union = (np.prod(sa) + np.prod(sb)) / (1 + iou)
    corners = np.concatenate([footprint_corners(ca[None], sa[None], np.array([ya]))[0],
                              footprint_corners(cb[None], sb[None], np.array([yb]))[0]])  # fmt: skip
    top = max(ca[2] + sa[2] / 2, cb[2] + sb[2] / 2)
    bottom = min(ca[2] - sa[2] / 2, cb[2] - sb[2] / 2)
    hull = ConvexHull(corners).volume * (top - bottom)
    return iou - (hull - union) / hull


def test_known_values():
    unit = np.ones((1, 3))
    zero = np.zeros((1, 3))
    assert giou_3d_upright(zero, unit, [0.3], zero, unit, [0.3])[0] == pytest.approx(1.0)
    # Touching cubes: IoU 0, hull = union: GIoU 0. One metre apart: hull 3, union 2.
    assert giou_3d_upright(zero, unit, [0], [[1, 0, 0]], unit, [0])[0] == pytest.approx(0.0, abs=1e-12)  # fmt: skip
    assert giou_3d_upright(zero, unit, [0], [[2, 0, 0]], unit, [0])[0] == pytest.approx(-1 / 3)
    # Stacked with a gap of 1: the height range 3 times the 1 x 1 footprint.
    assert giou_3d_upright(zero, unit, [0], [[0, 0, 2]], unit, [0])[0] == pytest.approx(-1 / 3)
    # Half overlapping along x: IoU 1/3, hull = union.
    assert giou_3d_upright(zero, unit, [0], [[0.5, 0, 0]], unit, [0])[0] == pytest.approx(1 / 3)
    # Two unit squares, one turned by 45 deg about the same centre: a regular octagon of
    # circumradius 1 / sqrt(2), area 2 sqrt(2) R^2.
    assert footprint_hull_area(zero, unit, [0], zero, unit, [np.pi / 4])[0] == pytest.approx(np.sqrt(2))  # fmt: skip


def test_matches_the_reference_on_random_pairs(rng):
    n = 400
    ca = rng.uniform(-3, 3, (n, 3)) * [1, 1, 0.3]
    cb = ca + rng.uniform(-2.5, 2.5, (n, 3)) * [1, 1, 0.4]
    sa, sb = rng.uniform(0.2, 2.0, (n, 3)), rng.uniform(0.2, 2.0, (n, 3))
    ya, yb = rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)
    ours = giou_3d_upright(ca, sa, ya, cb, sb, yb)
    reference = np.array(
        [_reference_giou(ca[k], sa[k], ya[k], cb[k], sb[k], yb[k]) for k in range(n)]
    )
    np.testing.assert_allclose(ours, reference, atol=1e-9)
    assert np.all((ours >= -1) & (ours <= 1)) and (ours < 0).any() and (ours > 0).any()
    # Symmetric, and far from the origin the same as near it.
    np.testing.assert_allclose(giou_3d_upright(cb, sb, yb, ca, sa, ya), ours, atol=1e-9)
    np.testing.assert_allclose(giou_3d_upright(ca + 1e5, sa, ya, cb + 1e5, sb, yb), ours, atol=1e-6)


def test_upright_corners_are_the_boxes_corners(rng):
    centre, size, yaw = rng.normal(size=(5, 3)), rng.uniform(0.2, 3, (5, 3)), rng.uniform(-3, 3, 5)
    corners = upright_corners(centre, size, yaw)
    assert corners.shape == (5, 8, 3)
    for k in range(5):
        expected = Box3D.from_upright(centre[k], size[k], yaw[k]).corners()
        assert sorted(map(tuple, np.round(corners[k], 9))) == sorted(
            map(tuple, np.round(expected, 9))
        )
    np.testing.assert_allclose(corners[:, :4, :2], footprint_corners(centre, size, yaw))


def test_shapes_and_errors():
    assert giou_3d_upright(np.zeros((0, 3)), np.zeros((0, 3)), [], np.zeros((0, 3)), np.zeros((0, 3)), []).shape == (0,)  # fmt: skip
    with pytest.raises(ValueError, match="differ in length"):
        giou_3d_upright(np.zeros((2, 3)), np.ones((2, 3)), [0, 0], np.zeros((1, 3)), np.ones((1, 3)), [0])  # fmt: skip
    with pytest.raises(ValueError, match="center_b is not finite"):
        giou_3d_upright(np.zeros((1, 3)), np.ones((1, 3)), [0], [[np.nan, 0, 0]], np.ones((1, 3)), [0])  # fmt: skip
    with pytest.raises(ValueError, match=r"min_giou must lie in \(-1, 1\]"):
        giou_reach(np.ones(3), np.ones(3), -1.0)


@pytest.mark.parametrize("threshold", [-0.6, -0.4, -0.2, 0.0, 0.3])
def test_no_pair_beyond_the_reach_reaches_the_threshold(rng, threshold):
    n = 3000
    ca = np.zeros((n, 3))
    cb = rng.uniform(-12, 12, (n, 3)) * [1, 1, 0.1]
    sa, sb = rng.uniform(0.3, 4.0, (n, 3)), rng.uniform(0.3, 4.0, (n, 3))
    ya, yb = rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)
    giou = giou_3d_upright(ca, sa, ya, cb, sb, yb)
    beyond = np.hypot(cb[:, 0], cb[:, 1]) > giou_reach(sa, sb, threshold)
    assert beyond.sum() > 100 and np.all(giou[beyond] < threshold)


def _dense_assignment(ca, sa, ya, la, cb, sb, yb, lb, thresholds):
    """Every pair's GIoU, the margin over its class threshold, one dense Hungarian."""
    n, m = len(ca), len(cb)
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    giou = giou_3d_upright(ca[i.ravel()], sa[i.ravel()], ya[i.ravel()], cb[j.ravel()], sb[j.ravel()], yb[j.ravel()]).reshape(n, m)  # fmt: skip
    threshold = np.array([thresholds.get(c, thresholds["default"]) for c in la])[:, None]
    margin = np.where((la[:, None] == lb[None]) & (giou >= threshold), giou - threshold + 1e-9, 0.0)
    r, c = linear_sum_assignment(margin, maximize=True)
    keep = margin[r, c] > 0
    return margin[r[keep], c[keep]].sum(), len(r[keep])


@pytest.mark.parametrize("n", [8, 90])  # 90 x 90 pairs of a class: the k-d tree path
def test_assignment_equals_a_dense_hungarian(rng, n):
    ca = rng.uniform(-20, 20, (n, 3)) * [1, 1, 0.05]
    sa = rng.uniform(0.4, 3.0, (n, 3))
    ya = rng.uniform(-np.pi, np.pi, n)
    la = np.where(np.arange(n) % 3 == 0, "Pedestrian", "Car")
    cb = ca + rng.normal(0, 0.8, (n, 3)) * [1, 1, 0.05]
    sb, yb, lb = sa * rng.uniform(0.9, 1.1, (n, 3)), ya + rng.normal(0, 0.1, n), la.copy()
    thresholds = {"default": -0.2, "Pedestrian": -0.4}
    matches, scores, ious = assign_per_class_giou(ca, sa, ya, la, cb, sb, yb, lb, thresholds)
    best, count = _dense_assignment(ca, sa, ya, la, cb, sb, yb, lb, thresholds)
    threshold = np.array([thresholds.get(c, thresholds["default"]) for c in la[matches[:, 0]]])
    assert len(matches) == count
    assert (scores - threshold + 1e-9).sum() == pytest.approx(best, abs=1e-7)
    assert np.all(la[matches[:, 0]] == lb[matches[:, 1]]) and np.all(np.diff(matches[:, 0]) > 0)
    np.testing.assert_allclose(ious, iou_3d_upright(ca[matches[:, 0]], sa[matches[:, 0]], ya[matches[:, 0]], cb[matches[:, 1]], sb[matches[:, 1]], yb[matches[:, 1]]))  # fmt: skip
    np.testing.assert_allclose(scores, giou_3d_upright(ca[matches[:, 0]], sa[matches[:, 0]], ya[matches[:, 0]], cb[matches[:, 1]], sb[matches[:, 1]], yb[matches[:, 1]]))  # fmt: skip


def _walker(n_frames=20, step=1.0):
    """A 0.6 m pedestrian moving ``step`` metres a frame (further than its own size)."""
    return [Detections3D([[k * step, 5.0, 0.9]], [[0.6, 0.6, 1.8]], [0.0], ["Pedestrian"]) for k in range(n_frames)]  # fmt: skip


def _track_ids(config, frames):
    tracker = Tracker(config)
    return [int(tracker.step(k / 10, d).det_track[0]) for k, d in enumerate(frames)]


def test_giou_keeps_a_pedestrian_that_iou_loses():
    base = replace(PRESETS["kitti"], min_giou={"default": -0.2, "Pedestrian": -0.4}, young_max_speed={})  # fmt: skip
    assert len(set(_track_ids(replace(base, association="giou"), _walker()))) == 1
    # Every frame a new track: no two boxes overlap.
    assert len(set(_track_ids(replace(base, association="iou"), _walker()))) == 20


def test_young_tracks_are_matched_by_speed_and_start_their_velocity():
    base = replace(PRESETS["kitti"], association="iou", young_max_speed={"default": 12.0})
    # 1 m a frame at 10 frames/s is 10 m/s: within 12 m/s the second box joins the first and
    # the velocity it starts lets IoU follow; at 8 m/s every frame is a new track.
    assert len(set(_track_ids(base, _walker()))) == 1
    assert len(set(_track_ids(replace(base, young_max_speed={"default": 8.0}), _walker()))) == 20
    tracker = Tracker(base)
    for k, d in enumerate(_walker(2)):
        tracker.step(k / 10, d)
    np.testing.assert_allclose(tracker.x[0, 3:], [10.0, 0.0, 0.0], atol=1e-9)  # two-point start
    np.testing.assert_allclose(tracker.x[0, :3], [1.0, 5.0, 0.9], atol=1e-9)
    sigma2 = base.measurement_std["default"] ** 2
    assert tracker.P[0, 3, 3] == pytest.approx(2 * sigma2 / 0.1**2)
    assert tracker.P[0, 0, 3] == pytest.approx(sigma2 / 0.1)


def test_coasting_tracks_are_reported_at_their_prediction_when_asked():
    frames = _walker(12, step=0.2)
    rows = [
        {"frame_id": k, "class": "Pedestrian", "cx": d.center[0, 0], "cy": d.center[0, 1], "cz": d.center[0, 2],
         "sx": 0.6, "sy": 0.6, "sz": 1.8, "yaw": 0.0}
        for k, d in enumerate(frames) if k != 6
    ]  # fmt: skip
    import pandas as pd

    detections = pd.DataFrame(rows)
    plain = track_boxes(detections, PRESETS["kitti"], fps=10.0, frames=list(range(12)))
    coasting = track_boxes(detections, replace(PRESETS["kitti"], coasting_frames=1), fps=10.0, frames=list(range(12)))  # fmt: skip
    assert 6 not in set(plain.output["frame_id"])
    at_6 = coasting.output[coasting.output["frame_id"] == 6]
    assert len(at_6) == 1 and not at_6["matched"].iloc[0]
    assert at_6["cx"].iloc[0] == pytest.approx(1.2, abs=0.1)  # predicted along its path
    assert len(set(coasting.output["track_id"])) == 1


def test_coasting_is_reported_only_inside_the_cameras_view():
    """A pedestrian walking out of a camera's view, missed once inside it (frame 4) and last
    seen at frame 9: with one coasting frame, the dropout's prediction is reported, and the
    one past its end only without the view rule (it lies outside the image by then)."""
    import pandas as pd

    from workbench.dataio.kitti import RECT_FROM_UPRIGHT
    from workbench.pipelines.tracking import camera_view
    from workbench.structs import Camera, Intrinsics

    rows = [
        {"frame_id": k, "class": "Pedestrian", "cx": 0.5 * k, "cy": 5.0, "cz": 0.9, "sx": 0.6, "sy": 0.6, "sz": 1.8, "yaw": 0.0}
        for k in range(10) if k != 4
    ]  # fmt: skip
    detections, every = pd.DataFrame(rows), list(range(13))
    camera = Camera(Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480))  # looking along +y
    view = camera_view(camera, RECT_FROM_UPRIGHT)
    assert list(view(detections.assign(cx=[0.0, 3.0, 3.6, 3.9, 4.5, 5.0, 6.0, -3.6, -4.0]))) == [True] * 3 + [False] * 3 + [False, True, False]  # fmt: skip
    config = replace(PRESETS["kitti"], coasting_frames=1)
    confirmed = [k for k in range(2, 10) if k != 4]
    everywhere = track_boxes(detections, config, fps=10.0, frames=every)
    in_view = track_boxes(detections, config, fps=10.0, frames=every, coasting_view=view)
    assert sorted(everywhere.output["frame_id"]) == sorted(confirmed + [4, 10])
    assert sorted(in_view.output["frame_id"]) == sorted(confirmed + [4])


def test_gaps_closed_by_a_match_are_filled_and_track_ends_are_not():
    import pandas as pd

    frames = _walker(14, step=0.2)
    missing = {6, 9, 10}  # a gap of one frame, then one of two; the track ends after frame 13
    rows = [
        {"frame_id": k, "class": "Pedestrian", "cx": d.center[0, 0], "cy": d.center[0, 1], "cz": d.center[0, 2],
         "sx": 0.6, "sy": 0.6, "sz": 1.8, "yaw": 0.0}
        for k, d in enumerate(frames) if k not in missing
    ]  # fmt: skip
    detections = pd.DataFrame(rows)
    every = list(range(17))
    reported = {}
    for gaps in (0, 1, 2):
        result = track_boxes(detections, PRESETS["kitti"], fps=10.0, frames=every, fill_gaps=gaps)
        reported[gaps] = sorted(result.output["frame_id"])
        assert len(set(result.output["track_id"])) == 1
    confirmed = [k for k in range(2, 14) if k not in missing]
    assert reported[0] == confirmed
    assert reported[1] == sorted(confirmed + [6])
    assert reported[2] == sorted(confirmed + [6, 9, 10])  # never frames 14-16, past its end
    with pytest.raises(ValueError, match="fill_gaps must be >= 0"):
        track_boxes(detections, PRESETS["kitti"], fill_gaps=-1)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"min_giou": {"Car": -0.2}}, "min_giou needs a 'default' entry"),
        ({"min_giou": {"default": -1.0}}, r"min_giou: values must lie in \(-1, 1\]"),
        ({"min_giou": {"default": float("nan")}}, r"min_giou: values must lie in \(-1, 1\]"),
        ({"coasting_frames": -1}, "coasting_frames must be >= 0"),
        ({"young_max_speed": {"Car": 20.0}}, "young_max_speed needs a 'default' entry"),
        (
            {"young_max_speed": {"default": 0.0}},
            "young_max_speed needs a 'default' entry and positive",
        ),
        ({"association": "distance"}, "association must be one of"),
    ],
)
def test_config_errors(change, message):
    with pytest.raises(ValueError, match=message):
        TrackerConfig(**change)
