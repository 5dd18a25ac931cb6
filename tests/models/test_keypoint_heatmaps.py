"""The stride-4 keypoint head (CenterNet's keypoint design): shapes, the targets' known
values, a decode that gives back the points its targets encode, the symmetry-aware
minimum, the corner refinement's snapping rule, and a tiny network that learns one image.

Cost: about 3 s on one test worker."""

import numpy as np
import pytest
import torch

from workbench.boxes import symmetric_orders
from workbench.models.backbone import BackboneConfig
from workbench.models.keypoint_heatmaps import (
    KeypointHeatmapNet,
    _snap_corners,
    build_keypoint_targets,
    decode_keypoint_heatmaps,
    keypoint_heatmap_loss,
)
from workbench.models.keypoints import KeypointConfig

SMALL = BackboneConfig(
    widths=(8, 8, 16, 16), blocks=(1, 1, 1, 1), stem_channels=8, pyramid_channels=8
)


def _object(cx: float, cy: float, w: float = 24.0, h: float = 16.0) -> torch.Tensor:
    """(1, 9, 2) a box's corners around a centre: bottom ring below, top ring above."""
    ring = torch.tensor([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=torch.float64)
    bottom = ring * torch.tensor([w / 2, h / 4]) + torch.tensor([cx, cy + h / 2])
    top = ring * torch.tensor([w / 2, h / 4]) + torch.tensor([cx, cy - h / 2])
    return torch.cat([bottom, top, torch.tensor([[cx, cy]], dtype=torch.float64)])[None]


def test_network_shapes():
    config = KeypointConfig(classes=("a", "b", "c"), backbone=SMALL, head_channels=8)
    out = KeypointHeatmapNet(config)(torch.rand(2, 3, 64, 96))
    assert out["heatmap"].shape == (2, 3, 16, 24)
    assert out["offset"].shape == (2, 2, 16, 24) and out["corners"].shape == (2, 16, 16, 24)
    assert out["corner_heatmap"].shape == (2, 2, 16, 24)
    assert out["corner_offset"].shape == (2, 2, 16, 24)


def test_targets_known_values():
    points = _object(41.5, 30.5)  # corner coordinates (42, 31): cell (10, 7), offset (0.5, 0.75)
    t = build_keypoint_targets(points, torch.tensor([1]), 2, (16, 24), area=False)
    assert t["index"].tolist() == [7 * 24 + 10] and t["weight"].tolist() == [1.0]
    np.testing.assert_allclose(t["offset"].numpy(), [[0.5, 0.75]])
    assert float(t["heatmap"][1, 7, 10]) == 1.0 and float(t["heatmap"][0].max()) == 0.0
    expected = ((points[0, :8] + 0.5) / 4 - torch.tensor([10.0, 7.0])).numpy()
    np.testing.assert_allclose(t["corners"][0].numpy(), expected, atol=1e-6)
    # Area regression: every cell under the Gaussian, weights summing to 1, same points.
    a = build_keypoint_targets(points, torch.tensor([1]), 2, (16, 24), area=True)
    heat = a["heatmap"][1].flatten()
    assert sorted(a["index"].tolist()) == torch.nonzero(heat > 0).flatten().tolist()
    assert float(a["weight"].sum()) == pytest.approx(1.0)
    cells = torch.stack([a["index"] % 24, a["index"] // 24], 1).float()
    np.testing.assert_allclose((a["corners"] + cells[:, None]).numpy(),
                               np.broadcast_to(expected + [10, 7], (len(cells), 8, 2)), atol=1e-5)  # fmt: skip
    assert len(t["corner_index"]) == 8 and t["corner_group"].tolist() == [0] * 4 + [1] * 4
    assert float(t["corner_heatmap"].amax()) == 1.0
    # A centre outside the image belongs to the border cell; corners outside have no peak.
    outside = build_keypoint_targets(_object(-6.0, 30.0), torch.tensor([0]), 1, (16, 24))
    assert int(outside["index"][0]) % 24 == 0 and float(outside["offset"][0, 0]) < 0
    assert len(outside["corner_index"]) < 8


def _outputs_from_targets(points: torch.Tensor, classes, n_classes: int, grid) -> dict:
    """Outputs a perfect network would give: logits that are large at the targets' peaks,
    exact regressions under every object's Gaussian."""
    t = build_keypoint_targets(points, classes, n_classes, grid, area=True)
    rows, cols = grid
    logit = lambda heat: torch.where(heat == 1, 10.0, -10.0)[None]  # noqa: E731
    out = {"heatmap": logit(t["heatmap"]), "corner_heatmap": logit(t["corner_heatmap"]),
           "offset": torch.zeros(1, 2, rows, cols), "corners": torch.zeros(1, 16, rows, cols),
           "corner_offset": torch.zeros(1, 2, rows, cols)}  # fmt: skip
    for k, index in enumerate(t["index"].tolist()):
        r, c = divmod(index, cols)
        out["offset"][0, :, r, c] = t["offset"][k]
        out["corners"][0, :, r, c] = t["corners"][k].reshape(16)
    for k, index in enumerate(t["corner_index"].tolist()):
        r, c = divmod(index, cols)
        out["corner_offset"][0, :, r, c] = t["corner_offset"][k]
    return out


@pytest.mark.parametrize("refine", [False, True])
def test_decode_gives_back_the_encoded_points(refine):
    points = torch.cat([_object(30.0, 25.0), _object(70.0, 40.0, 30.0, 20.0)])
    outputs = _outputs_from_targets(points, torch.tensor([0, 1]), 2, (16, 24))
    found = decode_keypoint_heatmaps(outputs, min_score=0.5, refine=refine)[0]
    assert sorted(d["class"] for d in found) == [0, 1]
    for d in found:
        np.testing.assert_allclose(d["points"].numpy(), points[d["class"]].numpy(), atol=1e-4)
    assert decode_keypoint_heatmaps(outputs, min_score=0.99999999)[0] == []


def test_snapping_moves_a_corner_onto_its_own_peak_only():
    regressed = _object(40.0, 40.0, 40.0, 30.0)[0].float()
    bottom_peak = regressed[1] + torch.tensor([1.5, -1.0])  # corner 1's true place
    far = torch.tensor([[200.0, 200.0]])  # beyond the object's extent and margin: ignored
    snapped = _snap_corners(regressed, [torch.cat([bottom_peak[None], far]), torch.zeros(0, 2)])
    np.testing.assert_allclose(snapped[1].numpy(), bottom_peak.numpy())
    keep = [0, 2, 3, 4, 5, 6, 7, 8]
    np.testing.assert_allclose(snapped[keep].numpy(), regressed[keep].numpy())


def test_the_loss_is_smallest_at_the_truth_and_symmetry_aware():
    config = KeypointConfig(classes=("a",), backbone=SMALL, head_channels=8)
    points = _object(30.0, 25.0)
    truth = _outputs_from_targets(points, torch.tensor([0]), 1, (16, 24))
    target = [{"points": points, "classes": torch.tensor([0]), "symmetry": ["4-fold"]}]
    at_truth = keypoint_heatmap_loss(truth, target, config)
    assert float(at_truth["points"]) == pytest.approx(0.0, abs=1e-6)
    assert float(at_truth["offset"]) == pytest.approx(0.0, abs=1e-6)
    centre_only = KeypointConfig(classes=("a",), regression_area=False)
    assert float(keypoint_heatmap_loss(truth, target, centre_only)["points"]) == pytest.approx(
        0.0, abs=1e-6
    )
    turned = _outputs_from_targets(
        points[:, symmetric_orders("4-fold")[1]], torch.tensor([0]), 1, (16, 24)
    )
    aware = keypoint_heatmap_loss(turned, target, config)
    plain = keypoint_heatmap_loss(
        turned, target, KeypointConfig(classes=("a",), symmetry_aware=False)
    )
    assert float(aware["points"]) == pytest.approx(0.0, abs=1e-6)
    assert float(plain["points"]) > 1.0


def test_a_tiny_network_learns_one_image():
    torch.manual_seed(0)
    config = KeypointConfig(classes=("a",), backbone=SMALL, head_channels=16)
    net = KeypointHeatmapNet(config)
    image = torch.zeros(1, 3, 64, 96)
    image[:, :, 14:38, 18:44] = 1.0
    points = _object(30.0, 25.0)
    target = [{"points": points, "classes": torch.tensor([0])}]
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(100):
        optimizer.zero_grad()
        loss = keypoint_heatmap_loss(net(image), target, config)["total"]
        loss.backward()
        optimizer.step()
    found = decode_keypoint_heatmaps(net.eval()(image), min_score=0.2)[0]
    assert found, "nothing decoded after training on the image"
    error = torch.linalg.vector_norm(found[0]["points"] - points[0].float(), dim=-1).mean()
    assert float(error) < 3.0
