"""Images and boxes on their way into and out of the network.

Frames are resized once by ``input_scale`` (cv2.INTER_AREA) and padded at the bottom and
right to multiples of 32. Resizing scales corner coordinates exactly by the size ratio, so a
box in the workbench convention (pixel centres at integers) maps as
x' = (x + 0.5) * s - 0.5, and back.

Shapes: images (H, W, 3) uint8 RGB; boxes (N, 4) x1, y1, x2, y2.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pandas as pd
import torch

MULTIPLE = 32


@dataclass
class DetectionSamples:
    """Frames ready for training or evaluation: images at network scale and their boxes.

    ``frame_ids`` are unique over the set (the trainer evaluates them as COCO image ids);
    ``origin`` says where each frame came from (scene name, frame id) for reports.
    """

    images: list[np.ndarray]  # (h, w, 3) uint8 at network scale
    boxes: list[np.ndarray]  # (N_i, 4) float64, network pixels
    classes: list[np.ndarray]  # (N_i,) int64 class index
    frame_ids: np.ndarray  # (F,) int64
    frame_sizes: list[tuple[int, int]]  # original (width, height)
    origin: list[tuple[str, int]]
    class_names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.images)

    def truth_table(self):
        """DataFrame: frame_id, class, x1, y1, x2, y2 of every box, in original frame pixels."""
        rows = []
        for frame_id, boxes, classes, image, size in zip(
            self.frame_ids, self.boxes, self.classes, self.images, self.frame_sizes, strict=True
        ):
            frame = to_frame_boxes(boxes, scale_of(image.shape, size))
            for box, c in zip(frame, classes, strict=True):
                rows.append((int(frame_id), self.class_names[int(c)], *box.tolist()))
        return pd.DataFrame(rows, columns=["frame_id", "class", "x1", "y1", "x2", "y2"])


def resize_for_network(image: np.ndarray, input_scale: float) -> np.ndarray:
    """(H, W, 3) uint8 -> (round(H s), round(W s), 3) uint8, area-averaged."""
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3), got {image.shape}")
    if input_scale == 1.0:
        return np.ascontiguousarray(image)
    h, w = image.shape[:2]
    size = (max(1, round(w * input_scale)), max(1, round(h * input_scale)))
    interpolation = cv2.INTER_AREA if input_scale < 1 else cv2.INTER_LINEAR
    return cv2.resize(image, size, interpolation=interpolation)


def scale_of(network_shape, frame_size) -> tuple[float, float]:
    """(sx, sy): network pixels per frame pixel, from the resized image's shape (h, w, ...)
    and the frame's (width, height)."""
    return network_shape[1] / frame_size[0], network_shape[0] / frame_size[1]


def to_network_points(points: np.ndarray, scale: tuple[float, float]) -> np.ndarray:
    """(..., 2) frame pixels -> network pixels: (u + 0.5) * s - 0.5."""
    return (np.asarray(points, np.float64) + 0.5) * np.asarray(scale, np.float64) - 0.5


def to_frame_points(points: np.ndarray, scale: tuple[float, float]) -> np.ndarray:
    """Network pixels -> frame pixels; the inverse of ``to_network_points``."""
    return (np.asarray(points, np.float64) + 0.5) / np.asarray(scale, np.float64) - 0.5


def to_network_boxes(boxes: np.ndarray, scale: tuple[float, float]) -> np.ndarray:
    """Frame pixels -> network pixels, (N, 4) -> (N, 4): both corners as points."""
    boxes = np.asarray(boxes, np.float64)
    return to_network_points(boxes.reshape(-1, 2), scale).reshape(boxes.shape)


def to_frame_boxes(boxes: np.ndarray, scale: tuple[float, float]) -> np.ndarray:
    """Network pixels -> frame pixels; the inverse of ``to_network_boxes``."""
    boxes = np.asarray(boxes, np.float64)
    return to_frame_points(boxes.reshape(-1, 2), scale).reshape(boxes.shape)


def padded_size(height: int, width: int) -> tuple[int, int]:
    """The next multiples of 32 (the backbone's total stride)."""
    return -(-height // MULTIPLE) * MULTIPLE, -(-width // MULTIPLE) * MULTIPLE


def to_batch(images: list[np.ndarray], size: tuple[int, int] | None = None) -> torch.Tensor:
    """uint8 (h, w, 3) images -> (B, 3, H, W) float in [0, 1], zero-padded bottom / right to
    ``size`` (default: the padded size of the largest)."""
    if size is None:
        size = padded_size(max(i.shape[0] for i in images), max(i.shape[1] for i in images))
    batch = torch.zeros(len(images), 3, *size)
    for b, image in enumerate(images):
        h, w = image.shape[:2]
        batch[b, :, :h, :w] = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)
    return batch / 255.0


def one_hot(labels, classes: tuple[str, ...]) -> np.ndarray:
    """(N,) class names -> (N, max(len(classes), 1)) float32; unknown names give zeros."""
    out = np.zeros((len(labels), max(len(classes), 1)), np.float32)
    index = {c: k for k, c in enumerate(classes)}
    for i, name in enumerate(labels):
        if name in index:
            out[i, index[name]] = 1.0
    return out
