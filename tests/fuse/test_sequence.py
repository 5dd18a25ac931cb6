"""The compiled whole-sequence tracker (``fuse.sequence``) against the stepwise ``Tracker``
(every live track after every frame: ids, counters and states) on random multi-class
sequences with motion, dropouts, false positives, gaps and repeated timestamps, for the
IoU and GIoU associations with and without the young tracks' gate; its Hungarian against
scipy's ``linear_sum_assignment``; its assignment per component against a dense one; the
``track_boxes`` engines; and its errors. The loop compiled and cached by ``make setup``
loads in a fraction of a second; a first compilation adds about 30 s.

Cost: about 6 s on one test worker."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import linear_sum_assignment

from workbench.fuse import _assignment_kernel as assignment
from workbench.fuse.sequence import track_sequence, track_table
from workbench.fuse.tracker import PRESETS, Detections3D, Tracker
from workbench.pipelines.tracking import track_boxes

INTEGER_COLUMNS = ["frame_id", "track_id", "class", "hits", "misses", "matched", "confirmed"]
STATE_COLUMNS = ["cx", "cy", "cz", "sx", "sy", "sz", "yaw", "vx", "vy", "vz"]


def _stepwise(frames, timestamps, frame_ids, config) -> pd.DataFrame:
    tracker = Tracker(config)
    states = []
    for detections, t, f in zip(frames, timestamps, frame_ids, strict=True):
        tracker.step(t, detections)
        states.append(tracker.state_table(f))
    return pd.concat(states, ignore_index=True)


def _random_sequence(rng, n_objects=12, n_frames=40, speed=1.0, dropout=0.2, false_per_frame=0.5):
    """Objects of three classes moving at constant velocity (some faster than their size a
    frame), detected with noise and dropouts, plus uniformly placed false positives."""
    classes = rng.choice(["car", "person", "cone"], n_objects)
    size = np.where(classes[:, None] == "car", [4.0, 1.8, 1.5], np.where(classes[:, None] == "person", [0.6, 0.6, 1.7], [0.4, 0.4, 0.7]))  # fmt: skip
    start = rng.uniform(-30, 30, (n_objects, 3)) * [1, 1, 0]
    velocity = rng.normal(0, speed, (n_objects, 3)) * [1, 1, 0]
    yaw = rng.uniform(-np.pi, np.pi, n_objects)
    frames = []
    for k in range(n_frames):
        seen = rng.random(n_objects) > dropout
        centre = start[seen] + k * velocity[seen] + rng.normal(0, 0.15, (seen.sum(), 3))
        n_false = rng.poisson(false_per_frame)
        centre = np.vstack([centre, rng.uniform(-30, 30, (n_false, 3)) * [1, 1, 0]])
        labels = np.concatenate([classes[seen], rng.choice(["car", "person", "cone"], n_false)])
        sizes = np.vstack([size[seen] * rng.uniform(0.9, 1.1, (seen.sum(), 3)), rng.uniform(0.4, 4, (n_false, 3))])  # fmt: skip
        yaws = np.concatenate([yaw[seen] + rng.normal(0, 0.05, seen.sum()), rng.uniform(-np.pi, np.pi, n_false)])  # fmt: skip
        order = rng.permutation(len(centre))
        frames.append(Detections3D(centre[order], sizes[order], yaws[order], labels[order].astype(object)))  # fmt: skip
    return frames


CONFIGS = {
    "worksite (IoU)": PRESETS["worksite"],
    "kitti (GIoU, young gate)": PRESETS["kitti"],
    "IoU with the young gate": replace(PRESETS["kitti"], association="iou"),
    "GIoU, no young gate, min hits 1": replace(
        PRESETS["kitti"], young_max_speed={}, min_hits=1, max_misses=2
    ),  # fmt: skip
}


def _assert_same_tracks(ours: pd.DataFrame, reference: pd.DataFrame) -> None:
    assert ours.shape == reference.shape
    pd.testing.assert_frame_equal(ours[INTEGER_COLUMNS], reference[INTEGER_COLUMNS], check_dtype=False)  # fmt: skip
    np.testing.assert_allclose(ours[STATE_COLUMNS].to_numpy(), reference[STATE_COLUMNS].to_numpy(), rtol=1e-9, atol=1e-9)  # fmt: skip


@pytest.mark.parametrize("name", list(CONFIGS))
@pytest.mark.parametrize("seed", range(3))
def test_the_compiled_sequence_is_the_stepwise_tracker(name, seed):
    rng = np.random.default_rng(seed)
    frames = _random_sequence(rng, speed=[0.2, 0.6, 2.0][seed])
    # A gap longer than max_misses (every track dropped) and a repeated timestamp (dt = 0).
    frames[20:25] = [Detections3D(np.zeros((0, 3)), np.zeros((0, 3)), [], [])] * 5
    timestamps = np.arange(len(frames)) * 0.1
    timestamps[30] = timestamps[29]
    frame_ids = np.arange(len(frames)) + 100
    config = CONFIGS[name]
    result = track_sequence(frames, timestamps, frame_ids, config)
    reference = _stepwise(frames, timestamps, frame_ids, config)
    # Tracks matched again, coasting, and more tracks than objects (false positives, losses).
    assert (reference["hits"] > 1).any() and (~reference["matched"]).any()
    assert reference["track_id"].nunique() > 12
    _assert_same_tracks(result.tracks, reference)
    # Every detection's track: the one that holds it, matched, in that frame.
    for detections, f, det_track in zip(frames, frame_ids, result.det_track, strict=True):
        assert len(det_track) == len(detections)
        live = result.tracks[(result.tracks["frame_id"] == f) & result.tracks["matched"]]
        assert sorted(det_track.tolist()) == sorted(live["track_id"].tolist())


def test_many_tracks_of_one_class_use_the_components(rng):
    """100 nearby objects of one class: the stepwise tracker's pairs come from a k-d tree
    and its Hungarian runs per component; the compiled one sweeps sorted x."""
    n = 100
    grid = np.stack(np.meshgrid(np.arange(10), np.arange(10)), -1).reshape(-1, 2) * 1.2
    velocity = rng.normal(0, 0.5, (n, 2))
    frames = []
    for k in range(15):
        seen = rng.random(n) > 0.1
        xy = grid[seen] + velocity[seen] * k * 0.1 + rng.normal(0, 0.1, (seen.sum(), 2))
        centre = np.column_stack([xy, np.full(seen.sum(), 0.85)])
        frames.append(Detections3D(centre, np.tile([0.6, 0.6, 1.7], (seen.sum(), 1)), np.zeros(seen.sum()), np.full(seen.sum(), "person", object)))  # fmt: skip
    timestamps, ids = np.arange(15) * 0.1, np.arange(15)
    for config in (PRESETS["worksite"], PRESETS["kitti"]):
        result = track_sequence(frames, timestamps, ids, config)
        _assert_same_tracks(result.tracks, _stepwise(frames, timestamps, ids, config))


@pytest.mark.parametrize("shape", [(1, 1), (4, 4), (3, 7), (7, 3), (12, 12)])
def test_hungarian_is_scipys_optimum(rng, shape):
    for _ in range(20):
        cost = rng.normal(size=shape)
        rows, cols = linear_sum_assignment(cost)
        assigned = assignment.hungarian(cost)
        assert (assigned >= 0).sum() == min(shape)
        assert len(set(assigned[assigned >= 0])) == min(shape)
        ours = cost[np.flatnonzero(assigned >= 0), assigned[assigned >= 0]].sum()
        assert ours == pytest.approx(cost[rows, cols].sum(), abs=1e-12)
        np.testing.assert_array_equal(assigned[rows], cols)  # a unique optimum


def test_assignment_per_component_is_the_dense_optimum(rng):
    n_a, n_b = 40, 35
    weights = np.where(rng.random((n_a, n_b)) < 0.06, rng.uniform(0.01, 1, (n_a, n_b)), 0.0)
    i, j = np.nonzero(weights)
    chosen = assignment.assign_max(n_a, n_b, i, j, weights[i, j])
    rows, cols = linear_sum_assignment(weights, maximize=True)
    best = weights[rows, cols]
    hit = chosen >= 0
    assert weights[i[chosen[hit]], j[chosen[hit]]].sum() == pytest.approx(best.sum(), abs=1e-12)
    assert np.all(i[chosen[hit]] == np.flatnonzero(hit)) and len(set(j[chosen[hit]])) == hit.sum()
    assert set(zip(i[chosen[hit]], j[chosen[hit]], strict=True)) == {(r, c) for r, c, w in zip(rows, cols, best, strict=True) if w > 0}  # fmt: skip


def test_empty_sequences():
    empty = Detections3D(np.zeros((0, 3)), np.zeros((0, 3)), [], [])
    result = track_sequence([], [], [])
    assert result.tracks.empty and list(result.tracks.columns) == INTEGER_COLUMNS[:3] + ["cx", "cy", "cz", "sx", "sy", "sz", "yaw", "vx", "vy", "vz", "hits", "misses", "matched", "confirmed"]  # fmt: skip
    result = track_sequence([empty, empty], [0.0, 0.1], [0, 1])
    assert result.tracks.empty and [len(d) for d in result.det_track] == [0, 0]


def test_errors():
    one = Detections3D(np.zeros((1, 3)), np.ones((1, 3)), [0.0], ["a"])
    with pytest.raises(ValueError, match="'mahalanobis' is not compiled"):
        track_sequence([one], [0.0], [0], PRESETS["harbour"])
    with pytest.raises(ValueError, match="time went backwards"):
        track_sequence([one, one], [1.0, 0.5], [0, 1])
    with pytest.raises(ValueError, match="2 frames, 1 timestamps and 2 frame ids differ"):
        track_sequence([one, one], [0.0], [0, 1])
    with pytest.raises(ValueError, match="timestamps are not finite"):
        track_sequence([one], [np.nan], [0])


def test_a_box_table_is_its_frames(rng):
    frames = _random_sequence(rng, n_frames=12)
    table = _table(frames).sample(frac=1.0, random_state=0)  # rows in any order
    table = pd.concat([table, table.iloc[:3].assign(frame_id=99)])  # a frame not tracked
    ids = np.arange(12)
    result = track_table(table, ids, fps=10.0, config=PRESETS["kitti"])
    in_order = table.sort_values("frame_id", kind="stable")
    by_frame = [Detections3D.from_table(in_order[in_order["frame_id"] == k]) for k in ids]
    _assert_same_tracks(result.tracks, _stepwise(by_frame, ids / 10.0, ids, PRESETS["kitti"]))
    with pytest.raises(ValueError, match="frame_ids must be increasing"):
        track_table(table, [0, 2, 1], fps=10.0)
    with pytest.raises(ValueError, match=r"lack the columns \['yaw'\]"):
        track_table(table.drop(columns="yaw"), ids, fps=10.0)
    with pytest.raises(ValueError, match="column 'cx' is not finite"):
        track_table(table.assign(cx=np.nan), ids, fps=10.0)


def _table(frames) -> pd.DataFrame:
    return pd.concat(
        [pd.DataFrame({"frame_id": k, "class": d.label, "cx": d.center[:, 0], "cy": d.center[:, 1], "cz": d.center[:, 2],
                       "sx": d.size[:, 0], "sy": d.size[:, 1], "sz": d.size[:, 2], "yaw": d.yaw}) for k, d in enumerate(frames)],
        ignore_index=True,
    )  # fmt: skip


def test_track_boxes_engines_agree(rng):
    table = _table(_random_sequence(rng, n_frames=25))
    for config in (PRESETS["kitti"], replace(PRESETS["kitti"], coasting_frames=1)):
        compiled = track_boxes(table, config, fps=10.0, fill_gaps=1, engine="compiled")
        stepwise = track_boxes(table, config, fps=10.0, fill_gaps=1, engine="stepwise")
        assert len(compiled.output) and compiled.frames_per_second > 0
        _assert_same_tracks(compiled.output, stepwise.output)
    # "auto" runs the association that is not compiled stepwise.
    harbour = replace(PRESETS["harbour"], measurement_std={"default": 0.3})
    assert len(track_boxes(table, harbour, fps=10.0).output)
    with pytest.raises(ValueError, match="'mahalanobis' is not compiled"):
        track_boxes(table, harbour, engine="compiled")
    with pytest.raises(ValueError, match="engine must be one of"):
        track_boxes(table, config, engine="numba")
