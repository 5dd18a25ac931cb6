"""Per-class Hungarian assignment on IoU_vol against brute force; the tracker's life cycle
(confirmation after 3 detections, drop after 3 misses, sizes averaged, classes kept apart).

Cost: under 1 s on one test worker."""

import itertools
from dataclasses import replace

import numpy as np
import pytest

from workbench.boxes import iou_3d_upright
from workbench.fuse.association import assign_max_iou, assign_per_class, candidate_pairs
from workbench.fuse.tracker import PRESETS, Detections3D, Tracker, TrackerConfig


def _random_boxes(rng, n, spread=2.0):
    return (
        rng.uniform(-spread, spread, (n, 3)) * [1, 1, 0.2],
        rng.uniform(0.3, 1.2, (n, 3)),
        rng.uniform(-np.pi, np.pi, n),
        rng.choice(["a", "b"], n),
    )


def _brute_force(ca, sa, ya, la, cb, sb, yb, lb, min_iou):
    """Best summed IoU over every one-to-one partial assignment (same class, IoU >= min)."""
    n, m = len(ca), len(cb)
    iou = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            if la[i] == lb[j]:
                v = iou_3d_upright(ca[i], sa[i], ya[i], cb[j], sb[j], yb[j])[0]
                iou[i, j] = v if v >= min_iou else 0.0
    best = 0.0
    k = min(n, m)
    for cols in itertools.permutations(range(m), k) if n <= m else []:
        best = max(best, sum(iou[i, c] for i, c in enumerate(cols)))
    for rows in itertools.permutations(range(n), k) if n > m else []:
        best = max(best, sum(iou[r, j] for j, r in enumerate(rows)))
    return best, iou


@pytest.mark.parametrize("seed", range(12))
def test_assignment_is_the_brute_force_optimum(seed):
    rng = np.random.default_rng(seed)
    n, m = rng.integers(1, 6), rng.integers(1, 6)
    ca, sa, ya, la = _random_boxes(rng, n, 1.0)
    cb, sb, yb, lb = _random_boxes(rng, m, 1.0)
    matches, ious = assign_per_class(ca, sa, ya, la, cb, sb, yb, lb, min_iou=0.05)
    best, iou = _brute_force(ca, sa, ya, la, cb, sb, yb, lb, 0.05)
    assert ious.sum() == pytest.approx(best, abs=1e-9)
    assert len(set(matches[:, 0])) == len(matches) == len(set(matches[:, 1]))
    for (i, j), v in zip(matches, ious, strict=True):
        assert la[i] == lb[j] and v >= 0.05 and iou[i, j] == pytest.approx(v)


def test_components_give_the_dense_optimum_on_many_boxes():
    rng = np.random.default_rng(5)
    ca, sa, ya, la = _random_boxes(rng, 150, 20.0)
    cb = ca + rng.normal(0, 0.15, ca.shape)
    sb, yb = sa * rng.uniform(0.9, 1.1, sa.shape), ya + rng.normal(0, 0.1, len(ya))
    i, j = candidate_pairs(ca, sa, cb, sb)
    assert len(i) < 150 * 150 / 10  # the k-d tree leaves most pairs out
    iou = iou_3d_upright(ca[i], sa[i], ya[i], cb[j], sb[j], yb[j])
    sparse, sparse_iou = assign_max_iou(150, 150, i, j, iou, 0.01)
    from scipy.optimize import linear_sum_assignment

    dense = np.zeros((150, 150))
    dense[i, j] = np.where(iou >= 0.01, iou, 0)
    r, c = linear_sum_assignment(dense, maximize=True)
    assert dense[sparse[:, 0], sparse[:, 1]].sum() == pytest.approx(dense[r, c].sum(), abs=1e-9)
    np.testing.assert_array_equal(sparse_iou, dense[sparse[:, 0], sparse[:, 1]])


def test_candidate_pairs_keep_every_overlapping_pair():
    rng = np.random.default_rng(1)
    ca, sa, ya, _ = _random_boxes(rng, 90, 6.0)
    cb, sb, yb, _ = _random_boxes(rng, 80, 6.0)
    i, j = candidate_pairs(ca, sa, cb, sb)
    kept = set(zip(i.tolist(), j.tolist(), strict=True))
    ii, jj = np.meshgrid(np.arange(90), np.arange(80), indexing="ij")
    iou = iou_3d_upright(ca[ii.ravel()], sa[ii.ravel()], ya[ii.ravel()], cb[jj.ravel()], sb[jj.ravel()], yb[jj.ravel()])  # fmt: skip
    overlapping = set(zip(ii.ravel()[iou > 0].tolist(), jj.ravel()[iou > 0].tolist(), strict=True))
    assert overlapping <= kept


def _det(centres, label="cone", size=(0.4, 0.4, 0.7)):
    centres = np.atleast_2d(centres).astype(float)
    return Detections3D(centres, np.tile(size, (len(centres), 1)), np.zeros(len(centres)), [label] * len(centres))  # fmt: skip


