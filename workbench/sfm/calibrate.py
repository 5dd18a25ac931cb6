"""Chessboard calibration (Zhang's method, the SfM paper's first step), through OpenCV.

``find_corners`` is OpenCV's ``findChessboardCorners`` refined by ``cornerSubPix`` (the
window and stopping rule of OpenCV's calibration sample); ``calibrate`` is
``calibrateCameraExtended`` with the workbench's distortion model (k1, k2, p1, p2, k3). What
is added: images whose board is not found (or whose size differs) are kept in the per-image
table with the reason instead of vanishing, and every image's reprojection error is reported.
Nothing here reads files; ``dataio.camera_file`` writes and reads the result.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import pandas as pd

from workbench.structs import Camera, Distortion, Intrinsics


@dataclass(frozen=True)
class ChessboardConfig:
    """The board (inner corners per row ``cols`` and per column ``rows``, square side in
    metres), the sub-pixel refinement (half the search window's side, iterations, stopping
    step in pixels) and the calibration's constraints (OpenCV's CALIB_FIX_ASPECT_RATIO,
    CALIB_ZERO_TANGENT_DIST, CALIB_FIX_K3).

    The refinement defaults are those of OpenCV's calibration sample (a 23 x 23 window,
    30 iterations or 0.1 px), with which OpenCV's reference calibration of its own sample
    board is reproduced to the printed digits. On that 640 x 480 set a half-window of 5
    halves the RMS (0.20 against 0.39 px) and moves fx by 0.6 %: the large window reaches
    into neighbouring squares when they are ~30 px wide, so set it smaller for small boards.
    """

    cols: int = 9
    rows: int = 6
    square: float = 0.025
    fix_aspect_ratio: bool = False
    zero_tangential: bool = False
    fix_k3: bool = False
    subpix_half_window: int = 11
    subpix_iterations: int = 30
    subpix_eps: float = 0.1

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2:
            raise ValueError(
                f"ChessboardConfig: a board needs at least 2 x 2 inner corners, "
                f"got {self.cols} x {self.rows}"
            )
        if not self.square > 0:
            raise ValueError(f"ChessboardConfig.square must be > 0 metres, got {self.square}")
        if self.subpix_half_window < 1:
            raise ValueError(
                f"ChessboardConfig.subpix_half_window must be >= 1, got {self.subpix_half_window}"
            )

    @property
    def pattern(self) -> tuple[int, int]:
        return (self.cols, self.rows)

    @property
    def flags(self) -> int:

        flags = 0
        if self.fix_aspect_ratio:
            flags |= cv2.CALIB_FIX_ASPECT_RATIO
        if self.zero_tangential:
            flags |= cv2.CALIB_ZERO_TANGENT_DIST
        if self.fix_k3:
            flags |= cv2.CALIB_FIX_K3
        return flags


@dataclass(frozen=True, eq=False)
class Calibration:
    """A calibrated camera (identity pose), the overall RMS reprojection error in pixels and
    one row per image: name, found, reason ("" when used), error_px (RMS over its corners),
    rvec / tvec (board-in-camera, OpenCV's rotation vector; NaN when not used). ``std``
    holds OpenCV's standard deviations of fx, fy, cx, cy, k1, k2, p1, p2, k3 (0 for a fixed
    parameter): how well the views constrain each."""

    camera: Camera
    rms: float
    per_image: pd.DataFrame
    config: ChessboardConfig
    std: dict = field(default_factory=dict)

    @property
    def used(self) -> pd.DataFrame:
        return self.per_image[self.per_image["found"]]


def board_points(config: ChessboardConfig) -> np.ndarray:
    """(cols * rows, 3) the inner corners on the board's plane (z = 0), metres, in the order
    findChessboardCorners returns them (row by row)."""
    grid = np.mgrid[0 : config.cols, 0 : config.rows].T.reshape(-1, 2)
    points = np.zeros((len(grid), 3), np.float64)
    points[:, :2] = grid * config.square
    return points


def as_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 from (H, W) or (H, W, 3) RGB uint8."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"image: expected uint8, got {image.dtype}")
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    raise ValueError(f"image: expected (H, W) or (H, W, 3), got {image.shape}")


def find_corners(image: np.ndarray, config: ChessboardConfig) -> np.ndarray | None:
    """(cols * rows, 2) sub-pixel inner corners of the board in ``image`` (pixel centres at
    integers, as OpenCV), or None when the whole board is not found."""

    gray = as_gray(image)
    half = config.subpix_half_window
    if 2 * half + 5 > min(gray.shape):  # cornerSubPix needs its window inside the image
        raise ValueError(
            f"the sub-pixel window (subpix_half_window, --subpix-window) {half} is too large for a {gray.shape[1]}x{gray.shape[0]} "
            f"image (the window, 2 * {half} + 1 pixels, must fit inside it)"
        )  # fmt: skip
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, config.pattern, flags=flags)
    if not found:
        return None
    criteria = (
        cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT,
        config.subpix_iterations,
        config.subpix_eps,
    )
    corners = cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(np.float64)


def calibrate(
    corners: Sequence[np.ndarray | None],
    image_sizes: Sequence[tuple[int, int]],
    names: Sequence[str],
    config: ChessboardConfig | None = None,
) -> Calibration:
    """Calibrate from the corners of each image (None where the board was not found).

    ``image_sizes`` are (width, height) per image; all used images must share the first
    used image's size (others are listed with the reason). Raises ValueError when fewer
    than 3 images have a board (Zhang's method needs 3 views of a plane for 5 intrinsics).
    """

    config = config or ChessboardConfig()
    if not len(corners) == len(image_sizes) == len(names):
        raise ValueError(
            f"calibrate: {len(corners)} corner sets, {len(image_sizes)} sizes and "
            f"{len(names)} names; expected one of each per image"
        )
    expected = config.cols * config.rows
    reasons = []
    size = None
    for found, image_size in zip(corners, image_sizes, strict=True):
        if found is None:
            reasons.append(f"chessboard {config.cols}x{config.rows} not found")
        elif np.shape(found) != (expected, 2):
            reasons.append(f"expected {expected} corners, got {np.shape(found)}")
        elif size is not None and tuple(image_size) != size:
            reasons.append(
                f"image is {image_size[0]}x{image_size[1]}, the others {size[0]}x{size[1]}"
            )
        else:
            size = size or tuple(int(v) for v in image_size)
            reasons.append("")
    used = [i for i, reason in enumerate(reasons) if not reason]
    if len(used) < 3:
        raise ValueError(
            f"calibrate: the board was found in {len(used)} of {len(names)} images; "
            "at least 3 views of the board are needed"
        )
    object_points = board_points(config).astype(np.float32)
    image_points = [np.asarray(corners[i], np.float32).reshape(-1, 1, 2) for i in used]
    K0 = np.eye(3)  # only its aspect ratio is read, with CALIB_FIX_ASPECT_RATIO
    rms, K, dist, rvecs, tvecs, std_intrinsics, _, per_view = cv2.calibrateCameraExtended(
        [object_points] * len(used), image_points, size, K0, None, flags=config.flags
    )
    dist = np.asarray(dist, np.float64).ravel()[:5]
    camera = Camera(Intrinsics.from_K(K, *size), Distortion.from_coeffs(dist))
    table = pd.DataFrame(
        {
            "name": list(names),
            "found": [not r for r in reasons],
            "reason": reasons,
            "error_px": np.nan,
            **{f"rvec{k}": np.nan for k in range(3)},
            **{f"tvec{k}": np.nan for k in range(3)},
        }
    )
    for row, i in enumerate(used):
        table.loc[i, "error_px"] = float(np.ravel(per_view)[row])
        for k in range(3):
            table.loc[i, f"rvec{k}"] = float(np.ravel(rvecs[row])[k])
            table.loc[i, f"tvec{k}"] = float(np.ravel(tvecs[row])[k])
    keys = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    std = dict(zip(keys, (float(v) for v in np.ravel(std_intrinsics)[: len(keys)]), strict=True))
    return Calibration(camera, float(rms), table, config, std)
