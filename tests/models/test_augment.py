"""Augmentation: boxes follow the image (cv2.warpAffine of masks as the reference), the
photometric jitter stays in range, and the draws come from the generator alone.

Cost: about 1 s on one test worker."""

import cv2
import numpy as np
import pytest
import torch

from workbench.models.augment import (
    AugmentConfig,
    augment_batch,
    corner_to_centre_affine,
    sample_affine,
    warp_boxes,
)


def tight_box(mask):
    vs, us = np.nonzero(mask)
    return np.array([us.min() - 0.5, vs.min() - 0.5, us.max() + 0.5, vs.max() + 0.5])


@pytest.mark.parametrize("seed", range(8))
def test_boxes_follow_the_warped_mask(seed):
    rng = np.random.default_rng(seed)
    mask = np.zeros((120, 160), np.uint8)
    r0, c0 = int(rng.integers(10, 60)), int(rng.integers(10, 80))
    mask[r0 : r0 + 40, c0 : c0 + 50] = 1
    box = torch.from_numpy(tight_box(mask)[None])
    matrices = sample_affine(
        1, (120, 160), (128, 160), AugmentConfig(), torch.Generator().manual_seed(seed)
    )
    warped_mask = cv2.warpAffine(mask, matrices[0].numpy(), (160, 128), flags=cv2.INTER_NEAREST)
    moved, keep = warp_boxes(box, matrices[0], (128, 160), min_visible=0.0, min_size=0.0)
    if not warped_mask.any():
        assert not keep.any() or float((moved[:, 2:] - moved[:, :2]).min()) <= 1.0
        return
    # Nearest-neighbour resampling moves each edge by at most half an output pixel.
    np.testing.assert_allclose(moved[0].numpy(), tight_box(warped_mask), atol=0.5 + 1e-9)


def test_identity_and_flip_known_values():
    box = torch.tensor([[9.5, 19.5, 29.5, 39.5]], dtype=torch.float64)
    identity = corner_to_centre_affine(
        *(torch.tensor([v], dtype=torch.float64) for v in (1, 1, 0, 0))
    )
    assert identity[0].tolist() == [[1, 0, 0], [0, 1, 0]]
    torch.testing.assert_close(warp_boxes(box, identity[0], (100, 100))[0], box)
    # Horizontal flip of a 100-wide image: X' = 100 - X in corner coordinates.
    flip = corner_to_centre_affine(
        *(torch.tensor([v], dtype=torch.float64) for v in (-1, 1, 100, 0))
    )
    torch.testing.assert_close(
        warp_boxes(box, flip[0], (100, 100))[0],
        torch.tensor([[69.5, 19.5, 89.5, 39.5]], dtype=torch.float64),
    )
    # Half size: corner coordinates halve.
    half = corner_to_centre_affine(
        *(torch.tensor([v], dtype=torch.float64) for v in (0.5, 0.5, 0, 0))
    )
    torch.testing.assert_close(
        warp_boxes(box, half[0], (50, 50))[0],
        torch.tensor([[4.5, 9.5, 14.5, 19.5]], dtype=torch.float64),
    )


def test_boxes_cut_by_the_crop_are_dropped_by_the_rule():
    box = torch.tensor([[-20.5, 0.0, 9.5, 30.0]], dtype=torch.float64)  # 1/3 inside
    identity = torch.tensor([[1.0, 0, 0], [0, 1.0, 0]], dtype=torch.float64)
    kept, keep = warp_boxes(box, identity, (100, 100), min_visible=0.3)
    assert keep.tolist() == [True] and kept[0, 0] == -0.5
    assert warp_boxes(box, identity, (100, 100), min_visible=0.4)[1].tolist() == [False]


def test_augment_batch_is_seeded_and_in_range():
    images = torch.rand(3, 3, 60, 80)
    boxes = [torch.tensor([[10.0, 10.0, 40.0, 30.0]])] * 3
    classes = [torch.tensor([1])] * 3
    config = AugmentConfig(hue=0.05)
    a = augment_batch(images, boxes, classes, (64, 96), config, torch.Generator().manual_seed(4))
    torch.manual_seed(999)  # the global RNG plays no part
    b = augment_batch(images, boxes, classes, (64, 96), config, torch.Generator().manual_seed(4))
    assert a[0].shape == (3, 3, 64, 96)
    torch.testing.assert_close(a[0], b[0], rtol=0, atol=0)
    for x, y in zip(a[1], b[1], strict=True):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    assert 0 <= float(a[0].min()) and float(a[0].max()) <= 1
