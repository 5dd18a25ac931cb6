"""MultiBin (ship thesis Eq. 3.14-3.18): bin encoding round trips at edges and overlaps,
the loss against hand-computed values, the network's shapes.

Cost: under 1 s on one test worker."""

import math

import numpy as np
import pytest
import torch

from workbench.models import multibin as mb
from workbench.transforms import wrap_angle


def test_bin_centres_and_widened_ranges():
    np.testing.assert_allclose(mb.bin_centres(2), [0.0, -math.pi])
    covering, _ = mb.encode_angles([0.0, math.pi / 2, math.pi / 2 + 0.1, math.pi / 2 + 0.2], 2, 0.1)
    # Bin width pi, widened by 0.1 * pi / 2 = 0.157 each side: pi/2 +- 0.157 is in both bins.
    assert covering.tolist() == [[True, False], [True, True], [True, True], [False, True]]
    covering, _ = mb.encode_angles([math.pi / 4, math.pi / 4 - 0.01], 4, 0.0)
    assert covering.tolist() == [
        [True, True, False, False],
        [True, False, False, False],
    ]  # an edge is shared


@pytest.mark.parametrize("n_bins,overlap", [(2, 0.1), (4, 0.1), (8, 0.3), (1, 0.0)])
def test_encode_decode_round_trip_everywhere(n_bins, overlap):
    alpha = np.concatenate([np.linspace(-math.pi, math.pi, 721, endpoint=False),
                            mb.bin_centres(n_bins) + math.pi / n_bins])  # fmt: skip  # bin edges
    covering, offsets = mb.encode_angles(alpha, n_bins, overlap)
    assert covering.any(axis=1).all()
    for confident in range(2):  # decode from either covering bin in an overlap
        conf = covering.astype(float)
        if confident:
            conf = conf * np.arange(1, n_bins + 1)  # prefer the last covering bin
        decoded = mb.decode_angles(conf, offsets)
        np.testing.assert_allclose(wrap_angle(decoded - alpha), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(offsets, axis=-1), 1.0)


def test_flip_is_an_involution_and_mirrors_about_the_ray():
    alpha = np.array([0.0, 0.3, -2.0, math.pi / 2])
    np.testing.assert_allclose(mb.flip_alpha(mb.flip_alpha(alpha)), wrap_angle(alpha), atol=1e-12)
    np.testing.assert_allclose(
        mb.flip_alpha(np.array([math.pi / 2])), [math.pi / 2]
    )  # side-on stays


def test_loss_equals_hand_computed_values():
    config = mb.MultiBinConfig(n_bins=2, alpha=4.0, beta=10.0)
    conf = torch.tensor([[2.0, 0.0], [0.0, 0.0]])
    a, b = 0.3, 1.2
    offsets = torch.tensor([[[math.cos(a), math.sin(a)], [1.0, 0.0]],
                            [[math.cos(b), math.sin(b)], [0.0, 1.0]]])  # fmt: skip
    covering = torch.tensor([[True, False], [True, True]])
    target = torch.tensor([[[1.0, 0.0], [1.0, 0.0]],
                           [[math.cos(1.0), math.sin(1.0)], [math.cos(2.0), math.sin(2.0)]]])  # fmt: skip
    residuals = torch.tensor([[0.1, 0.0, -0.2], [0.0, 0.0, 0.0]])
    target_res = torch.tensor([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]])
    out = mb.multibin_loss(conf, offsets, residuals, covering, target, target_res, config)
    # confidence: sample 1 all on bin 0, sample 2 half on each
    log_p1 = 2.0 - math.log(math.exp(2.0) + 1.0)
    l_conf = (-log_p1 + math.log(2.0)) / 2
    # orientation: 2 - 2 cos(difference), averaged over the covering bins
    l_o = ((2 - 2 * math.cos(a - 0.0)) + ((2 - 2 * math.cos(b - 1.0)) + (2 - 2 * math.cos(math.pi / 2 - 2.0))) / 2) / 2  # fmt: skip
    l_dims = ((0.1**2 + 0.2**2) + 0.3**2) / 2
    assert float(out["confidence"]) == pytest.approx(l_conf, rel=1e-6)
    assert float(out["orientation"]) == pytest.approx(l_o, rel=1e-6)
    assert float(out["dimensions"]) == pytest.approx(l_dims, rel=1e-6)
    assert float(out["total"]) == pytest.approx(4 * l_dims + l_conf + 10 * l_o, rel=1e-6)


def test_network_shapes_and_unit_offsets():
    torch.manual_seed(0)
    config = mb.MultiBinConfig(n_bins=3, classes=("a", "b"), mean_dims=((1, 2, 3), (4, 5, 6)))
    net = mb.MultiBinNet(config)
    conf, off, res = net(torch.rand(5, 3, 64, 64), torch.from_numpy(mb.one_hot(["a", "b", "a", "x", "b"], config.classes)), torch.zeros(5, 1))  # fmt: skip
    assert conf.shape == (5, 3) and off.shape == (5, 3, 2) and res.shape == (5, 3)
    np.testing.assert_allclose(off.norm(dim=-1).detach().numpy(), 1.0, rtol=1e-6)
    alpha, hwl, p = mb.predict(net, np.zeros((2, 64, 64, 3), np.uint8), ["a", "b"], [[0, 0, 40, 10], [0, 0, 5, 20]])  # fmt: skip
    assert alpha.shape == (2,) and hwl.shape == (2, 3) and np.allclose(p.sum(1), 1.0)


def test_config_errors():
    with pytest.raises(ValueError, match="multiple of 32"):
        mb.MultiBinConfig(crop_size=50)
    for size in (0, -32):
        with pytest.raises(ValueError, match=f"crop_size {size} must be a positive multiple of 32"):
            mb.MultiBinConfig(crop_size=size)
    with pytest.raises(ValueError, match="overlap"):
        mb.MultiBinConfig(overlap=1.5)
    with pytest.raises(ValueError, match="mean"):
        mb.MultiBinConfig(classes=("a",), mean_dims=((1, 1, 1), (2, 2, 2)))


def test_dimension_residuals_decode_through_predict():
    config = mb.MultiBinConfig(classes=("a",), mean_dims=((2.0, 4.0, 10.0),))
    res = mb.dimension_residuals(config, ["a"], [[3.0, 4.0, 5.0]])
    np.testing.assert_allclose(res, [[0.5, 0.0, -0.5]])
    np.testing.assert_allclose(mb.class_means(config, ["a"]) * (1 + res), [[3.0, 4.0, 5.0]])
