"""Pictures of the two-view pipeline for notebooks, drawn with OpenCV: the filters side by
side and the matches before and after RANSAC."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from workbench.palette import DROPPED, KEPT
from workbench.sfm.two_view import TwoViewConfig, TwoViewResult, detect_features, preprocess


def _label(image: np.ndarray, text: str) -> np.ndarray:

    out = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB) if image.ndim == 2 else image.copy()
    scale = max(0.35, out.shape[1] / 1000)
    (width, height), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    cv2.rectangle(out, (0, 0), (width + 8, height + base + 8), (0, 0, 0), -1)
    cv2.putText(
        out, text, (4, height + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA
    )
    return out


def filter_panels(image: np.ndarray, config: TwoViewConfig) -> np.ndarray:
    """(H, 4 W, 3) uint8: the grey image unfiltered, after the median alone, after the
    Gaussian alone and after both (the kernel sizes of ``config``, the paper's 9 and 5 when
    it turns them off), each with FAST's keypoint count written on it."""
    median = config.median_kernel or 9
    gaussian = config.gaussian_kernel or 5
    settings = [
        ("original", replace(config, median_kernel=0, gaussian_kernel=0)),
        (f"median {median}", replace(config, median_kernel=median, gaussian_kernel=0)),
        (
            f"Gaussian {gaussian}x{gaussian}",
            replace(config, median_kernel=0, gaussian_kernel=gaussian),
        ),
        ("both", replace(config, median_kernel=median, gaussian_kernel=gaussian)),
    ]
    panels = []
    for name, setting in settings:
        gray = preprocess(image, setting)
        n = len(detect_features(gray, setting)[0])
        panels.append(_label(gray, f"{name}: {n} features"))
    return np.hstack(panels)


def draw_matches(
    image1: np.ndarray, image2: np.ndarray, result: TwoViewResult, max_lines: int = 300
) -> np.ndarray:
    """(H, W1 + W2, 3) uint8: the two images side by side with up to ``max_lines`` matches
    (evenly sampled): RANSAC's inliers bluish green, the matches it rejected vermillion."""

    def rgb(image):
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB) if image.ndim == 2 else image

    left, right = rgb(np.asarray(image1)), rgb(np.asarray(image2))
    height = max(left.shape[0], right.shape[0])
    canvas = np.zeros((height, left.shape[1] + right.shape[1], 3), np.uint8)
    canvas[: left.shape[0], : left.shape[1]] = left
    canvas[: right.shape[0], left.shape[1] :] = right
    matches = result.matches
    pick = np.linspace(0, len(matches) - 1, min(max_lines, len(matches))).astype(int)
    offset = np.array([left.shape[1], 0])
    for k in pick:
        a = result.keypoints1[matches[k, 0]]
        b = result.keypoints2[matches[k, 1]] + offset
        color = KEPT if result.inliers[k] else DROPPED
        cv2.line(
            canvas,
            tuple(np.rint(a).astype(int)),
            tuple(np.rint(b).astype(int)),
            color,
            1,
            cv2.LINE_AA,
        )
    return canvas
