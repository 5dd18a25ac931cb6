"""CenterNet head: box coding round trips, targets, losses against hand-computed values,
decoding of a planted heatmap, output shapes.

Cost: under 1 s on one test worker."""

import math

import numpy as np
import pytest
import torch

from workbench.models.backbone import Backbone, BackboneConfig
from workbench.models.centernet import (
    CenterNet,
    DetectorConfig,
    build_targets,
    decode_boxes,
    decode_predictions,
    detection_loss,
    encode_boxes,
    focal_loss,
    gaussian_radius,
)

SMALL = BackboneConfig(
    widths=(8, 8, 16, 16), blocks=(1, 1, 1, 1), stem_channels=8, pyramid_channels=8
)


def test_encode_decode_round_trip(rng):
    xy = rng.uniform(-0.5, 300, (50, 2))
    boxes = torch.from_numpy(np.column_stack([xy, xy + rng.uniform(1, 200, (50, 2))]))
    cells, offsets, log_sizes = encode_boxes(boxes)
    assert cells.dtype == torch.long and ((offsets >= 0) & (offsets < 1)).all()
    torch.testing.assert_close(decode_boxes(cells, offsets, log_sizes), boxes, atol=1e-9, rtol=0)


def test_encode_known_value():
    # Pixels 0..7 wide and 0..3 high: edges -0.5 .. 7.5 and -0.5 .. 3.5 (workbench
    # convention), corner coordinates 0..8 and 0..4, centre (4, 2) -> cell (1, 0) at stride 4,
    # offset (0, 0.5), sizes 8 / 4 = 2 and 4 / 4 = 1.
    cells, offsets, log_sizes = encode_boxes(torch.tensor([[-0.5, -0.5, 7.5, 3.5]]))
    assert cells.tolist() == [[1, 0]]
    torch.testing.assert_close(offsets, torch.tensor([[0.0, 0.5]]))
    torch.testing.assert_close(log_sizes, torch.log(torch.tensor([[2.0, 1.0]])))


def iou(a, b):
    lo, hi = np.maximum(a[:2], b[:2]), np.minimum(a[2:], b[2:])
    inter = np.prod(np.clip(hi - lo, 0, None))
    return inter / (np.prod(a[2:] - a[:2]) + np.prod(b[2:] - b[:2]) - inter)


@pytest.mark.parametrize("h, w", [(10.0, 10.0), (4.0, 30.0), (50.0, 7.0), (1.0, 1.0)])
def test_gaussian_radius_keeps_overlap(h, w):
    # Each of the three corner motions at the radius keeps IoU >= 0.7, and the tightest one
    # sits exactly on it.
    r = float(
        gaussian_radius(
            torch.tensor(h, dtype=torch.float64), torch.tensor(w, dtype=torch.float64), 0.7
        )
    )
    box = np.array([0.0, 0.0, w, h])
    moved = [box + [r, r, r, r], box + [r, r, -r, -r], box + [-r, -r, r, r]]
    overlaps = [iou(box, m) for m in moved]
    assert min(overlaps) == pytest.approx(0.7, abs=1e-9)
    assert all(o >= 0.7 - 1e-9 for o in overlaps)


def test_build_targets():
    boxes = torch.tensor([[-0.5, -0.5, 7.5, 3.5], [20.0, 20.0, 60.0, 40.0], [500, 500, 510, 510.0]])
    t = build_targets(boxes, torch.tensor([0, 1, 0]), 2, (16, 16))
    assert t["heatmap"].shape == (2, 16, 16)
    # The box centred outside the grid is left out; peaks are exactly 1 at the centre cells.
    assert t["index"].tolist() == [0 * 16 + 1, 7 * 16 + 10]
    assert t["heatmap"][0, 0, 1] == 1 and t["heatmap"][1, 7, 10] == 1
    assert int((t["heatmap"] == 1).sum()) == 2
    assert t["heatmap"].max() <= 1 and t["heatmap"].min() >= 0
    empty = build_targets(torch.zeros(0, 4), torch.zeros(0, dtype=torch.long), 2, (4, 4))
    assert empty["heatmap"].sum() == 0 and empty["index"].numel() == 0


def test_focal_loss_by_hand():
    logits = torch.tensor([2.0, -1.0, 0.5, -3.0])
    target = torch.tensor([1.0, 0.0, 0.6, 0.9])
    p = [1 / (1 + math.exp(-x)) for x in logits.tolist()]
    positive = (1 - p[0]) ** 2 * math.log(p[0])
    negative = sum(
        (1 - y) ** 4 * q**2 * math.log(1 - q)
        for q, y in zip(p[1:], target.tolist()[1:], strict=True)
    )
    expected = -(positive + negative) / 1
    assert float(focal_loss(logits, target)) == pytest.approx(expected, rel=1e-6)
    # No positive cell: normalised by 1, not 0.
    assert torch.isfinite(focal_loss(logits, torch.zeros(4)))
    # Extreme logits stay finite (logsigmoid).
    assert torch.isfinite(focal_loss(torch.tensor([80.0, -80.0]), torch.tensor([1.0, 0.0])))


def test_detection_loss_by_hand():
    outputs = {
        "heatmap": torch.zeros(1, 1, 4, 4),
        "offset": torch.zeros(1, 2, 4, 4),
        "size": torch.zeros(1, 2, 4, 4),
    }
    targets = [
        {
            "heatmap": torch.zeros(1, 4, 4),
            "index": torch.tensor([5]),
            "offset": torch.tensor([[0.25, 0.5]]),
            "log_size": torch.tensor([[1.0, -2.0]]),
        }
    ]
    loss = detection_loss(outputs, targets)
    assert float(loss["offset"]) == pytest.approx(0.75)
    assert float(loss["size"]) == pytest.approx(3.0)
    # 16 negative cells at p = 0.5, weight 1: 16 * 0.25 * log 2.
    assert float(loss["heatmap"]) == pytest.approx(16 * 0.25 * math.log(2), rel=1e-6)


def test_decode_planted_peak():
    config = DetectorConfig(n_classes=2, score_threshold=0.1)
    rows, cols = 8, 10
    heat = torch.full((1, 2, rows, cols), -10.0)
    heat[0, 1, 3, 4] = 3.0
    offset = torch.zeros(1, 2, rows, cols)
    offset[0, :, 3, 4] = torch.tensor([0.5, 0.25])
    size = torch.zeros(1, 2, rows, cols)
    size[0, :, 3, 4] = torch.log(torch.tensor([5.0, 2.0]))
    out = decode_predictions({"heatmap": heat, "offset": offset, "size": size}, config)
    assert out[0]["classes"].tolist() == [1]
    assert float(out[0]["scores"][0]) == pytest.approx(1 / (1 + math.exp(-3)))
    # centre (4.5, 3.25) cells * 4 = (18, 13) corner px; size (20, 8); minus 0.5.
    torch.testing.assert_close(out[0]["boxes"], torch.tensor([[7.5, 8.5, 27.5, 16.5]]))


def test_shapes():
    backbone = Backbone(SMALL)
    assert backbone(torch.rand(2, 3, 64, 96)).shape == (2, 8, 16, 24)
    model = CenterNet(DetectorConfig(n_classes=3, backbone=SMALL, head_channels=8))
    out = model(torch.rand(1, 3, 64, 64))
    assert out["heatmap"].shape == (1, 3, 16, 16)
    assert out["offset"].shape == out["size"].shape == (1, 2, 16, 16)
    # The heatmap starts at probability 0.01.
    assert float(torch.sigmoid(out["heatmap"].detach()).mean()) == pytest.approx(0.01, rel=0.5)
