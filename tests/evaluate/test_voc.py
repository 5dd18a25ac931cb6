"""VOC average precision: a hand-worked case, the formula as the reference, difficult and
duplicate detections, the devkit's +1 areas, classes without truth, and bad input.

Cost: under 1 s on one test worker."""

import numpy as np
import pandas as pd
import pytest

from workbench.evaluate.plots import plot_pr_curves
from workbench.evaluate.voc import evaluate_voc, mean_ap_over_thresholds, voc_ap


def frames(gt_rows, det_rows):
    gt = pd.DataFrame(gt_rows, columns=["image_id", "class", "x1", "y1", "x2", "y2", "difficult"])
    det = pd.DataFrame(det_rows, columns=["image_id", "class", "score", "x1", "y1", "x2", "y2"])
    return gt, det


def reference_ap(tp, n_gt, eleven_point):
    """Straight from the definitions, for detections already in score order."""
    tp = np.asarray(tp, float)
    rec = np.cumsum(tp) / n_gt
    prec = np.cumsum(tp) / np.arange(1, len(tp) + 1)
    if eleven_point:
        return (
            sum(
                max([p for p, r in zip(prec, rec, strict=True) if r >= t], default=0.0)
                for t in np.linspace(0, 1, 11)
            )
            / 11
        )
    # Area under the envelope: sum over recall steps of the best precision at recall >= r.
    ap, prev = 0.0, 0.0
    for i, r in enumerate(rec):
        if r > prev:
            ap += (r - prev) * max(prec[i:])
            prev = r
    return ap


def test_hand_worked_case():
    # 3 truth boxes in 2 images; detections in score order: TP, FP, TP, FP(duplicate), TP.
    gt, det = frames(
        [
            (1, "a", 0, 0, 10, 10, False),
            (1, "a", 20, 20, 30, 30, False),
            (2, "a", 0, 0, 10, 10, False),
        ],
        [
            (1, "a", 0.9, 0, 0, 10, 10),
            (2, "a", 0.8, 50, 50, 60, 60),
            (1, "a", 0.7, 20, 20, 30, 30),
            (1, "a", 0.6, 0, 0, 10, 10),
            (2, "a", 0.5, 0, 0, 10, 10),
        ],
    )
    res07 = evaluate_voc(gt, det, 0.5, "voc07")
    row = res07.per_class.iloc[0]
    assert (row.tp, row.fp, row.n_gt) == (3, 2, 3)
    # precision 1, 1/2, 2/3, 1/2, 3/5 at recall 1/3, 1/3, 2/3, 2/3, 1.
    # 11-point: r in {0..0.3}: 1 (4 points); {0.4..0.6}: 2/3 (3); {0.7..1.0}: 3/5 (4).
    assert row.ap == pytest.approx((4 * 1 + 3 * 2 / 3 + 4 * 3 / 5) / 11, abs=1e-15)
    res = evaluate_voc(gt, det, 0.5, "voc")
    assert res.per_class.iloc[0].ap == pytest.approx(
        1 / 3 * 1 + 1 / 3 * 2 / 3 + 1 / 3 * 3 / 5, abs=1e-15
    )


@pytest.mark.parametrize("seed", range(30))
def test_matches_reference_from_the_formula(seed):
    rng = np.random.default_rng(seed)
    n_gt = int(rng.integers(1, 20))
    tp = rng.random(int(rng.integers(1, 40))) < 0.5
    rec = np.cumsum(tp) / n_gt
    prec = np.cumsum(tp) / np.arange(1, len(tp) + 1)
    assert voc_ap(rec, prec, True) == pytest.approx(reference_ap(tp, n_gt, True), abs=1e-12)
    assert voc_ap(rec, prec, False) == pytest.approx(reference_ap(tp, n_gt, False), abs=1e-12)


def test_difficult_is_neither_and_duplicates_are_false_positives():
    gt, det = frames(
        [(1, "a", 0, 0, 10, 10, True), (1, "a", 20, 20, 30, 30, False)],
        [(1, "a", 0.9, 0, 0, 10, 10), (1, "a", 0.8, 20, 20, 30, 30), (1, "a", 0.7, 20, 20, 30, 30)],
    )
    row = evaluate_voc(gt, det).per_class.iloc[0]
    assert (row.tp, row.fp, row.n_gt) == (1, 1, 1)


def test_plus_one_reproduces_the_devkit_areas():
    # Continuous: IoU = 39.6 / 81 = 0.489; devkit +1 pixel: 54 / 100 = 0.54.
    gt, det = frames([(1, "a", 0, 0, 9, 9, False)], [(1, "a", 1.0, 0, 0, 9, 4.4)])
    assert evaluate_voc(gt, det).per_class.iloc[0].tp == 0
    assert evaluate_voc(gt, det, plus_one=True).per_class.iloc[0].tp == 1


def test_class_without_ground_truth_is_nan_and_excluded():
    gt, det = frames(
        [(1, "a", 0, 0, 10, 10, False)], [(1, "a", 0.9, 0, 0, 10, 10), (1, "b", 0.9, 0, 0, 10, 10)]
    )
    res = evaluate_voc(gt, det)
    b = res.per_class.set_index("class").loc["b"]
    assert np.isnan(b.ap) and b.note == "no ground truth"
    assert res.mean_ap == pytest.approx(1.0, abs=1e-15)


def test_mean_ap_over_thresholds_and_plot():
    gt, det = frames([(1, "a", 0, 0, 10, 10, False)], [(1, "a", 0.9, 0, 0, 10, 6.5)])  # IoU 0.65
    table = mean_ap_over_thresholds(gt, det)
    a = table.set_index("class").loc["a"]
    assert a["AP@0.6"] == pytest.approx(1.0, abs=1e-15) and a["AP@0.7"] == 0.0
    assert a["mean"] == pytest.approx(5 / 7)
    assert table.iloc[-1]["class"] == "mAP"
    figure = plot_pr_curves(evaluate_voc(gt, det).pr_curves())
    assert len(figure.data) == 1


def test_bad_input():
    gt, det = frames([(1, "a", 0, 0, 10, 10, False)], [(1, "a", np.nan, 0, 0, 10, 10)])
    with pytest.raises(ValueError, match="non-finite score"):
        evaluate_voc(gt, det)
    gt, det = frames([(1, "a", 10, 0, 0, 10, False)], [])
    with pytest.raises(ValueError, match="ground truth: row 0 has x2 < x1"):
        evaluate_voc(gt, det)
    with pytest.raises(ValueError, match="metric"):
        evaluate_voc(gt, det, metric="coco")


def test_mark_ignored_flags_with_reasons():
    from workbench.evaluate.voc import mark_ignored

    gt, det = frames(
        [
            (1, "a", 0, 0, 10, 10, False),
            (1, "a", 20, 20, 30, 30, False),
            (1, "a", 40, 40, 42, 42, False),
        ],
        [(1, "a", 0.9, 20, 20, 30, 30)],
    )
    gt["visibility"] = [1.0, 0.2, 1.0]
    flagged = mark_ignored(gt, min_visibility=0.5, area_range=(10, 1e9))
    assert flagged["difficult"].tolist() == [False, True, True]
    assert flagged["ignore_reason"].tolist() == ["", "visibility < 0.5", "area outside [10, 1e+09]"]
    # The detection of the low-visibility box is neither TP nor FP; one truth box remains.
    row = evaluate_voc(flagged, det).per_class.iloc[0]
    assert (row.tp, row.fp, row.n_gt) == (0, 0, 1)
