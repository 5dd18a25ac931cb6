"""The crop stage of the keypoint localisation: the soft-argmax against its closed form, the
window's matrix against cv2.resize's mapping and a bright pixel, round trips between frame
and crop pixels, the symmetric loss against brute force, config errors, and a short seeded
run that is reproducible and undoes its windows' jitter, and the two stages validated
together keeping, per class, the better of the first stage's points and the refined ones;
the last pass's test windows (their offsets' known values, the alignment of quarter-turned
orders, and the average against each window's points mapped back by hand); the mirrored
windows' reflection of the box against OpenCV's projection of the reflected scene, and their
average by hand; the mirrored training samples against the crop flipped by hand and the
reflection's points, only for the flip classes.

Cost: about 8 s on one test worker."""

from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch

from tests.models.test_keypoint_train import _squares
from tests.models.test_keypoints import SMALL
from workbench.models.augment import AugmentConfig
from workbench.models.keypoint_crop_train import (
    CropTrainConfig,
    build_crop_model,
    crop_validation,
    mirrored_samples,
    object_index,
    refine_keypoints,
    refine_points,
    train_crop_keypoints,
    two_stage_validation,
)
from workbench.models.keypoint_crops import (
    CropConfig,
    CropKeypointNet,
    CropWindow,
    align_to,
    averaged_window_offsets,
    crop_point_loss,
    crop_window,
    cut_crop,
    heatmap_cross_entropy,
    mirror_crop_points,
    soft_argmax,
)
from workbench.models.keypoints import symmetric_orders
from workbench.structs import Box3D


def test_soft_argmax_of_a_sharp_peak_is_its_cell_centre():
    logits = torch.full((1, 2, 8, 10), -1e4)
    logits[0, 0, 3, 7] = 0.0
    logits[0, 1, 0, 0] = 0.0
    points = soft_argmax(logits, stride=4)
    np.testing.assert_allclose(points[0].numpy(), [[7.5 * 4 - 0.5, 3.5 * 4 - 0.5], [1.5, 1.5]])


def test_soft_argmax_of_flat_logits_is_the_map_centre():
    points = soft_argmax(torch.zeros(2, 9, 8, 8), stride=4)
    np.testing.assert_allclose(points.numpy(), np.full((2, 9, 2), 15.5), atol=1e-5)


def test_network_shapes():
    config = CropConfig(classes=("a", "b"), crop_size=64, backbone=SMALL, head_channels=8)
    out = CropKeypointNet(config)(torch.rand(3, 3, 64, 64), torch.tensor([0, 1, 1]))
    assert out.shape == (3, 9, 2)
    assert ((out > -0.5) & (out < 63.5)).all()


def test_a_given_backbone_replaces_the_seeded_one_and_leaves_the_head_seeded():
    config = CropTrainConfig(crops=CropConfig(crop_size=64, backbone=SMALL, head_channels=8))
    seeded = build_crop_model(config, ("a",))
    torch.manual_seed(123)
    other = CropKeypointNet(replace(config.crops, classes=("a",))).backbone.state_dict()
    started = build_crop_model(config, ("a",), backbone=other)
    for key, value in started.backbone.state_dict().items():
        assert torch.equal(value, other[key]), key
    assert not torch.equal(started.backbone.stem[0].weight, seeded.backbone.stem[0].weight)
    for key, value in started.heatmaps.state_dict().items():
        assert torch.equal(value, seeded.heatmaps.state_dict()[key]), key


