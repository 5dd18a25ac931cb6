"""TorchDetector: a network trained at half scale finds the boxes in full-size frames
(the frame <-> network mapping end to end), clips to the frame, refuses foreign classes.

Cost: about 3 s on one test worker."""

from dataclasses import replace

import pytest

from tests.models.synthetic import TINY_DETECTOR, rectangles
from workbench.detect.torch_detector import TorchDetector
from workbench.detection_table import DETECTION_COLUMNS
from workbench.evaluate.boxes2d import evaluate_boxes
from workbench.models.augment import AugmentConfig
from workbench.models.data import DetectionSamples, resize_for_network, to_network_boxes
from workbench.models.train import TrainConfig, train_detector
from workbench.structs import Scene


@pytest.fixture(scope="module")
def half_scale_model():
    frames = rectangles(4, seed=5, size=(192, 256))  # "frames" at full size
    scale = 0.5
    small = [resize_for_network(image, scale) for image in frames.images]
    samples = DetectionSamples(
        small, [to_network_boxes(b, (scale, scale)) for b in frames.boxes], frames.classes,
        frames.frame_ids, frames.frame_sizes, frames.origin, frames.class_names,
    )  # fmt: skip
    config = TrainConfig(
        detector=TINY_DETECTOR, input_scale=scale, batch_size=4, epochs=150, warmup_steps=5,
        learning_rate=1e-2, threads=1, augment=AugmentConfig(enabled=False),
    )  # fmt: skip
    model = train_detector(config, samples, progress=False)
    return TorchDetector(model, config, frames.class_names, threads=1), frames


def test_finds_the_boxes_in_full_size_frames(half_scale_model):
    detector, frames = half_scale_model
    detections = detector.detect_images(frames.images, frames.frame_ids)
    assert list(detections.columns) == list(DETECTION_COLUMNS)
    truth = frames.truth_table()
    result = evaluate_boxes(truth, detections, frames.class_names, frames.frame_ids, (256, 192))
    assert result.stats["AP50"] == 1.0
    assert detections["x1"].min() >= -0.5 and detections["x2"].max() <= 255.5
    assert detections["y1"].min() >= -0.5 and detections["y2"].max() <= 191.5


def test_scene_call_and_class_check(half_scale_model):
    detector, frames = half_scale_model
    scene = Scene("s", None, (), ("red", "blue"))
    empty = detector(scene, lambda frame: None)
    assert list(empty.columns) == list(DETECTION_COLUMNS) and len(empty) == 0
    with pytest.raises(ValueError, match="not among scene 's'"):
        detector(replace(scene, classes=("green",)), lambda frame: None)
