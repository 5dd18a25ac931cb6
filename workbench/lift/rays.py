"""Rays of 2D detections: the pixels each method casts and their world rays.

Grid rays go through pixel centres inside the box (``lattice_pixels``), so their undistorted
directions come from the camera model's table (``camera.pixel_centre_rays``, exact to
float32); the sub-pixel corners of ``core`` are undistorted one by one with the exact
inverse. All detections of a scene become one (M, 6) float32 ray array, detection after
detection, written by the numba kernels of ``lift.kernels``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from workbench.camera import pixel_centre_rays_complete, pixel_centre_xy, undistort_pixels
from workbench.detection_table import DetectionArrays, check_detections
from workbench.lift import kernels
from workbench.lift.config import LiftConfig
from workbench.structs import Camera


def _corner_pixels(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``core``: the 4 corners of each (N, 4) box -> (4N, 2) sub-pixel points, (N,) counts."""
    corners = np.stack(
        [boxes[:, [0, 1]], boxes[:, [2, 1]], boxes[:, [2, 3]], boxes[:, [0, 3]]], axis=1
    )
    return corners.reshape(-1, 2), np.full(len(boxes), 4, np.int64)


def lattice_layout(
    boxes: np.ndarray, step: float, max_rays: int, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The grid of each box (see ``lattice_pixels``): (N, 2) first pixel (u, v), (N, 2)
    columns and rows, (N,) spacing in pixels, (N,) ray counts (0 outside the image)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    limits = np.array([width - 1, height - 1], np.float64)
    lo = np.maximum(np.ceil(boxes[:, :2]), 0)
    hi = np.minimum(np.floor(boxes[:, 2:]), limits)
    centre = np.clip(np.round((boxes[:, :2] + boxes[:, 2:]) / 2), 0, limits)
    thin = lo > hi
    lo = np.where(thin, centre, lo)
    hi = np.where(thin, centre, hi)
    inside = np.all((boxes[:, 2:] >= -0.5) & (boxes[:, :2] <= limits + 0.5), axis=1) & np.all(
        np.isfinite(boxes), axis=1
    )
    lo = np.where(inside[:, None], lo, 0).astype(np.int64)
    hi = np.where(inside[:, None], hi, 0).astype(np.int64)
    span = hi - lo
    cells = (span[:, 0] + 1) * (span[:, 1] + 1)
    spacing = np.maximum(
        max(1, int(round(step))), np.ceil(np.sqrt(cells / max(max_rays, 1))).astype(np.int64)
    )
    while True:
        n_xy = span // spacing[:, None] + 1
        over = n_xy[:, 0] * n_xy[:, 1] > max_rays
        if not over.any():
            break
        spacing[over] += 1
    first = lo + (span - (n_xy - 1) * spacing[:, None]) // 2
    counts = np.where(inside, n_xy[:, 0] * n_xy[:, 1], 0)
    return first, n_xy, spacing, counts


def lattice_pixels(
    boxes: np.ndarray, step: float, max_rays: int, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Grid rays of many detections at once, on the image's pixel centres.

    Args:
        boxes: (N, 4) x1, y1, x2, y2 in pixels ((0, 0) the centre of the top-left pixel).
        step: grid spacing in pixels, rounded to a whole number >= 1; raised per box so that
            the grid has at most ``max_rays`` points.
    Returns:
        (M,) int32 (int64 for images over 2**31 pixels) indices v * width + u, detection after detection, and (N,) counts.
        The grid covers the pixel centres inside the box and the image, centred in the box;
        a box narrower than a pixel gets the pixel nearest its centre; a box outside the
        image gets no rays (count 0).
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    n = len(boxes)
    first, n_xy, spacing, counts = lattice_layout(boxes, step, max_rays, width, height)
    inside = counts > 0
    # Row by row: each detection has n_y rows of n_x pixels, spaced by `spacing`.
    rows_per_det = np.where(inside, n_xy[:, 1], 0)
    row_det = np.repeat(np.arange(n), rows_per_det)
    row_k = np.arange(len(row_det)) - np.repeat(
        np.cumsum(rows_per_det) - rows_per_det, rows_per_det
    )
    row_start = (first[row_det, 1] + row_k * spacing[row_det]) * width + first[row_det, 0]
    row_len = n_xy[row_det, 0]
    # Pixel j of the flat list, in row r: row_start[r] + (j - first index of r) * spacing.
    # int32 halves the memory traffic of these per-ray passes.
    row_spacing = spacing[row_det]
    total = int(counts.sum())
    small = width * height + total * int(row_spacing.max(initial=1)) < 2**31
    index_type = np.int32 if small else np.int64
    base = (row_start - (np.cumsum(row_len) - row_len) * row_spacing).astype(index_type)
    flat = np.arange(total, dtype=index_type)
    if len(row_spacing) and (row_spacing == row_spacing[0]).all():
        flat *= index_type(row_spacing[0])
    else:
        flat *= np.repeat(row_spacing.astype(index_type), row_len)
    pixels = np.repeat(base, row_len)
    pixels += flat
    return pixels, counts


def detection_pixels(det: dict, config: LiftConfig, width: int, height: int) -> np.ndarray:
    """(K, 2) pixels (u, v) the stage casts for one detection."""
    box = np.array([[det["x1"], det["y1"], det["x2"], det["y2"]]], dtype=np.float64)
    if config.spec.rays == "corners":
        return _corner_pixels(box)[0]
    index, _ = lattice_pixels(
        box, config.dense_step_px, config.max_rays_per_detection, width, height
    )
    return np.stack([index % width, index // width], axis=1).astype(np.float64)


@dataclass
class DetectionRays:
    """The rays of a batch of detections, detection after detection (``order`` gives the
    detection row of each block; ``counts`` its number of rays)."""

    rays: np.ndarray  # (M, 6) float32 world origin, direction (camera z = 1)
    order: np.ndarray  # (N,) detection rows in ray order (grouped by frame)
    counts: np.ndarray  # (N,) rays per detection, in ``order``
    n_unprojectable: np.ndarray  # (N,) pixels without a pre-image under the lens, in ``order``


@dataclass(frozen=True)
class FrameTable:
    """What ray generation needs of a scene's valid frames, gathered once per frame tuple."""

    frames: tuple  # the valid frames
    sorted_ids: np.ndarray  # their frame ids, sorted
    sorted_index: np.ndarray  # index into frames of each sorted id
    models: dict  # (intrinsics, distortion) -> frame indices
    model_of_frame: np.ndarray  # (F,) index into models
    lift: np.ndarray  # (F, 3, 6) float32: [x, y, 1] @ lift[k] = [origin, world direction]

    def positions_of(self, frame_ids: np.ndarray) -> np.ndarray:
        """Index into ``frames`` of each frame id; -1 for unknown or invalid frames."""
        frame_ids = np.asarray(frame_ids).astype(np.int64, copy=False)
        if len(self.sorted_ids) == 0:
            return np.full(len(frame_ids), -1, np.int64)
        at = np.minimum(np.searchsorted(self.sorted_ids, frame_ids), len(self.sorted_ids) - 1)
        return np.where(self.sorted_ids[at] == frame_ids, self.sorted_index[at], -1)


def frame_table(frames) -> FrameTable:
    """Gather what ray generation needs of the valid ``frames`` (a scene's frame tuple);
    ``MeshIndex.frame_table`` keeps it for reuse."""
    frames = tuple(frames)
    valid = tuple(f for f in frames if f.valid)
    models: dict = {}
    key, group = None, None
    for k, f in enumerate(valid):
        # Frames of a scene usually share one model: compare with the last before hashing.
        same = key is not None and (
            (f.camera.intrinsics is key[0] or f.camera.intrinsics == key[0])
            and (f.camera.distortion is key[1] or f.camera.distortion == key[1])
        )
        if not same:
            key = (f.camera.intrinsics, f.camera.distortion)
            group = models.setdefault(key, [])
        group.append(k)
    model_of_frame = np.empty(len(valid), np.int64)
    for m, ks in enumerate(models.values()):
        model_of_frame[ks] = m
    # The camera-frame directions have z = 1, so row 2 of each matrix carries the origin.
    lift = np.zeros((len(valid), 3, 6), np.float32)
    if valid:
        poses = np.stack([f.camera.T_world_from_cam for f in valid])
        lift[:, :, 3:] = poses[:, :3, :3].transpose(0, 2, 1)
        lift[:, 2, :3] = poses[:, :3, 3]
    ids = np.array([f.frame_id for f in valid], np.int64)
    order = np.argsort(ids, kind="stable")
    return FrameTable(valid, ids[order], order, models, model_of_frame, lift)


def detection_rays(
    detections,
    frames,
    config: LiftConfig,
    scratch: np.ndarray | None = None,
    table: FrameTable | None = None,
) -> DetectionRays:
    """World rays of every detection (``frames``: the scene's frames). Grid pixels are looked
    up in the camera model's table of pixel-centre rays (undistorted once per model,
    ``camera.pixel_centre_rays``); corners (``core``) are undistorted exactly. Detections of
    one frame share one transform; detections of unknown or invalid frames get no rays.
    ``scratch``: a flat float32 buffer to write the rays into when it is large enough
    (fresh pages cost about 1 ms per 6 MB here); the rays then live in it.
    ``detections``: a detections table, or the arrays ``check_detections`` returned for it.
    ``table``: ``frame_table(frames)`` when the caller keeps one."""
    arrays = detections if isinstance(detections, DetectionArrays) else check_detections(detections)
    table = table if table is not None else frame_table(frames)
    models = table.models
    boxes = arrays.boxes
    frame_of = table.positions_of(arrays.frame_id)
    order = np.argsort(frame_of, kind="stable")
    order = order[frame_of[order] >= 0]
    frame_of = frame_of[order]
    boxes = boxes[order]
    n = len(order)
    model_of_det = table.model_of_frame[frame_of] if n else frame_of
    gaps = False  # any pixel without a pre-image under its lens?
    if config.spec.rays == "corners":
        counts = np.full(n, 4, np.int64)
        starts = np.cumsum(counts) - counts
        directions = np.empty((4 * n, 3), np.float32)
        for m, (intrinsics, distortion) in enumerate(models):
            rows = np.flatnonzero(model_of_det == m)
            uv, _ = _corner_pixels(boxes[rows])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                xy = undistort_pixels(Camera(intrinsics, distortion), uv)
            at = (starts[rows][:, None] + np.arange(4)).ravel()
            directions[at, :2], directions[at, 2] = xy, 1.0
        rays = np.empty((len(directions), 6), np.float32)
        kernels.run(kernels.direction_rays, directions, starts, counts, frame_of, table.lift, rays)
        gaps = True
    else:
        first = np.zeros((n, 2), np.int64)
        n_xy = np.zeros((n, 2), np.int64)
        spacing = np.ones(n, np.int64)
        counts = np.zeros(n, np.int64)
        groups = []
        for m, (intrinsics, distortion) in enumerate(models):
            rows = np.flatnonzero(model_of_det == m)
            first[rows], n_xy[rows], spacing[rows], counts[rows] = lattice_layout(
                boxes[rows],
                config.dense_step_px,
                config.max_rays_per_detection,
                intrinsics.width,
                intrinsics.height,
            )
            groups.append((rows, intrinsics, distortion))
            gaps |= not pixel_centre_rays_complete(intrinsics, distortion)
        starts = np.cumsum(counts) - counts
        n_rays = int(counts.sum())
        if scratch is not None and scratch.size >= 6 * n_rays:
            rays = scratch[: 6 * n_rays].reshape(n_rays, 6)
        else:
            rays = np.empty((n_rays, 6), np.float32)
        for rows, intrinsics, distortion in groups:
            kernels.run(
                kernels.grid_rays, first[rows], n_xy[rows], spacing[rows], counts[rows], starts[rows],
                frame_of[rows], table.lift, pixel_centre_xy(intrinsics, distortion),
                intrinsics.width, rays,
            )  # fmt: skip
    n_unprojectable = np.zeros(len(order), np.int64)
    unprojectable = ~np.isfinite(rays[:, 3]) if gaps else None
    if gaps and unprojectable.any():
        owner = np.repeat(np.arange(len(order)), counts)
        n_unprojectable = np.bincount(owner[unprojectable], minlength=len(order))
        rays = rays[~unprojectable]
        counts = counts - n_unprojectable
    return DetectionRays(rays, order, counts, n_unprojectable)