def test_track_is_confirmed_after_three_detections_and_dropped_after_three_misses():
    tracker = Tracker(TrackerConfig())
    confirmed_at = None
    for k in range(5):
        step = tracker.step(k / 30, _det([1.0, 0.0, 0.35]))
        if len(step.confirmed):
            confirmed_at = k
    assert confirmed_at == 2 and tracker.hits.tolist() == [5]
    dropped_at = None
    for k in range(5, 10):
        step = tracker.step(k / 30, _det(np.zeros((0, 3))))
        if len(step.dropped):
            dropped_at = k
            break
    assert dropped_at == 7 and len(tracker) == 0


def test_sizes_are_averaged_and_classes_never_mix():
    tracker = Tracker()
    sizes = [(0.4, 0.4, 0.7), (0.5, 0.3, 0.8), (0.3, 0.5, 0.6)]
    for k, size in enumerate(sizes):
        tracker.step(k / 30, _det([1.0, 0, 0.35], size=size))
    np.testing.assert_allclose(tracker.size[0], np.mean(sizes, axis=0))
    # A detection of another class at the same place starts its own track.
    step = tracker.step(3 / 30, _det([1.0, 0, 0.35], label="bucket"))
    assert not step.det_matched[0] and len(tracker) == 2


def test_a_moving_object_is_followed_and_its_velocity_estimated():
    config = TrackerConfig(acceleration_std={"default": 1.0}, measurement_std={"default": 0.02})
    tracker = Tracker(config)
    rng = np.random.default_rng(0)
    for k in range(60):
        t = k / 30
        tracker.step(t, _det([0.8 * t + rng.normal(0, 0.02), 0, 0.9], label="person", size=(0.4, 0.3, 1.8)))  # fmt: skip
    assert len(tracker) == 1 and tracker.hits[0] == 60
    assert tracker.x[0, 3] == pytest.approx(0.8, abs=0.1)


def test_errors():
    with pytest.raises(ValueError, match="default"):
        TrackerConfig(measurement_std={"person": 0.1})
    with pytest.raises(ValueError, match="min_hits"):
        TrackerConfig(min_hits=0)
    tracker = Tracker()
    tracker.step(1.0, _det([0, 0, 0]))
    with pytest.raises(ValueError, match="backwards"):
        tracker.step(0.5, _det([0, 0, 0]))
    with pytest.raises(ValueError, match="not finite"):
        _det([np.nan, 0, 0])


def test_mahalanobis_assignment_equals_brute_force_and_gates():
    import itertools

    from workbench.fuse.association import assign_mahalanobis

    rng = np.random.default_rng(7)
    for _ in range(10):
        n_a, n_b = rng.integers(1, 5), rng.integers(1, 5)
        mean = rng.uniform(0, 20, (n_a, 3))
        cov = np.stack([np.diag(rng.uniform(0.5, 4.0, 3)) for _ in range(n_a)])
        point = rng.uniform(0, 20, (n_b, 3))
        gate = 11.345
        matches, d2 = assign_mahalanobis(mean, cov, ["c"] * n_a, point, ["c"] * n_b, gate)
        full = np.array([[(p - m) @ np.linalg.inv(S) @ (p - m) for p in point] for m, S in zip(mean, cov, strict=True)])  # fmt: skip
        np.testing.assert_allclose(d2, full[matches[:, 0], matches[:, 1]])
        assert np.all(d2 <= gate)
        # Brute force: the most gated pairs first, then the least summed distance.
        best = (0, 0.0)
        for k in range(min(n_a, n_b), 0, -1):
            for rows in itertools.permutations(range(n_a), k):
                for cols in itertools.combinations(range(n_b), k):
                    pairs = [(r, c) for r, c in zip(rows, cols, strict=True) if full[r, c] <= gate]
                    if len(pairs) < k:
                        continue
                    cost = sum(full[r, c] for r, c in pairs)
                    if k > best[0] or (k == best[0] and cost < best[1]):
                        best = (k, cost)
        assert len(matches) == best[0]
        if best[0]:
            assert d2.sum() == pytest.approx(best[1])


def test_mahalanobis_tracker_holds_a_jumpy_track_that_iou_loses():
    rng = np.random.default_rng(3)
    truth = np.array([100.0, 20.0, 2.0])
    configs = {
        name: replace(PRESETS["harbour"], association=name) for name in ("iou", "mahalanobis")
    }
    tracks = {}
    for name, config in configs.items():
        tracker = Tracker(config)
        ids = set()
        for k in range(30):
            centre = (
                truth + [0.3 * k, 0, 0] + rng.normal(0, [6.0, 6.0, 0.0])
            )  # metres off, a 9 m boat
            det = Detections3D(centre[None], [[9.0, 3.0, 2.5]], [0.0], ["small_craft"])
            ids |= set(tracker.step(0.1 * k, det).det_track.tolist())
        tracks[name] = len(ids)
    assert tracks["mahalanobis"] == 1 and tracks["iou"] > 5
