"""Torch NMS against workbench.boxes.nms_2d (the numpy reference) on random cases.

Cost: under 1 s on one test worker."""

import numpy as np
import pytest
import torch

from workbench.boxes import iou_2d, nms_2d
from workbench.models.nms import batched_nms, box_iou


def random_boxes(rng, n):
    xy = rng.uniform(0, 100, (n, 2))
    wh = rng.uniform(1, 40, (n, 2))
    return np.column_stack([xy, xy + wh])


@pytest.mark.parametrize("seed", range(20))
def test_batched_nms_equals_nms_2d(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 60))
    boxes = random_boxes(rng, n)
    # Repeated scores exercise the tie rule (input order).
    scores = rng.choice([0.1, 0.5, 0.9, *rng.uniform(0, 1, 5)], size=n)
    classes = rng.integers(0, 3, n)
    threshold = float(rng.choice([0.0, 0.3, 0.5, 0.7, 1.0]))
    ours = batched_nms(
        torch.from_numpy(boxes), torch.from_numpy(scores), torch.from_numpy(classes), threshold
    )
    np.testing.assert_array_equal(ours.numpy(), nms_2d(boxes, scores, threshold, classes))
    one_class = batched_nms(torch.from_numpy(boxes), torch.from_numpy(scores), None, threshold)
    np.testing.assert_array_equal(one_class.numpy(), nms_2d(boxes, scores, threshold))


def test_box_iou_equals_iou_2d(rng):
    a, b = random_boxes(rng, 30), random_boxes(rng, 20)
    b[0] = b[0, [0, 1, 0, 1]]  # zero area
    np.testing.assert_allclose(
        box_iou(torch.from_numpy(a), torch.from_numpy(b)).numpy(), iou_2d(a, b), atol=1e-12
    )


def test_known_case():
    boxes = torch.tensor([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30]], dtype=torch.float64)
    scores = torch.tensor([0.5, 0.9, 0.7], dtype=torch.float64)
    # IoU of the first two is 81 / 119 = 0.68: suppressed at 0.5, kept at 0.7.
    assert batched_nms(boxes, scores, None, 0.5).tolist() == [1, 2]
    assert batched_nms(boxes, scores, None, 0.7).tolist() == [1, 2, 0]
    # Different classes never suppress each other.
    assert batched_nms(boxes, scores, torch.tensor([0, 1, 0]), 0.5).tolist() == [1, 2, 0]


def test_errors():
    with pytest.raises(ValueError, match="boxes must be"):
        batched_nms(torch.zeros(3, 3), torch.zeros(3))
    with pytest.raises(ValueError, match="scores must be"):
        batched_nms(torch.zeros(3, 4), torch.zeros(2))
    with pytest.raises(ValueError, match="iou_threshold"):
        batched_nms(torch.zeros(3, 4), torch.zeros(3), None, 1.5)
    assert batched_nms(torch.zeros(0, 4), torch.zeros(0)).shape == (0,)
