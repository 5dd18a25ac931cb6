"""The learned refinement's box-quality output (``models.refine3d``): its target's known
values, the config's errors, the outputs' shapes, the loss against torch's own Huber and
cross-entropy with rows left out of the regression, the predicted scores against the
network's logits, the sample sets' concatenation, the validation's average precision
against a hand count, and the corrections chosen per class on boxes of known error.

Cost: about 2 s on one test worker."""

import numpy as np
import pytest
import torch
from torch import nn

from workbench.lift.anchor_coding import encode_box
from workbench.models.data import one_hot
from workbench.models.refine3d import (
    Refine3DConfig,
    RefineSamples,
    VoxelRefiner,
    apply_corrections,
    choose_corrections,
    decoded_iou,
    grid_channels,
    n_encoding,
    n_outputs,
    predict_refinement,
    quality_average_precision,
    quality_target,
    refine_loss,
)
from workbench.structs import Box3D

TINY = dict(grid_size=8, channels=(4,), hidden=8, classes=("a", "b"), threads=1)


def test_quality_target_known_values():
    iou = np.array([0.0, 0.2, 0.25, 0.4, 0.5, 0.6, 0.75, 0.9, 1.0])
    np.testing.assert_allclose(quality_target(iou), [0, 0, 0, 0.3, 0.5, 0.7, 1, 1, 1], atol=1e-12)


def test_config_refuses_quality_on_frustum_anchors_and_a_negative_weight():
    with pytest.raises(ValueError, match="predict_quality .* anchors 'geometric'"):
        Refine3DConfig(anchors="frustum")
    Refine3DConfig(anchors="frustum", predict_quality=False)  # the paper's network
    with pytest.raises(ValueError, match="quality_weight"):
        Refine3DConfig(quality_weight=-1.0)
    with pytest.raises(ValueError, match="quality_weight"):
        Refine3DConfig(quality_weight=float("nan"))


@pytest.mark.parametrize(("yaw", "quality", "encoding", "outputs"), [(True, True, 8, 9), (False, True, 6, 7), (True, False, 8, 8)])  # fmt: skip
def test_outputs_are_the_encoding_then_the_quality_logit(yaw, quality, encoding, outputs):
    config = Refine3DConfig(**TINY, predict_yaw=yaw, predict_quality=quality)
    assert (n_encoding(config), n_outputs(config)) == (encoding, outputs)
    model = VoxelRefiner(config).eval()
    out = model(torch.zeros(3, 6, 8, 8, 8), torch.zeros(3, 2))
    assert out.shape == (3, outputs)


def test_loss_leaves_out_rows_without_a_box_and_adds_the_cross_entropy():
    torch.manual_seed(0)
    config = Refine3DConfig(**TINY, yaw_weight=0.3, quality_weight=2.0)
    pred, target = torch.randn(5, 9), torch.randn(5, 8)
    regress = torch.tensor([True, False, True, True, False])
    quality = torch.tensor([0.0, 0.0, 0.5, 1.0, 0.2])
    loss = refine_loss(pred, target, config, regress, quality)
    kept = regress.numpy()

    def huber(a, b):
        return nn.functional.huber_loss(pred[kept, a:b], target[kept, a:b], reduction="none").sum(1).mean()  # fmt: skip

    bce = nn.functional.binary_cross_entropy_with_logits(pred[:, 8], quality)
    assert loss["position"].item() == pytest.approx(huber(0, 3).item(), rel=1e-6)
    assert loss["size"].item() == pytest.approx(huber(3, 6).item(), rel=1e-6)
    assert loss["yaw"].item() == pytest.approx(huber(6, 8).item(), rel=1e-6)
    assert loss["quality"].item() == pytest.approx(bce.item(), rel=1e-6)
    want = huber(0, 3) + huber(3, 6) + 0.3 * huber(6, 8) + 2.0 * bce
    assert loss["total"].item() == pytest.approx(want.item(), rel=1e-6)
    # The rows left out can hold any target; none at all regresses nothing.
    moved = target.clone()
    moved[~regress] += 100.0
    assert refine_loss(pred, moved, config, regress, quality)["total"].item() == pytest.approx(loss["total"].item(), rel=1e-6)  # fmt: skip
    none = refine_loss(pred, target, config, torch.zeros(5, dtype=torch.bool), quality)
    assert none["position"].item() == 0.0 and none["total"].item() == pytest.approx(2.0 * bce.item(), rel=1e-6)  # fmt: skip
    with pytest.raises(ValueError, match="quality targets"):
        refine_loss(pred, target, config, regress)


def test_predicted_quality_is_the_sigmoid_of_the_last_output(rng):
    torch.manual_seed(1)
    config = Refine3DConfig(**TINY)
    model = VoxelRefiner(config)
    nn.init.normal_(model.head[-1].weight)  # the correction layer starts at zero
    state = rng.integers(0, 4, (4, 8, 8, 8)).astype(np.uint8)
    rgb = rng.integers(0, 256, (4, 8, 8, 8, 3)).astype(np.uint8)
    labels = np.array(["a", "b", "a", "b"], dtype=object)
    encodings, quality = predict_refinement(model, state, rgb, labels, batch_size=3)
    assert encodings.shape == (4, 8) and quality.shape == (4,)
    with torch.no_grad():
        raw = model.eval()(torch.from_numpy(grid_channels(state, rgb)), torch.from_numpy(one_hot(labels, config.classes))).double().numpy()  # fmt: skip
    np.testing.assert_allclose(encodings, raw[:, :8], atol=1e-6)
    np.testing.assert_allclose(quality, 1 / (1 + np.exp(-raw[:, 8])), atol=1e-6)
    plain = VoxelRefiner(Refine3DConfig(**TINY, predict_quality=False))
    assert predict_refinement(plain, state, rgb, labels)[1] is None


