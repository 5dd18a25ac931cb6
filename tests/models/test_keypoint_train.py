"""Training the keypoint network: points move with the image under augmentation, the peak
decode against the single-best decode and brute force, matching and accuracy against
hand-computed values, and a short seeded run that is reproducible and learns.

Cost: about 3 s on one test worker."""

import numpy as np
import pytest
import torch

from tests.models.test_keypoints import SMALL
from workbench.models.augment import AugmentConfig, corner_to_centre_affine
from workbench.models.data import to_frame_points, to_network_points
from workbench.models.keypoint_train import (
    KeypointSamples,
    KeypointTrainConfig,
    augment_keypoint_batch,
    keypoint_accuracy,
    match_objects,
    predict_keypoint_samples,
    symmetric_point_error,
    train_keypoints,
    warp_points,
)
from workbench.models.keypoints import (
    KeypointConfig,
    decode_keypoint_peaks,
    decode_keypoints,
    symmetric_orders,
)


def test_network_and_frame_points_round_trip(rng):
    points = rng.uniform(-10, 700, (5, 9, 2))
    scale = (416 / 640, 312 / 480)
    np.testing.assert_allclose(to_frame_points(to_network_points(points, scale), scale), points)
    # Pixel edges scale exactly: the frame's outer corner -0.5 stays -0.5.
    np.testing.assert_allclose(
        to_network_points(np.array([-0.5, 639.5]), (0.5, 0.5)), [-0.5, 319.5]
    )


def test_points_follow_the_warped_image():
    """A bright pixel at each point: after the augmentation's warp the brightest pixel sits
    where the warped point says (photometric jitter off)."""
    config = AugmentConfig(flip=0.0, scale=(0.8, 1.3), brightness=0, contrast=0, saturation=0)
    generator = torch.Generator().manual_seed(3)
    image = torch.zeros(1, 3, 64, 96, dtype=torch.float64)
    point = torch.tensor([[[40.0, 30.0]] * 9], dtype=torch.float64)
    image[0, :, 30, 40] = 1.0
    target = {"points": point, "classes": torch.tensor([0]), "symmetry": ["none"]}
    warped, (out,) = augment_keypoint_batch(image.float(), [target], (64, 96), config, generator)
    row, column = np.unravel_index(int(torch.argmax(warped[0, 0])), (64, 96))
    assert (
        np.hypot(column - float(out["points"][0, 0, 0]), row - float(out["points"][0, 0, 1])) < 1.0
    )


def test_warp_points_is_the_affine_matrix():
    m = corner_to_centre_affine(
        torch.tensor([1.5]), torch.tensor([0.75]), torch.tensor([3.0]), torch.tensor([-2.0])
    )[0]
    p = torch.tensor([[[10.0, 20.0], [0.0, 0.0]]], dtype=torch.float64)
    expected = torch.stack([p[..., 0] * m[0, 0] + m[0, 2], p[..., 1] * m[1, 1] + m[1, 2]], -1)
    torch.testing.assert_close(warp_points(p, m), expected)


def _grid(peaks, shape=(1, 4, 5), n_classes=2):
    """Outputs with confidence logits +4 at ``peaks`` [(row, col, class)], -4 elsewhere."""
    b, sh, sw = shape
    confidence = torch.full(shape, -4.0)
    classes = torch.zeros(b, sh, sw, n_classes)
    for r, c, k in peaks:
        confidence[0, r, c] = 4.0
        classes[0, r, c, k] = 6.0
    points = torch.rand(b, sh, sw, 9, 2, generator=torch.Generator().manual_seed(0))
    return {"points": points, "confidence": confidence, "classes": classes}