def test_window_matrix_is_cv2_resize_mapping():
    """A bright pixel of the frame lands where the window's matrix puts it, for windows
    larger (area-resized) and smaller (bilinear) than the crop."""
    frame = np.zeros((200, 300, 3), np.uint8)
    frame[118:123, 148:153] = 255  # a 5 x 5 blob centred on (150, 120)
    for side in (40, 100, 160):
        window = CropWindow(x0=150 - side // 2 + 3, y0=120 - side // 2 - 2, side=side, size=64)
        crop = cut_crop(frame, window).astype(np.float64)[..., 0]
        rows, cols = np.mgrid[0:64, 0:64]
        centroid = np.array([(crop * cols).sum(), (crop * rows).sum()]) / crop.sum()
        np.testing.assert_allclose(centroid, window.to_crop(np.array([150.0, 120.0])), atol=0.05)
        # cv2.resize of the same slice is the crop (inside the frame).
        reference = cv2.resize(
            frame[window.y0 : window.y0 + side, window.x0 : window.x0 + side], (64, 64),
            interpolation=cv2.INTER_AREA if side > 64 else cv2.INTER_LINEAR,
        )  # fmt: skip
        np.testing.assert_array_equal(cut_crop(frame, window), reference)


def test_window_outside_the_frame_is_zero_there():
    frame = np.full((50, 50, 3), 200, np.uint8)
    crop = cut_crop(frame, CropWindow(x0=-25, y0=-25, side=50, size=32))
    assert crop[:14, :14].max() == 0 and crop[18:, 18:].min() == 200


def test_frame_and_crop_points_round_trip(rng):
    window = CropWindow(x0=-13, y0=40, side=217, size=128)
    points = rng.uniform(-50, 400, (9, 2))
    np.testing.assert_allclose(window.to_frame(window.to_crop(points)), points)
    # The window's outer pixel edges are the crop's.
    np.testing.assert_allclose(window.to_crop(np.array([-13.5, 39.5])), [-0.5, -0.5])
    np.testing.assert_allclose(window.to_crop(np.array([203.5, 256.5])), [127.5, 127.5])


def test_crop_window_is_centred_on_the_points_extent():
    config = CropConfig(crop_size=64, context=1.5)
    points = np.array([[100.0, 50.0], [200.0, 50.0], [200.0, 110.0]] * 3)
    window = crop_window(points, config)
    assert window.side == 150
    np.testing.assert_allclose(window.to_frame(np.array([31.5, 31.5])), [150.0, 80.0], atol=0.5)
    shifted = crop_window(points, config, shift=(0.1, 0.0), scale=2.0)
    assert shifted.side == 300
    np.testing.assert_allclose(shifted.to_frame(np.array([31.5, 31.5])), [160.0, 80.0], atol=0.5)
    with pytest.raises(ValueError, match=r"\(9, 2\)"):
        crop_window(np.zeros((8, 2)), config)
    with pytest.raises(ValueError, match="finite"):
        crop_window(np.full((9, 2), np.nan), config)


def _peaks(cells: np.ndarray, rows: int = 16, cols: int = 16) -> torch.Tensor:
    """(B, 9, 2) integer (column, row) cells -> (B, 9, rows, cols) logits peaked there."""
    logits = torch.full((*cells.shape[:2], rows, cols), -1e4, dtype=torch.float64)
    for b in range(cells.shape[0]):
        for k in range(cells.shape[1]):
            logits[b, k, cells[b, k, 1], cells[b, k, 0]] = 0.0
    return logits


def test_symmetric_loss_is_the_brute_force_minimum(rng):
    config = CropConfig()
    cells = rng.integers(0, 16, (3, 9, 2))
    predicted = (cells + 0.5) * 4 - 0.5  # the peaks' soft-argmax
    target = torch.from_numpy(rng.uniform(0, 64, (3, 9, 2)))
    symmetry = ["none", "2-fold", "4-fold"]
    expected = np.mean([
        min(float(np.abs(predicted[i] - target[i][o].numpy()).sum(-1).mean()) for o in symmetric_orders(s))
        for i, s in enumerate(symmetry)
    ])  # fmt: skip
    loss = crop_point_loss(_peaks(cells), target, symmetry, config)
    assert float(loss["points"]) == pytest.approx(expected)
    assert float(loss["total"]) == pytest.approx(expected + float(loss["heatmap"]))
    # An equivalent corner order costs nothing; without the symmetry it does.
    turned = torch.from_numpy(predicted[2][symmetric_orders("4-fold")[1]][None])
    assert float(crop_point_loss(_peaks(cells[2:]), turned, ["4-fold"], config)["points"]) == 0.0
    plain = CropConfig(symmetry_aware=False)
    assert float(crop_point_loss(_peaks(cells[2:]), turned, ["4-fold"], plain)["points"]) > 1.0


def test_heatmap_cross_entropy_known_values():
    # A flat map against any target: log of the cell count.
    flat = heatmap_cross_entropy(torch.zeros(2, 9, 8, 8), torch.full((2, 9, 2), 13.0), 1.5)
    assert float(flat) == pytest.approx(np.log(64))
    # A map equal to the target's Gaussian has the Gaussian's entropy, the minimum.
    target = torch.tensor([[[13.5, 21.5]]])
    cells = (target + 0.5) / 4 - 0.5
    ys, xs = torch.meshgrid(torch.arange(8.0), torch.arange(8.0), indexing="ij")
    g = torch.exp(-((xs - cells[0, 0, 0]) ** 2 + (ys - cells[0, 0, 1]) ** 2) / (2 * 1.5**2))
    g = g / g.sum()
    best = heatmap_cross_entropy(torch.log(g)[None, None], target, 1.5)
    assert float(best) == pytest.approx(float(-(g * torch.log(g)).sum()), rel=1e-6)
    worse = heatmap_cross_entropy(torch.log(g).roll(2, 1)[None, None], target, 1.5)
    assert float(worse) > float(best)


def test_config_errors():
    with pytest.raises(ValueError, match="multiple of 32"):
        CropConfig(crop_size=100)
    with pytest.raises(ValueError, match="context"):
        CropConfig(context=0.5)
    with pytest.raises(ValueError, match="jitter"):
        CropConfig(jitter_shift=0.6)
    with pytest.raises(ValueError, match="iterations"):
        CropConfig(iterations=0)
    with pytest.raises(ValueError, match="test_windows"):
        CropConfig(test_windows=3)
    with pytest.raises(ValueError, match="test_shift"):
        CropConfig(test_shift=0.0)
    with pytest.raises(ValueError, match="flip_classes"):
        CropConfig(flip_classes=("",))
    with pytest.raises(ValueError, match="flip"):
        CropTrainConfig(augment=AugmentConfig(flip=0.5))
    with pytest.raises(ValueError, match=r"flip_classes names \['sofa'\]"):
        build_crop_model(CropTrainConfig(crops=CropConfig(flip_classes=("sofa",))), ("chair",))
    with pytest.raises(ValueError, match="match_px"):
        CropTrainConfig(match_px=0.0)
    with pytest.raises(ValueError, match="mirror must be a probability"):
        CropTrainConfig(mirror=1.5)


TINY = CropTrainConfig(
    crops=CropConfig(crop_size=64, backbone=SMALL, head_channels=16, jitter_shift=0.3),
    augment=AugmentConfig(enabled=False, flip=0.0), epochs=24, batch_size=8,
    learning_rate=5e-3, warmup_steps=5, threads=1,
)  # fmt: skip


def test_a_short_run_is_reproducible_and_undoes_the_jitter():
    train, validation = _squares(32), _squares(8, seed=1)
    reports = []
    first = train_crop_keypoints(TINY, train, validation, on_epoch=lambda r, m, o: reports.append(r), progress=False)  # fmt: skip
    second = train_crop_keypoints(TINY, train, progress=False)
    for (name, a), b in zip(first.state_dict().items(), second.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, msg=name)
    assert len(object_index(train)) == 32
    last = reports[-1].validation
    assert last == crop_validation(first, validation, TINY)  # validation windows are fixed
    assert last["n_objects"] == 8
    assert last["mean_px"] < reports[0].validation["mean_px"]
    assert last["mean_px"] < last["start_mean_px"]
    # On a first stage's predictions: points replaced, the first stage's kept.
    predictions = [[{"class": 0, "score": 0.8, "points": validation.points[0][0] + 2.0}], []]
    refined = refine_keypoints(first, validation.images[:2], predictions)
    assert len(refined[0]) == 1 and refined[1] == []
    np.testing.assert_array_equal(refined[0][0]["first_points"], predictions[0][0]["points"])
    assert refined[0][0]["score"] == 0.8 and refined[0][0]["points"].shape == (9, 2)
    # Only the classes asked for are refined; the others keep the first stage's points.
    kept = refine_keypoints(first, validation.images[:2], predictions, classes=set())
    np.testing.assert_array_equal(kept[0][0]["points"], predictions[0][0]["points"])
    np.testing.assert_array_equal(refine_keypoints(first, validation.images[:2], predictions,
                                                   classes={0})[0][0]["points"], refined[0][0]["points"])  # fmt: skip
    _two_stages_choose_the_better_per_class(first, validation)


def _two_stages_choose_the_better_per_class(model, validation):
    """A first stage whose points are all off by (6, 8) px (10 px, known) is refined; an
    exact one is kept as it is. A far prediction matches nothing."""
    from dataclasses import replace

    shifted = [[{"class": 0, "score": 0.9, "points": p[0] + [6.0, 8.0]}] for p in validation.points]  # fmt: skip
    shifted[0].append({"class": 0, "score": 0.5, "points": np.full((9, 2), 500.0)})
    result = two_stage_validation(model, replace(validation, first_stage=shifted), TINY)
    np.testing.assert_allclose(result["per_class"]["square"]["first_stage_px"], 10.0)
    np.testing.assert_allclose(result["per_class"]["square"]["first_stage_point_px"], [10.0] * 9)
    assert result["per_class"]["square"]["n_objects"] == 8 and result["found"] == 1.0
    assert result["refine_classes"] == ["square"]  # the tiny model undoes 10 px of shift
    assert result["mean_px"] == result["per_class"]["square"]["refined_px"]
    exact = [[{"class": 0, "score": 0.9, "points": p[0]}] for p in validation.points]
    result = two_stage_validation(model, replace(validation, first_stage=exact), TINY)
    assert result["refine_classes"] == [] and result["mean_px"] == 0.0
    assert result["per_class"]["square"]["refined_px"] > 0
    # The crop stage's validation after a first stage: the two stages' error, and the
    # windows' own beside it.
    together = crop_validation(model, replace(validation, first_stage=exact), TINY)
    assert together["mean_px"] == 0.0 and together["refine_classes"] == []
    assert together["window_mean_px"] == crop_validation(model, validation, TINY)["mean_px"]


def test_averaged_window_offsets_known_values():
    np.testing.assert_array_equal(averaged_window_offsets(CropConfig()), [[0, 0]])
    five = averaged_window_offsets(CropConfig(test_windows=5, test_shift=0.1))
    np.testing.assert_allclose(five, [[0, 0], [0.1, 0], [-0.1, 0], [0, 0.1], [0, -0.1]])
    nine = averaged_window_offsets(CropConfig(test_windows=9, test_shift=0.1))
    np.testing.assert_allclose(nine[:5], five)
    np.testing.assert_allclose(np.abs(nine[5:]), 0.1)  # the four diagonals
    assert len({tuple(o) for o in nine[5:]}) == 4


def test_align_to_undoes_a_quarter_turn_and_keeps_an_unturned_order(rng):
    reference = rng.uniform(0, 200, (9, 2))
    for turn in symmetric_orders("4-fold").numpy():
        noisy = reference + rng.normal(0, 0.5, (9, 2))
        np.testing.assert_array_equal(align_to(reference, noisy[turn]), noisy)


class _FixedOutputs(torch.nn.Module):
    """A stand-in crop network whose k-th call returns outputs[k] (B, 9, 2) crop pixels."""

    def __init__(self, config, outputs):
        super().__init__()
        self.config, self.outputs, self.calls = config, list(outputs), 0
        self.anchor = torch.nn.Parameter(torch.zeros(1))

    def forward(self, crops, classes):
        out = self.outputs[self.calls]
        self.calls += 1
        return torch.as_tensor(out, dtype=torch.float32).expand(len(crops), 9, 2)


def test_the_last_pass_averages_its_windows_points_mapped_back_by_hand(rng):
    config = CropConfig(crop_size=64, test_windows=5, test_shift=0.1)
    image = np.zeros((240, 320, 3), np.uint8)
    points = np.array([[100, 60], [180, 60], [180, 140], [100, 140], [110, 50], [190, 50],
                       [190, 130], [110, 130], [145, 95]], np.float64)  # fmt: skip
    crop_points = rng.uniform(5, 59, (9, 2))
    turned = crop_points[symmetric_orders("4-fold").numpy()[1]]
    # The fourth window names the corners a quarter turn on: aligned back before the mean.
    outputs = [crop_points, crop_points, crop_points, turned, crop_points]
    model = _FixedOutputs(config, outputs)
    refined = refine_points(model, [image], [points], [0], iterations=1)[0]
    by_hand = [crop_window(points, config, shift).to_frame(crop_points)
               for shift in averaged_window_offsets(config)]  # fmt: skip
    np.testing.assert_allclose(refined, np.mean(by_hand, axis=0), atol=1e-5)
    assert model.calls == 5
    # One window, and only the last pass averages: 2 passes, 1 + 5 calls.
    one_window = _FixedOutputs(replace(config, test_windows=1), outputs)
    single = refine_points(one_window, [image], [points], [0], iterations=1)
    np.testing.assert_allclose(single[0], by_hand[0], atol=1e-5)
    twice = _FixedOutputs(config, [crop_points] * 6)
    refine_points(twice, [image], [points], [0], iterations=2)
    assert twice.calls == 6


def _project(points_camera: np.ndarray, fx: float, cx: float, cy: float) -> np.ndarray:
    """OpenCV's pinhole projection of (N, 3) camera-frame points (no distortion)."""
    k = np.array([[fx, 0, cx], [0, fx, cy], [0, 0, 1]])
    uv, _ = cv2.projectPoints(points_camera, np.zeros(3), np.zeros(3), k, None)
    return uv.reshape(-1, 2)


def test_mirrored_points_are_the_reflected_scenes_box_renamed(rng):
    # The frame mirrored left to right is the scene reflected across the camera's x = 0 plane
    # (principal point at the frame's middle): its box is the box reflected across its own x
    # axis, M R D with the box's points renamed. Mirroring that box's projected points back
    # must give the original box's points in their own order.
    size, fx = 320, 280.0
    cx = (size - 1) / 2
    m, d = np.diag([-1.0, 1.0, 1.0]), np.diag([-1.0, 1.0, 1.0])
    for _ in range(5):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        r = q * np.sign(np.linalg.det(q))
        box = Box3D(rng.uniform([-0.5, -0.5, 4], [0.5, 0.5, 6]), rng.uniform(0.5, 2, 3), r)
        reflected = Box3D(m @ box.center, box.size, m @ r @ d)
        nine = lambda b: _project(np.vstack([b.corners(), b.center]), fx, cx, cx)  # noqa: E731
        np.testing.assert_allclose(mirror_crop_points(nine(reflected), size), nine(box), atol=1e-9)
        assert not np.allclose(size - 1 - nine(reflected)[:, 0], nine(box)[:, 0])  # renamed


class _RecordingOutputs(_FixedOutputs):
    """The stand-in that also keeps each call's crops and classes."""

    def forward(self, crops, classes):
        self.inputs = getattr(self, "inputs", []) + [(crops.clone(), classes.clone())]
        return super().forward(crops, classes)


def test_flip_classes_average_their_mirrored_windows_mapped_back_by_hand(rng):
    config = CropConfig(classes=("a", "b"), crop_size=64, test_windows=5, flip_classes=("a",))
    image = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    points = np.array([[100, 60], [180, 60], [180, 140], [100, 140], [110, 50], [190, 50],
                       [190, 130], [110, 130], [145, 95]], np.float64)  # fmt: skip
    crop_points = rng.uniform(5, 59, (9, 2))
    shifted = crop_points + [0.7, -0.3]
    # The mirrored windows' network points: the shifted points as a mirrored crop shows them.
    outputs = [crop_points] * 5 + [mirror_crop_points(shifted, 64)] * 5
    model = _RecordingOutputs(config, outputs)
    # Object 0 is of class a (mirrored too), object 1 of class b (plain windows only).
    a, b = refine_points(model, [image, image], [points, points + 20], [0, 1], iterations=1)
    assert model.calls == 10
    for (plain, _), (mirrored, classes) in zip(model.inputs[:5], model.inputs[5:], strict=True):
        assert classes.tolist() == [0]
        torch.testing.assert_close(mirrored[0], plain[0].flip(-1))
    offsets = averaged_window_offsets(config)
    by_hand = [crop_window(points, config, o).to_frame(crop_points) for o in offsets]
    by_hand += [crop_window(points, config, o).to_frame(shifted) for o in offsets]
    np.testing.assert_allclose(a, np.mean(by_hand, axis=0), atol=1e-5)
    plain_b = [crop_window(points + 20, config, o).to_frame(crop_points) for o in offsets]
    np.testing.assert_allclose(b, np.mean(plain_b, axis=0), atol=1e-5)


def test_mirrored_training_samples_flip_the_crop_and_rename_its_points(rng):
    crops = torch.from_numpy(rng.uniform(size=(6, 3, 32, 32))).float()
    target = torch.from_numpy(rng.uniform(2, 30, (6, 9, 2))).float()
    classes = torch.tensor([0, 1, 0, 1, 0, 1])
    every = mirrored_samples(crops, target, classes, {0}, 1.0, torch.Generator().manual_seed(0))
    for j in range(6):
        if classes[j] == 0:  # a flip class: mirrored, its points those of the reflected box
            torch.testing.assert_close(every[0][j], crops[j].flip(-1))
            np.testing.assert_allclose(every[1][j].numpy(),
                                       mirror_crop_points(target[j].numpy(), 32), atol=1e-5)  # fmt: skip
        else:  # not a flip class: as it was
            torch.testing.assert_close(every[0][j], crops[j])
            torch.testing.assert_close(every[1][j], target[j])
    # Mirroring twice gives the sample back; chance 0 mirrors nothing; the inputs stay.
    twice = mirrored_samples(*every, classes, {0}, 1.0, torch.Generator().manual_seed(0))
    torch.testing.assert_close(twice[0], crops)
    torch.testing.assert_close(twice[1], target, atol=1e-5, rtol=0)
    none = mirrored_samples(crops, target, classes, {0}, 0.0, torch.Generator().manual_seed(0))
    assert none[0] is crops and none[1] is target
    # A chance of one half mirrors about half of many flip-class samples, seeded.
    many = torch.zeros(400, dtype=torch.long)
    big = torch.zeros(400, 1, 1, 2)
    big[..., 1] = 1.0  # the right column set: a mirrored crop has it on the left
    half = mirrored_samples(
        big, torch.zeros(400, 9, 2), many, {0}, 0.5, torch.Generator().manual_seed(1)
    )
    flipped = int((half[0][:, 0, 0, 0] == 1).sum())
    assert 160 < flipped < 240
    again = mirrored_samples(
        big, torch.zeros(400, 9, 2), many, {0}, 0.5, torch.Generator().manual_seed(1)
    )
    torch.testing.assert_close(again[0], half[0])


def test_a_run_with_mirrored_samples_is_reproducible_and_differs_from_one_without():
    train = _squares(16)
    mirrored = replace(TINY, epochs=2, mirror=0.5,
                       crops=replace(TINY.crops, flip_classes=("square",)))  # fmt: skip
    first = train_crop_keypoints(mirrored, train, progress=False).state_dict()
    second = train_crop_keypoints(mirrored, train, progress=False).state_dict()
    plain = train_crop_keypoints(replace(mirrored, mirror=0.0), train, progress=False).state_dict()
    for name, a in first.items():
        torch.testing.assert_close(a, second[name], msg=name)
    assert any(not torch.equal(a, plain[name]) for name, a in first.items())
