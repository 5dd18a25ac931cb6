"""The single-shot keypoint head: shapes, the confidence function and the loss against
hand-computed values, the symmetry-aware minimum, the 3 x 3 weighted decode, and a tiny
network that learns one image.

Cost: under 1 s on one test worker."""

import math

import numpy as np
import pytest
import torch

from workbench.models.backbone import BackboneConfig
from workbench.models.keypoints import (
    KeypointConfig,
    KeypointNet,
    cell_of,
    confidence_function,
    decode_keypoints,
    keypoint_confidence,
    keypoint_loss,
    symmetric_orders,
    to_pixels,
)

SMALL = BackboneConfig(
    widths=(8, 8, 16, 16), blocks=(1, 1, 1, 1), stem_channels=8, pyramid_channels=8
)


def test_confidence_function_known_values():
    d = torch.tensor([0.0, 40.0, 79.999, 80.0, 200.0])
    c = confidence_function(d, alpha=2.0, d_th=80.0)
    expected = [1.0, (math.e - 1) / (math.e**2 - 1), 0.0, 0.0, 0.0]
    np.testing.assert_allclose(c.numpy(), expected, atol=1e-4)
    predicted = torch.zeros(9, 2)
    truth = torch.zeros(9, 2)
    truth[:3, 0] = 40.0  # three points 40 px off, six exact
    assert float(keypoint_confidence(predicted, truth)) == pytest.approx(
        (3 * expected[1] + 6) / 9, rel=1e-6
    )


def test_network_shapes():
    net = KeypointNet(KeypointConfig(classes=("a", "b", "c"), backbone=SMALL, head_channels=8))
    out = net(torch.rand(2, 3, 64, 96))
    assert out["points"].shape == (2, 2, 3, 9, 2)
    assert out["confidence"].shape == (2, 2, 3) and out["classes"].shape == (2, 2, 3, 3)
    centre = out["points"][..., 8, :]
    assert (centre > 0).all() and (centre < 1).all()  # squashed into its cell


def test_cells_and_pixels_round_trip():
    truth = torch.zeros(1, 9, 2)
    truth[0, :, 0], truth[0, :, 1] = 70.0, 40.0  # all points at (70, 40): cell row 1, column 2
    assert cell_of(truth, (3, 4)).tolist() == [[1, 2]]
    offsets = torch.zeros(3, 4, 9, 2)
    offsets[1, 2] = (truth[0] + 0.5) / 32 - torch.tensor([2.0, 1.0])
    np.testing.assert_allclose(to_pixels(offsets)[1, 2].numpy(), truth[0].numpy(), atol=1e-5)


def outputs_on_a_grid(sh=2, sw=2, n_classes=1):
    return {
        "points": torch.zeros(1, sh, sw, 9, 2),
        "confidence": torch.zeros(1, sh, sw),
        "classes": torch.zeros(1, sh, sw, n_classes),
    }


def test_loss_against_hand_computed_values():
    config = KeypointConfig(classes=("a", "b"), symmetry_aware=False)
    outputs = outputs_on_a_grid(n_classes=2)
    # one object whose 9 points all sit 0.25 cell right and 0.5 cell down of cell (0, 1)'s corner
    truth = torch.zeros(1, 9, 2)
    truth[0, :, 0] = (1 + 0.25) * 32 - 0.5
    truth[0, :, 1] = (0 + 0.5) * 32 - 0.5
    loss = keypoint_loss(outputs, [{"points": truth, "classes": [1]}], config)
    # points: predicted offsets are 0, so the mean squared error is (0.25^2 + 0.5^2) / 2
    assert float(loss["points"]) == pytest.approx((0.25**2 + 0.5**2) / 2)
    # classes: uniform logits over 2 classes
    assert float(loss["classes"]) == pytest.approx(math.log(2))
    # confidence: sigmoid(0) = 0.5 everywhere; the object cell's target is the confidence of
    # points 0.25 * 32 = 8 px and 0.5 * 32 = 16 px off: distance sqrt(8^2 + 16^2)
    wanted = float(confidence_function(torch.tensor(math.hypot(8.0, 16.0))))
    expected = 5.0 * (0.5 - wanted) ** 2 + 0.1 * 3 * 0.5**2
    assert float(loss["confidence"]) == pytest.approx(expected, rel=1e-6)
    assert float(loss["total"]) == pytest.approx(
        float(loss["points"] + loss["classes"] + loss["confidence"])
    )


