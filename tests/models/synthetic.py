"""Tiny synthetic detection sets: coloured rectangles on noise, with their exact boxes."""

import numpy as np

from workbench.models.backbone import BackboneConfig
from workbench.models.centernet import DetectorConfig
from workbench.models.data import DetectionSamples

TINY_BACKBONE = BackboneConfig(
    widths=(8, 16, 16, 16), blocks=(1, 1, 1, 1), stem_channels=8, pyramid_channels=16
)
TINY_DETECTOR = DetectorConfig(backbone=TINY_BACKBONE, head_channels=16)
COLORS = ((230, 30, 30), (30, 60, 230))


def rectangles(n_images: int, seed: int = 0, size=(96, 128), index0: int = 0) -> DetectionSamples:
    """Images (H, W) = ``size`` with 1..3 rectangles: class 0 red, class 1 blue."""
    rng = np.random.default_rng(seed)
    h, w = size
    images, boxes, classes = [], [], []
    for _ in range(n_images):
        image = rng.integers(90, 160, (h, w, 3)).astype(np.uint8)
        b, c = [], []
        for _ in range(int(rng.integers(1, 4))):
            k = int(rng.integers(0, 2))
            bh, bw = int(rng.integers(12, 40)), int(rng.integers(12, 40))
            r0, c0 = int(rng.integers(0, h - bh)), int(rng.integers(0, w - bw))
            image[r0 : r0 + bh, c0 : c0 + bw] = COLORS[k]
            # Outer edges of the pixels (workbench convention); later rectangles may cover
            # earlier ones, which is what real occlusion does too.
            b.append((c0 - 0.5, r0 - 0.5, c0 + bw - 0.5, r0 + bh - 0.5))
            c.append(k)
        images.append(image)
        boxes.append(np.asarray(b, np.float64))
        classes.append(np.asarray(c, np.int64))
    return DetectionSamples(
        images, boxes, classes, np.arange(index0, index0 + n_images), [(w, h)] * n_images,
        [("synthetic", i) for i in range(n_images)], ("red", "blue"),
    )  # fmt: skip
