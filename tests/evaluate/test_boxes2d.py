"""Tables -> COCO: AP equal to pycocotools on the same boxes; matching at one threshold.

Cost: under 1 s on one test worker."""

import contextlib
import io

import numpy as np
import pandas as pd
import pytest

from workbench.evaluate.boxes2d import coco_from_tables, evaluate_boxes, match_detections

CLASSES = ("a", "b")


def random_tables(rng, n_frames=6):
    truth, dets = [], []
    for f in range(n_frames):
        for _ in range(int(rng.integers(0, 4))):
            xy = rng.uniform(0, 200, 2)
            box = np.r_[xy, xy + rng.uniform(5, 80, 2)]
            c = CLASSES[int(rng.integers(0, 2))]
            truth.append((f, c, *box))
            if rng.uniform() < 0.8:
                dets.append((f, c, rng.uniform(), *(box + rng.normal(0, 4, 4))))
        for _ in range(int(rng.integers(0, 2))):
            xy = rng.uniform(0, 200, 2)
            dets.append((f, CLASSES[int(rng.integers(0, 2))], rng.uniform(), *xy, *(xy + 30)))
    truth = pd.DataFrame(truth, columns=["frame_id", "class", "x1", "y1", "x2", "y2"])
    dets = pd.DataFrame(dets, columns=["frame_id", "class", "score", "x1", "y1", "x2", "y2"])
    return truth, dets


@pytest.mark.parametrize("seed", range(4))
def test_ap_equals_pycocotools(seed):
    pytest.importorskip("pycocotools")
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    rng = np.random.default_rng(seed)
    truth, dets = random_tables(rng)
    frames = list(range(6))
    ours = evaluate_boxes(truth, dets, CLASSES, frames, (320, 240))
    gt, results = coco_from_tables(truth, dets, CLASSES, frames, (320, 240))
    data = {
        "images": [{"id": int(i), "width": 320, "height": 240} for i in gt.images["id"]],
        "categories": [{"id": int(r.id), "name": r.name} for r in gt.categories.itertuples()],
        "annotations": [
            {"id": int(r.id), "image_id": int(r.image_id), "category_id": int(r.category_id),
             "bbox": [r.x, r.y, r.w, r.h], "area": r.area, "iscrowd": 0}
            for r in gt.annotations.itertuples()
        ],
    }  # fmt: skip
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO()
        coco.dataset = data
        coco.createIndex()
        detections = coco.loadRes(
            [{"image_id": int(r.image_id), "category_id": int(r.category_id),
              "bbox": [r.x, r.y, r.w, r.h], "score": r.score} for r in results.itertuples()]
        ) if len(results) else None  # fmt: skip
        if detections is None:
            return
        evaluator = COCOeval(coco, detections, "bbox")
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
    np.testing.assert_allclose(list(ours.stats.values()), evaluator.stats, atol=1e-12)


def test_frames_without_truth_count():
    truth = pd.DataFrame(
        [(0, "a", 0.0, 0.0, 10.0, 10.0)], columns=["frame_id", "class", "x1", "y1", "x2", "y2"]
    )
    dets = pd.DataFrame([(0, "a", 0.9, 0.0, 0.0, 10.0, 10.0), (1, "a", 0.95, 0.0, 0.0, 10.0, 10.0)],
                        columns=["frame_id", "class", "score", "x1", "y1", "x2", "y2"])  # fmt: skip
    # Frame 1 has no object: its detection is a false positive ranked first.
    result = evaluate_boxes(truth, dets, ("a",), [0, 1])
    assert result.stats["AP50"] == pytest.approx(0.5, abs=0.01)
    with pytest.raises(ValueError, match="frame_id 1 is not among the frames"):
        evaluate_boxes(truth, dets, ("a",), [0])
    with pytest.raises(ValueError, match="classes"):
        evaluate_boxes(truth, dets.assign(**{"class": "z"}), ("a",), [0, 1])


def test_match_detections_known_case():
    truth = pd.DataFrame(
        [(0, "a", 0, 0, 10, 10), (0, "a", 20, 20, 30, 30), (0, "b", 0, 0, 10, 10)],
        columns=["frame_id", "class", "x1", "y1", "x2", "y2"],
    )
    dets = pd.DataFrame(
        [
            (0, "a", 0.9, 0, 0, 10, 10),  # matches truth 0
            (0, "a", 0.8, 1, 1, 10, 10),  # duplicate of truth 0: false positive
            (0, "b", 0.7, 20, 20, 30, 30),  # right place, wrong class
        ],
        columns=["frame_id", "class", "score", "x1", "y1", "x2", "y2"],
    )
    matched, found = match_detections(truth, dets)
    assert list(matched["outcome"]) == ["true_positive", "false_positive", "false_positive"]
    assert matched["iou"].iloc[0] == 1.0
    assert list(found["found"]) == [True, False, False]
