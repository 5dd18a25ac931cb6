"""Captions on notebook pictures that neither overlap one another nor leave the image.

OpenCV draws text where it is told; no library here places labels (matplotlib's
annotations work on figures, not on the uint8 frames the stages draw on). ``Captions``
keeps the rectangles already written on one image and puts each new caption at the first
free spot among a few candidates near its anchor (above the box, below it, inside its top,
then further up or down), clamped inside the image; a caption with no free spot left is
drawn at its clamped anchor on a dark backing, so it stays legible.
"""

from __future__ import annotations

import cv2
import numpy as np

FONT = cv2.FONT_HERSHEY_SIMPLEX


class Captions:
    """The captions of one (H, W, 3) uint8 ``image``, drawn in place by ``put``."""

    def __init__(self, image: np.ndarray, scale: float = 0.4, thickness: int = 1):
        self.image = image
        self.scale, self.thickness = scale, thickness
        self.placed: list[tuple[int, int, int, int]] = []  # x1, y1, x2, y2 of written text

    def _rect(self, x: int, y: int, w: int, h: int) -> tuple[int, int, int, int]:
        """The text rectangle whose baseline starts at (x, y), moved inside the image."""
        height, width = self.image.shape[:2]
        x = int(min(max(x, 0), max(width - w - 1, 0)))
        y = int(min(max(y, h + 1), height - 2))
        return x, y - h, x + w, y + 2

    def _free(self, rect) -> bool:
        x1, y1, x2, y2 = rect
        return all(x2 <= a1 or b2 <= x1 or y2 <= b1 or c2 <= y1 for a1, b1, b2, c2 in self.placed)

    def put(self, text: str, anchor_top: tuple[int, int], anchor_bottom: tuple[int, int] | None = None,
            color=(255, 255, 255)) -> tuple[int, int, int, int]:  # fmt: skip
        """Write ``text`` near a box whose top-left corner is ``anchor_top`` (and bottom-left
        ``anchor_bottom``, default the same point); returns the rectangle used."""
        (w, h), _ = cv2.getTextSize(text, FONT, self.scale, self.thickness)
        x, top = int(anchor_top[0]), int(anchor_top[1])
        bottom = int(anchor_bottom[1]) if anchor_bottom is not None else top
        step = h + 3
        candidates = [top - 3, bottom + h + 3, top + h + 3]
        candidates += [top - 3 - k * step for k in range(1, 4)] + [bottom + h + 3 + k * step for k in range(1, 4)]  # fmt: skip
        rects = [self._rect(x, y, w, h) for y in candidates]
        rect = next((r for r in rects if self._free(r)), None)
        if rect is None:  # crowded: on a dark backing at the first spot
            rect = rects[0]
            cv2.rectangle(self.image, rect[:2], rect[2:], (0, 0, 0), -1)
        self.placed.append(rect)
        cv2.putText(self.image, text, (rect[0], rect[3] - 2), FONT, self.scale, color, self.thickness, cv2.LINE_AA)  # fmt: skip
        return rect