def sample_set(n: int, with_quality: bool) -> RefineSamples:
    zeros = np.zeros
    return RefineSamples(
        zeros((n, 2, 2, 2), np.uint8), zeros((n, 2, 2, 2, 3), np.uint8), np.array(["a"] * n, dtype=object),
        zeros((n, 8)), zeros((n, 5)), zeros((n, 7)), [("s", k, k) for k in range(n)], None, zeros((n, 8)),
        np.linspace(0, 1, n) if with_quality else None, (np.arange(n) % 2 == 0) if with_quality else None,
    )  # fmt: skip


def test_concatenated_samples_keep_their_quality_and_regression_rows():
    both = RefineSamples.concat([sample_set(3, True), sample_set(2, True)])
    np.testing.assert_allclose(both.quality, [0, 0.5, 1, 0, 1])
    np.testing.assert_array_equal(both.regressed(), [True, False, True, True, False])
    mixed = RefineSamples.concat([sample_set(3, True), sample_set(2, False)])
    assert mixed.quality is None and mixed.regressed().all() and len(mixed) == 5


def test_quality_average_precision_against_a_hand_count():
    # hits (target >= 0.5) at ranks 1, 3 and 4 of 5: AP = (1/1 + 2/3 + 3/4) / 3
    score = np.array([0.9, 0.8, 0.7, 0.6, 0.1])
    target = np.array([1.0, 0.2, 0.5, 0.9, 0.0])
    assert quality_average_precision(score, target) == pytest.approx((1 + 2 / 3 + 3 / 4) / 3)
    assert np.isnan(quality_average_precision(score, np.zeros(5)))


def corrected_samples():
    """Two classes' boxes 20 cm off their truth along x: for "a" the predicted correction's
    position part puts each back exactly and its size part spoils it; for "b" every part
    spoils it. (samples, corrections)."""
    anchors, truths, starts, corrections, labels = [], [], [], [], []
    for k, name in enumerate(["a", "a", "b", "b"]):
        yaw = 0.3 * k
        anchor = Box3D.from_upright([k, 0.0, 0.5], [2.0] * 3, yaw)
        truth = Box3D.from_upright([k + 0.1, 0.2, 0.5], [0.8, 0.5, 1.0], yaw + 0.1)
        start = Box3D.from_upright(truth.center + [0.2, 0.0, 0.0], truth.size, truth.yaw)
        t, s = encode_box(anchor, truth, True), encode_box(anchor, start, True)
        correction = np.zeros(8)
        correction[:3] = (t - s)[:3] if name == "a" else -(t - s)[:3]
        correction[3:6] = 0.3
        correction[6:8] = 0.0 if name == "a" else [0.5, -0.2]
        anchors.append([*anchor.center, 2.0, anchor.yaw])
        truths.append([*truth.center, *truth.size, truth.yaw])
        starts.append(s)
        corrections.append(correction)
        labels.append(name)
    zeros = np.zeros
    samples = RefineSamples(
        zeros((4, 2, 2, 2), np.uint8), zeros((4, 2, 2, 2, 3), np.uint8), np.array(labels, dtype=object),
        zeros((4, 8)), np.array(anchors), np.array(truths), [], None, np.array(starts),
    )  # fmt: skip
    return samples, np.array(corrections)


def test_corrections_are_chosen_per_class_smallest_first():
    samples, corrections = corrected_samples()
    chosen = choose_corrections(samples, corrections, ("position", "size", "yaw"))
    # "a": position alone is exact (adding its zero yaw ties, and the smaller subset wins).
    assert chosen == {"a": ["position"], "b": []}
    iou = decoded_iou(samples, apply_corrections(samples.starts, corrections, samples.labels, chosen))  # fmt: skip
    np.testing.assert_allclose(iou[:2], 1.0, atol=1e-6)
    np.testing.assert_allclose(iou[2:], decoded_iou(samples, samples.starts)[2:], atol=1e-12)
    assert (decoded_iou(samples, samples.starts) < 0.9).all()


def test_applied_corrections_touch_only_the_chosen_columns():
    samples, corrections = corrected_samples()
    labels, starts = samples.labels, samples.starts
    np.testing.assert_array_equal(apply_corrections(starts, corrections, labels, None), starts + corrections)  # fmt: skip
    out = apply_corrections(starts, corrections, labels, {"a": ["size", "yaw"]})
    np.testing.assert_array_equal(out[:2, :3], starts[:2, :3])
    np.testing.assert_array_equal(out[:2, 3:], starts[:2, 3:] + corrections[:2, 3:])
    np.testing.assert_array_equal(out[2:], starts[2:])  # "b" is not named: its start stays
