"""The refinement's box coding (``lift.anchor_coding``): round trips with and without the
yaw, the quarter-turn symmetry, the left-right mirror of the training augmentation, and the
decoded IoU the validation reports.

Cost: about 1 s on one test worker."""

import math

import numpy as np
import pytest
import torch

from workbench.boxes import iou_3d
from workbench.lift.anchor_coding import decode_box, decode_yaw, encode_box
from workbench.models.refine3d import RefineSamples, decoded_iou, flip_left_right
from workbench.structs import Box3D


def random_pair(rng):
    anchor = Box3D.from_upright(rng.normal(size=3), [1.5] * 3, rng.uniform(-math.pi, math.pi))
    box = Box3D.from_upright(
        anchor.center + rng.normal(0, 0.3, 3), rng.uniform(0.2, 1.2, 3), rng.uniform(-4, 4)
    )
    return anchor, box


def test_round_trip_with_the_yaw_is_the_same_box(rng):
    for _ in range(50):
        anchor, box = random_pair(rng)
        code = encode_box(anchor, box, with_yaw=True)
        assert code.shape == (8,)
        back = decode_box(anchor, code)
        np.testing.assert_allclose(back.center, box.center, atol=1e-12)
        assert iou_3d(back, box) == pytest.approx(1.0, abs=1e-6)
        # the relative yaw lies within a quarter turn either side of the anchor's axes
        relative = (back.yaw - anchor.yaw + math.pi) % (2 * math.pi) - math.pi
        assert -math.pi / 4 - 1e-9 <= relative <= math.pi / 4 + 1e-9


def test_without_the_yaw_the_box_keeps_the_anchors_axes(rng):
    anchor, box = random_pair(rng)
    code = encode_box(anchor, box)
    assert code.shape == (6,)
    np.testing.assert_allclose(decode_box(anchor, code).R, anchor.R)
    turned = Box3D.from_upright(box.center, box.size, anchor.yaw + math.pi / 2)  # a quarter turn
    exact = decode_box(anchor, encode_box(anchor, turned))
    assert iou_3d(exact, turned) == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(ValueError, match="6 or 8 values"):
        decode_box(anchor, np.zeros(7))


def test_the_mirror_of_a_box_is_the_mirror_of_its_code(rng):
    # Mirroring the anchor's grid left-right (its y axis) mirrors the box in it.
    for _ in range(20):
        anchor, box = random_pair(rng)
        local_centre = anchor.R.T @ (box.center - anchor.center)
        relative = box.yaw - anchor.yaw
        mirrored = Box3D.from_upright(
            anchor.center + anchor.R @ (local_centre * [1, -1, 1]), box.size, anchor.yaw - relative
        )
        code = torch.tensor(encode_box(anchor, box, True)[None])
        _, flipped = flip_left_right(torch.zeros(1, 6, 2, 2, 2), code)
        np.testing.assert_allclose(
            flipped[0].numpy(), encode_box(anchor, mirrored, True), atol=1e-9
        )


def test_decoded_iou_of_exact_codes_is_one(rng):
    pairs = [random_pair(rng) for _ in range(10)]
    samples = RefineSamples(
        np.zeros((10, 2, 2, 2), np.uint8), np.zeros((10, 2, 2, 2, 3), np.uint8),
        np.array(["x"] * 10, dtype=object),
        np.array([encode_box(a, b, True) for a, b in pairs]),
        np.array([[*a.center, a.size[0], a.yaw] for a, _ in pairs]),
        np.array([[*b.center, *b.size, b.yaw] for _, b in pairs]),
    )  # fmt: skip
    np.testing.assert_allclose(decoded_iou(samples, samples.targets), 1.0, atol=1e-6)
    aligned = decoded_iou(samples, samples.targets[:, :6])  # the anchor's yaw: worse
    assert (aligned <= 1.0 + 1e-9).all() and aligned.mean() < 0.95
    np.testing.assert_allclose(decode_yaw(np.zeros(10), samples.targets[:, :6]), 0.0)