def test_peak_decode_finds_every_object_and_matches_the_single_best_decode():
    outputs = _grid([(0, 0, 0), (3, 4, 0), (2, 1, 1)])
    found = decode_keypoint_peaks(outputs, min_score=0.3)[0]
    assert sorted((d["class"], d["cell"]) for d in found) == [(0, (0, 0)), (0, (3, 4)), (1, (2, 1))]
    best = {d["class"]: d for d in decode_keypoints(outputs)[0]}
    for d in found:
        if d["cell"] == best[d["class"]]["cell"]:
            torch.testing.assert_close(d["points"], best[d["class"]]["points"])
    # Brute force: the weighted mean over the clipped 3 x 3 window of cell (3, 4).
    from workbench.models.keypoints import to_pixels

    pixels = to_pixels(outputs["points"])[0, 2:4, 3:5].reshape(-1, 9, 2)
    weights = torch.sigmoid(outputs["confidence"][0, 2:4, 3:5]).reshape(-1)
    expected = (weights[:, None, None] * pixels).sum(0) / weights.sum()
    corner = next(d for d in found if d["cell"] == (3, 4))
    torch.testing.assert_close(corner["points"], expected)
    assert decode_keypoint_peaks(outputs, min_score=0.99)[0] == []


def test_symmetric_error_and_matching_known_values():
    truth = np.arange(18, dtype=np.float64).reshape(9, 2) * 10
    turned = truth[symmetric_orders("2-fold")[1].numpy()]
    assert symmetric_point_error(turned, truth, "2-fold") == 0.0
    assert symmetric_point_error(turned, truth, "none") > 10
    assert symmetric_point_error(truth + [3.0, 4.0], truth, "none") == pytest.approx(5.0)
    found = [{"class": 0, "points": truth + 100}, {"class": 0, "points": truth + 1}]
    truths = np.stack([truth, truth + 100, truth + 500])
    assert sorted(match_objects(found, truths, np.array([0, 0, 0]), 64.0)) == [(0, 1), (1, 0)]
    assert match_objects(found, truths, np.array([1, 1, 1]), 64.0) == []


def test_accuracy_counts_unmatched_objects_as_failures():
    truth = np.zeros((2, 9, 2)) + 50
    samples = KeypointSamples(
        [np.zeros((32, 32, 3), np.uint8)], [truth], [np.array([0, 0])], [["none", "none"]],
        [np.array([1, 2])], [(32, 32)], [("s", 0)], ("a",),
    )  # fmt: skip
    predictions = [[{"class": 0, "score": 0.9, "points": truth[0] + [3.0, 0.0]}]]
    acc = keypoint_accuracy(predictions, samples, KeypointTrainConfig())
    assert acc == {
        "acc5_points": 0.5,
        "mean_px": 3.0,
        "p90_px": 3.0,
        "found": 0.5,
        "n_objects": 2.0,
    }


def _squares(n, seed=0):
    """Images of one white square whose 9 'control points' are its corners, twice, and its
    centre: a target the tiny network can learn in seconds."""
    rng = np.random.default_rng(seed)
    images, points = [], []
    for _ in range(n):
        image = np.full((64, 64, 3), 40, np.uint8)
        x, y = rng.integers(8, 40, 2)
        image[y : y + 16, x : x + 16] = 255
        corners = np.array([[x, y], [x + 15, y], [x + 15, y + 15], [x, y + 15]], np.float64)
        points.append(np.concatenate([corners, corners, [[x + 7.5, y + 7.5]]])[None])
        images.append(image)
    return KeypointSamples(
        images, points, [np.array([0])] * n, [["none"]] * n, [np.array([1])] * n,
        [(64, 64)] * n, [("squares", i) for i in range(n)], ("square",),
    )  # fmt: skip


def test_a_short_run_is_reproducible_and_learns():
    config = KeypointTrainConfig(
        keypoints=KeypointConfig(backbone=SMALL, head_channels=16), augment=AugmentConfig(
            enabled=False, flip=0.0), input_scale=1.0, epochs=30, batch_size=8,
        learning_rate=5e-3, warmup_steps=5, threads=1, min_score=0.0,
    )  # fmt: skip
    train = _squares(16)
    reports = []
    first = train_keypoints(
        config, train, train, on_epoch=lambda r, m, o: reports.append(r), progress=False
    )
    second = train_keypoints(config, train, progress=False)
    for (name, a), b in zip(first.state_dict().items(), second.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, msg=name)
    assert reports[-1].losses["points"] < 0.25 * reports[0].losses["points"]
    errors = [r.validation["mean_px"] for r in reports]
    assert errors[-1] < errors[0]
    predictions = predict_keypoint_samples(first, train, config)
    assert all(len(p) >= 1 for p in predictions)
    with pytest.raises(ValueError, match="flip"):
        KeypointTrainConfig(augment=AugmentConfig(flip=0.5))