def test_symmetry_aware_loss_takes_the_minimum_over_equivalent_orders():
    orders = symmetric_orders("4-fold")
    assert orders.shape == (4, 9) and (orders[:, 8] == 8).all()
    assert symmetric_orders("2-fold").tolist()[1] == [2, 3, 0, 1, 6, 7, 4, 5, 8]
    assert symmetric_orders("none").shape == (1, 9)
    with pytest.raises(ValueError, match="symmetry must be one of"):
        symmetric_orders("6-fold")
    rng = np.random.default_rng(0)
    truth = torch.tensor(rng.uniform(0, 60, (1, 9, 2)), dtype=torch.float32)
    truth[0, 8] = torch.tensor([20.0, 20.0])
    outputs = outputs_on_a_grid()
    cell = cell_of(truth, (2, 2))[0]
    origin = torch.tensor([cell[1], cell[0]], dtype=torch.float32)
    # the network predicts the box with its corners labelled a quarter turn on
    outputs["points"][0, cell[0], cell[1]] = ((truth[0] + 0.5) / 32 - origin)[orders[1]]
    target = [{"points": truth, "classes": [0], "symmetry": ["4-fold"]}]
    aware = keypoint_loss(outputs, target, KeypointConfig(symmetry_aware=True))
    plain = keypoint_loss(outputs, target, KeypointConfig(symmetry_aware=False))
    assert float(aware["points"]) < 1e-10 < float(plain["points"])


def test_decode_weights_the_3x3_neighbourhood_by_confidence():
    outputs = outputs_on_a_grid(sh=4, sw=4)
    logit = lambda p: math.log(p / (1 - p))  # noqa: E731
    outputs["confidence"][:] = logit(1e-6)
    outputs["confidence"][0, 1, 2] = logit(0.9)  # the best cell
    outputs["confidence"][0, 2, 2] = logit(0.3)  # a neighbour
    outputs["confidence"][0, 3, 3] = logit(0.8)  # outside the best cell's 3 x 3 neighbourhood
    outputs["confidence"][0, 3, 0] = logit(0.7)  # outside too
    outputs["points"][0, 1, 2] = 0.5
    outputs["points"][0, 2, 2] = 0.25
    (found,) = decode_keypoints(outputs)
    (best,) = found
    assert best["cell"] == (1, 2) and best["score"] == pytest.approx(0.9)
    pixels = to_pixels(outputs["points"])[0]
    weights = torch.sigmoid(outputs["confidence"][0, 0:3, 1:4]).reshape(-1)
    window = pixels[0:3, 1:4].reshape(-1, 9, 2)
    expected = (weights[:, None, None] * window).sum(0) / weights.sum()
    np.testing.assert_allclose(best["points"].numpy(), expected.numpy(), rtol=1e-6)
    # the 0.9 and 0.3 cells dominate: the result lies between their predictions
    assert pixels[1, 2, 0, 0] > best["points"][0, 0] > pixels[2, 2, 0, 0] - 40
    assert decode_keypoints(outputs, min_confidence=0.95) == [[]]


def test_a_tiny_network_learns_one_image():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    config = KeypointConfig(backbone=SMALL, head_channels=8)
    net = KeypointNet(config)
    image = torch.rand(1, 3, 64, 64)
    truth = torch.tensor([[[10, 12], [40, 12], [40, 45], [10, 45], [14, 8], [44, 8], [44, 40], [14, 40], [27, 26]]],
                         dtype=torch.float32)  # fmt: skip
    optimiser = torch.optim.Adam(net.parameters(), lr=0.01)
    first = None
    for _ in range(60):
        loss = keypoint_loss(net(image), [{"points": truth, "classes": [0]}], config)["total"]
        first = first if first is not None else float(loss.detach())
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    assert float(loss.detach()) < 0.2 * first
