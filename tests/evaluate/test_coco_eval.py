"""COCO evaluation identical to pycocotools on random and hand-worked cases, including its rules
for unknown images and categories, ties and the ignore flag.

Cost: about 9 s on one test worker."""

import numpy as np
import pytest

from tests.evaluate.coco_cases import (
    dataset_from_dict,
    pycocotools_eval,
    random_case,
    results_frame,
)
from workbench.evaluate.coco import STAT_NAMES, CocoEvalConfig, evaluate_coco

pytest.importorskip("pycocotools")


def compare(data, results):
    ours = evaluate_coco(dataset_from_dict(data), results_frame(results))
    ref = pycocotools_eval(data, results)
    ref_stats = dict(zip(STAT_NAMES, ref.stats, strict=True))
    for name in STAT_NAMES:
        assert abs(ours.stats[name] - ref_stats[name]) <= 1e-12, (
            name,
            ours.stats[name],
            ref_stats[name],
        )
    np.testing.assert_array_equal(ours.precision, ref.eval["precision"])
    np.testing.assert_array_equal(ours.recall, ref.eval["recall"])
    np.testing.assert_array_equal(ours.scores, ref.eval["scores"])
    return ours


@pytest.mark.parametrize("seed", range(200))
def test_identical_to_pycocotools_on_random_cases(seed):
    rng = np.random.default_rng(seed)
    data, results = random_case(rng)
    if not results:  # pycocotools' loadRes cannot take an empty result list
        results = [
            {
                "image_id": data["images"][0]["id"],
                "category_id": data["categories"][0]["id"],
                "bbox": [1.0, 1.0, 5.0, 5.0],
                "score": 0.5,
            }
        ]
    compare(data, results)


def test_identical_on_a_larger_case():
    rng = np.random.default_rng(999)
    data, results = random_case(rng, n_images=300, n_cats=8, max_gt=15, max_det=40)
    compare(data, results)


def test_hand_worked_case():
    data = {
        "images": [{"id": 1, "file_name": "", "width": 100, "height": 100}],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 1,
                "bbox": [0, 0, 50, 50],
                "area": 2500,
                "iscrowd": 0,
            },
            {
                "id": 2,
                "image_id": 1,
                "category_id": 1,
                "bbox": [60, 60, 30, 30],
                "area": 900,
                "iscrowd": 0,
            },
        ],
        "categories": [{"id": 1, "name": "a", "supercategory": ""}],
    }
    # One perfect detection, one false positive with a higher score.
    results = [
        {"image_id": 1, "category_id": 1, "bbox": [0, 0, 50, 50], "score": 0.5},
        {"image_id": 1, "category_id": 1, "bbox": [0, 60, 20, 20], "score": 0.9},
    ]
    ours = compare(data, results)
    # Precision is 1/2 at recall 0.5 for every threshold, 0 beyond: AP = 51/101 * 0.5.
    assert ours.stats["AP"] == pytest.approx(0.5 * 51 / 101, abs=1e-12)
    assert ours.stats["AR100"] == pytest.approx(0.5)
    table = ours.per_class()
    assert table.loc[0, "class"] == "a" and table.loc[0, "AP50"] == pytest.approx(0.5 * 51 / 101)
    curve = ours.pr_curves(0.5)
    assert len(curve) == 101 and curve["precision"].iloc[0] == pytest.approx(0.5)


def test_unknown_image_and_category_rules():
    rng = np.random.default_rng(3)
    data, results = random_case(rng, n_images=3, n_cats=2)
    gt = dataset_from_dict(data)
    bad = results_frame(
        [
            {
                "image_id": 10_000,
                "category_id": data["categories"][0]["id"],
                "bbox": [0, 0, 1, 1],
                "score": 1.0,
            }
        ]
    )
    with pytest.raises(ValueError, match="image_id 10000"):
        evaluate_coco(gt, bad)
    other = results_frame(
        [
            {
                "image_id": data["images"][0]["id"],
                "category_id": 999,
                "bbox": [0, 0, 1, 1],
                "score": 1.0,
            }
        ]
    )
    with pytest.raises(ValueError, match="category_id 999"):
        evaluate_coco(gt, other)
    dropped = evaluate_coco(gt, other, CocoEvalConfig(unknown_categories="drop"))
    empty = evaluate_coco(gt, other.iloc[:0])
    assert dropped.stats == empty.stats


def test_no_detections_gives_zero_not_nan():
    rng = np.random.default_rng(4)
    data, _ = random_case(rng, n_images=5, n_cats=2)
    gt = dataset_from_dict(data)
    result = evaluate_coco(gt, results_frame([]))
    assert all(v in (0.0, -1.0) for v in result.stats.values())


def test_iou_ties_go_to_the_later_ground_truth_as_in_pycocotools():
    # det 1 overlaps A and B with exactly equal IoU (0.818); pycocotools gives it B (the later
    # one), so det 2 can only take A (IoU 0.54) and matches at threshold 0.5 alone.
    data = {
        "images": [{"id": 1, "file_name": "", "width": 100, "height": 100}],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 1,
                "bbox": [0, 0, 10, 10],
                "area": 100,
                "iscrowd": 0,
            },
            {
                "id": 2,
                "image_id": 1,
                "category_id": 1,
                "bbox": [2, 0, 10, 10],
                "area": 100,
                "iscrowd": 0,
            },
        ],
        "categories": [{"id": 1, "name": "a", "supercategory": ""}],
    }
    results = [
        {"image_id": 1, "category_id": 1, "bbox": [1, 0, 10, 10], "score": 0.9},
        {"image_id": 1, "category_id": 1, "bbox": [3, 0, 10, 10], "score": 0.8},
    ]
    ours = compare(data, results)
    assert ours.recall[0, 0, 0, -1] == 1.0 and ours.recall[1, 0, 0, -1] == 0.5


def test_ignore_flag_is_overwritten_like_pycocotools_unless_asked():
    rng = np.random.default_rng(11)
    data, results = random_case(rng, n_images=8, n_cats=2)
    gt = dataset_from_dict(data)
    flagged = gt.annotations.copy()
    flagged["ignore"] = (np.arange(len(flagged)) % 3 == 0).astype(int)
    gt_flagged = type(gt)(gt.images, flagged, gt.categories)
    res = results_frame(results)
    assert evaluate_coco(gt_flagged, res).stats == evaluate_coco(gt, res).stats
    honoured = evaluate_coco(gt_flagged, res, CocoEvalConfig(use_ignore_flag=True))
    assert honoured.stats != evaluate_coco(gt, res).stats
