"""RGB-D lifting (the worksite paper, section 3.2): a 2D detection and the frame's depth give a
cubic 3D anchor (Eq. 1-3), the anchor is carved into voxels against the depth image (space
carving), and a 3D box comes from the carved voxels.

Anchor: Z_A is the median of the detection's valid depth pixels (its mask's pixels when it
has a mask), H_A = max(Z_A w / fx, Z_A h / fy) (Eq. 1) and the centre is the box centre's ray
at depth Z_A (Eq. 2-3; through the lens model, so equal to Eq. 2-3 without distortion).

The anchor cube is upright: its axes are the camera's forward direction projected onto the
ground plane, the left of that, and up (the scene's +z). For a level camera, as on the
paper's robot, that is the camera-aligned cube of the paper; it also makes every box that
comes out of it upright in the world, the convention of the box tables.

Carving projects every voxel centre into the depth image (one vectorised call for all the
detections of a frame). A voxel in front of the measured surface by more than the surface
band is FREE (the paper's alpha 0, black); within the band it is OCCUPIED (alpha 1, the
pixel's colour); behind it is OCCLUDED (alpha 1, hidden); without a depth measurement or
outside the image it is UNKNOWN. No library carves a voxel grid against one depth image with
these states (Open3D's VoxelBlockGrid integrates TSDFs over many frames), so it is written
here in numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from workbench.camera import project, undistort_pixels
from workbench.labels.fitting import FitConfig, fit_upright
from workbench.lift.ground import GroundPlane, box_pixels, depth_points, fit_ground_plane
from workbench.lift.object_points import PointLiftConfig, object_points, upright_box
from workbench.lift.size_priors import SizePriors
from workbench.structs import Box3D, Camera

FREE, OCCUPIED, OCCLUDED, UNKNOWN = 0, 1, 2, 3
STATE_NAMES = ("free", "occupied", "occluded", "unknown")


@dataclass(frozen=True)
class RgbdLiftConfig:
    """Anchors and carving: the grid's voxels per side, the depth pixels an anchor needs,
    how near the image border (pixels) a detection is refused as truncated (a negative value
    keeps them), the surface band (in voxels) counted occupied, and how the carved box is fitted
    ("min_area": an upright box by rotating calipers; "aabb": axis-aligned with the anchor).
    The geometric lifting's object points and box (``points``), and its ground plane:
    "ransac" fits one per frame on every ``ground_stride``-th depth pixel within
    ``ground_threshold`` metres (``lift.ground``), "none" keeps the floor."""

    grid_size: int = 24
    min_depth_pixels: int = 20
    border_px: float = 2.0
    surface_band_voxels: float = 1.0
    min_occupied_voxels: int = 8
    box_fit: str = "min_area"
    robust_fraction: float = 0.02
    points: PointLiftConfig = field(default_factory=PointLiftConfig)
    ground: str = "ransac"
    ground_stride: int = 4
    ground_threshold: float = 0.02

    def __post_init__(self) -> None:
        if self.grid_size < 2:
            raise ValueError(f"RgbdLiftConfig.grid_size must be >= 2, got {self.grid_size}")
        if self.min_depth_pixels < 1:
            raise ValueError("RgbdLiftConfig.min_depth_pixels must be >= 1")
        if self.surface_band_voxels <= 0:
            raise ValueError("RgbdLiftConfig.surface_band_voxels must be positive")
        if self.ground not in ("ransac", "none"):
            raise ValueError(f"RgbdLiftConfig.ground must be 'ransac' or 'none', got {self.ground!r}")  # fmt: skip
        if int(self.ground_stride) < 1 or not self.ground_threshold > 0:
            raise ValueError("RgbdLiftConfig: ground_stride must be >= 1 and ground_threshold positive")  # fmt: skip
        if self.box_fit not in ("min_area", "aabb"):
            raise ValueError(
                f"RgbdLiftConfig.box_fit must be 'min_area' or 'aabb', got {self.box_fit!r}"
            )


@dataclass(frozen=True)
class Anchors:
    """N frustum anchors of one frame.

    center_cam (N, 3) camera frame, side (N,) H_A, depth (N,) Z_A, n_pixels (N,) valid depth
    pixels used, reason (N,) "" for a valid anchor, else why there is none (NaN geometry).
    """

    center_cam: np.ndarray
    side: np.ndarray
    depth: np.ndarray
    n_pixels: np.ndarray
    reason: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.reason == ""

    def __len__(self) -> int:
        return len(self.side)


def frustum_anchors(
    boxes_2d: np.ndarray,
    depth: np.ndarray,
    camera: Camera,
    masks: list[np.ndarray | None] | None = None,
    min_depth_pixels: int = 20,
    border_px: float = -1.0,
) -> Anchors:
    """Eq. 1-3 for N detections of one frame.

    Args:
        boxes_2d: (N, 4) x1, y1, x2, y2 pixels.
        depth: (H, W) metres, 0 where there is no measurement.
        camera: the frame's camera (intrinsics and distortion are used).
        masks: per detection an (H, W) bool mask or None; with a mask, only its pixels
            inside the box give the depth.
        min_depth_pixels: fewer valid depth pixels leave the anchor invalid, with a reason.
        border_px: a box within this many pixels of the image border is refused as
            truncated (the object continues outside the image, so its depth pixels and box
            describe only a part of it); negative keeps every box.
    Returns:
        Anchors with (N,) fields.
    """
    boxes = np.asarray(boxes_2d, dtype=np.float64).reshape(-1, 4)
    depth = np.asarray(depth)
    K = camera.intrinsics
    if depth.shape != (K.height, K.width):
        raise ValueError(
            f"frustum_anchors: depth is {depth.shape}, the camera is {K.height}x{K.width}"
        )
    if masks is not None and len(masks) != len(boxes):
        raise ValueError(f"frustum_anchors: {len(masks)} masks for {len(boxes)} boxes")
    if not np.all(np.isfinite(boxes)):
        raise ValueError("frustum_anchors: boxes are not finite")
    n = len(boxes)
    z = np.full(n, np.nan)
    n_pixels = np.zeros(n, dtype=np.int64)
    reason = np.full(n, "", dtype=object)
    lo, hi_u, hi_v = -0.5 + border_px, K.width - 0.5 - border_px, K.height - 0.5 - border_px
    truncated = (
        (boxes[:, 0] <= lo) | (boxes[:, 1] <= lo) | (boxes[:, 2] >= hi_u) | (boxes[:, 3] >= hi_v)
    )
    if border_px < 0:
        truncated[:] = False
    for i, box in enumerate(boxes):
        if truncated[i]:
            reason[i] = "truncated (touches the image border)"
            continue
        rows, cols = box_pixels(box, K.width, K.height)
        values = depth[rows, cols]
        valid = values > 0
        if masks is not None and masks[i] is not None:
            mask = np.asarray(masks[i], dtype=bool)
            if mask.shape != depth.shape:
                raise ValueError(f"frustum_anchors: mask {i} is {mask.shape}, depth {depth.shape}")
            valid &= mask[rows, cols]
        n_pixels[i] = int(valid.sum())
        if n_pixels[i] < min_depth_pixels:
            reason[i] = f"too few depth pixels ({n_pixels[i]} < {min_depth_pixels})"
            continue
        z[i] = float(np.median(values[valid]))
    w, h = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    side = np.maximum(z * w / K.fx, z * h / K.fy)  # Eq. 1
    centre_uv = np.stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2], 1)
    xy = undistort_pixels(camera, centre_uv) if n else np.zeros((0, 2))
    center = np.column_stack([xy * z[:, None], z])  # Eq. 2-3 (through the lens model)
    return Anchors(center, side, z, n_pixels, reason)


def upright_heading(T_world_from_cam: np.ndarray) -> float:
    """Yaw (about world +z) of the camera's forward axis projected onto the ground plane."""
    forward = np.asarray(T_world_from_cam, dtype=np.float64)[:3, 2]
    if math.hypot(forward[0], forward[1]) < 1e-6:
        raise ValueError("upright_heading: the camera looks straight up or down")
    return math.atan2(forward[1], forward[0])


def anchor_boxes_world(
    anchors: Anchors, T_world_from_cam: np.ndarray, scale: float = 1.0
) -> list[Box3D | None]:
    """Each valid anchor as an upright world cube (side ``scale`` H_A, yaw = the camera's
    heading); None for invalid anchors."""
    if not scale > 0:
        raise ValueError(f"anchor_boxes_world: scale must be positive, got {scale}")
    T = np.asarray(T_world_from_cam, dtype=np.float64)
    yaw = upright_heading(T)
    centres = anchors.center_cam @ T[:3, :3].T + T[:3, 3]
    return [
        Box3D.from_upright(centres[i], np.full(3, scale * anchors.side[i]), yaw) if ok else None
        for i, ok in enumerate(anchors.valid)
    ]


def voxel_centres(boxes: list[Box3D], grid_size: int) -> np.ndarray:
    """(N, G, G, G, 3) world centres of each box's G^3 voxels, indexed [i, x, y, z] along the
    box axes (x forward, y left, z up for anchor cubes)."""
    g = (np.arange(grid_size) + 0.5) / grid_size - 0.5  # box-local fractions of the side
    local = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1)  # (G, G, G, 3)
    out = np.empty((len(boxes), grid_size, grid_size, grid_size, 3))
    for i, b in enumerate(boxes):
        out[i] = (local * b.size) @ b.R.T + b.center
    return out


@dataclass(frozen=True)
class Carving:
    """Carved grids of N anchors: state (N, G, G, G) uint8 (FREE / OCCUPIED / OCCLUDED /
    UNKNOWN), rgb (N, G, G, G, 3) uint8 (the pixel's colour where not FREE or UNKNOWN, black
    elsewhere), inside_box (N, G, G, G) bool (the voxel projects inside the detection's 2D box
    and mask) and the voxel size (N,) metres."""

    state: np.ndarray
    rgb: np.ndarray
    inside_box: np.ndarray
    voxel_size: np.ndarray


def carve(
    boxes: list[Box3D],
    depth: np.ndarray,
    camera: Camera,
    color: np.ndarray | None = None,
    boxes_2d: np.ndarray | None = None,
    masks: list[np.ndarray | None] | None = None,
    grid_size: int = 24,
    surface_band_voxels: float = 1.0,
) -> Carving:
    """Space carving of N anchor cubes against one depth image, all voxels in one projection.

    Args:
        boxes: N anchor cubes (world frame).
        depth: (H, W) metres, 0 = no measurement.
        camera: the frame's camera with T_world_from_cam.
        color: (H, W, 3) uint8 or None (rgb stays black).
        boxes_2d: (N, 4) detections, for ``inside_box`` (all True without them).
        masks: per detection an (H, W) bool mask or None, for ``inside_box``.
        grid_size: G voxels per side; surface_band_voxels: |z - depth| within this many
            voxels is OCCUPIED.
    Returns:
        Carving with (N, G, G, G) grids.
    """
    G = int(grid_size)
    n = len(boxes)
    K = camera.intrinsics
    depth = np.asarray(depth)
    if depth.shape != (K.height, K.width):
        raise ValueError(f"carve: depth is {depth.shape}, the camera is {K.height}x{K.width}")
    if color is not None and np.asarray(color).shape[:2] != depth.shape:
        raise ValueError(f"carve: colour is {np.asarray(color).shape}, depth {depth.shape}")
    state = np.full((n, G, G, G), UNKNOWN, dtype=np.uint8)
    rgb = np.zeros((n, G, G, G, 3), dtype=np.uint8)
    inside = np.zeros((n, G, G, G), dtype=bool)
    voxel = np.array([b.size[0] / G for b in boxes])
    if n == 0:
        return Carving(state, rgb, inside, voxel)
    centres = voxel_centres(boxes, G).reshape(-1, 3)
    uv, in_front = project(camera, centres)
    T = camera.T_world_from_cam
    z = (centres - T[:3, 3]) @ T[:3, :3][:, 2]  # depth along the optical axis
    u = np.rint(np.nan_to_num(uv[:, 0], nan=-1.0)).astype(np.int64)
    v = np.rint(np.nan_to_num(uv[:, 1], nan=-1.0)).astype(np.int64)
    on_image = in_front & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
    idx = np.flatnonzero(on_image)
    measured = np.zeros(len(centres))
    measured[idx] = depth[v[idx], u[idx]]
    band = np.repeat(voxel * surface_band_voxels, G**3)
    has = measured > 0
    flat = state.reshape(-1)
    flat[has & (z < measured - band)] = FREE
    flat[has & (np.abs(z - measured) <= band)] = OCCUPIED
    flat[has & (z > measured + band)] = OCCLUDED
    if color is not None:
        seen = has & (flat != FREE)
        colours = np.asarray(color)[v[seen], u[seen]]
        rgb.reshape(-1, 3)[seen] = colours[:, :3]
    owner = np.repeat(np.arange(n), G**3)
    flat_inside = inside.reshape(-1)
    if boxes_2d is None:
        flat_inside[on_image] = True
    else:
        b2 = np.asarray(boxes_2d, dtype=np.float64).reshape(-1, 4)[owner]
        flat_inside[:] = (
            on_image & (u >= b2[:, 0]) & (u <= b2[:, 2]) & (v >= b2[:, 1]) & (v <= b2[:, 3])
        )
    if masks is not None:
        for i, mask in enumerate(masks):
            if mask is None:
                continue
            sel = np.flatnonzero((owner == i) & flat_inside)
            flat_inside[sel] = np.asarray(mask, dtype=bool)[v[sel], u[sel]]
    return Carving(state, rgb, inside, voxel)


def carved_boxes(
    anchor_boxes: list[Box3D],
    carving: Carving,
    box_fit: str = "min_area",
    min_occupied_voxels: int = 8,
    robust_fraction: float = 0.02,
    complete_hidden_side: bool = True,
) -> tuple[list[Box3D | None], np.ndarray]:
    """The 3D box of each anchor from its OCCUPIED voxels that project inside the detection.

    "min_area" fits an upright box to the voxel centres by rotating calipers (labels.fitting,
    with its robust trimming of ``robust_fraction``); "aabb" takes their trimmed extent
    along the anchor's axes. Both grow the extent by one voxel (the centres are half a
    voxel inside the surface on each side).

    A depth image sees only the near side of an object, so the occupied voxels are a shell.
    With ``complete_hidden_side`` the shell is completed under the assumption that the
    footprint is about as deep as it is wide (true of cones, buckets, bins, canisters and
    people): when the shell's extent along the viewing direction is less than its extent
    across it, a copy of the shell shifted back by the difference is added. A square seen
    corner-on then gets its fourth corner, a cylinder its far half.
    Returns the boxes (None where too few voxels) and (N,) reasons ("" when fitted).
    """
    G = carving.state.shape[1] if carving.state.ndim == 4 else 0
    out: list[Box3D | None] = []
    reasons = np.full(len(anchor_boxes), "", dtype=object)
    centres = voxel_centres(anchor_boxes, G) if len(anchor_boxes) else None
    for i, anchor in enumerate(anchor_boxes):
        keep = (carving.state[i] == OCCUPIED) & carving.inside_box[i]
        count = int(keep.sum())
        if count < min_occupied_voxels:
            out.append(None)
            reasons[i] = f"too few occupied voxels ({count} < {min_occupied_voxels})"
            continue
        points = centres[i][keep]
        pad = carving.voxel_size[i]
        if complete_hidden_side:
            points = _with_hidden_side(points, anchor)
        if box_fit == "min_area":
            fit = fit_upright(points, FitConfig(method="min_area", robust_fraction=robust_fraction))
            box = fit.box
            out.append(Box3D(box.center, box.size + pad, box.R))
            continue
        local = (points - anchor.center) @ anchor.R
        lo = np.quantile(local, robust_fraction, axis=0)
        hi = np.quantile(local, 1 - robust_fraction, axis=0)
        centre = anchor.center + anchor.R @ ((lo + hi) / 2)
        out.append(Box3D(centre, hi - lo + pad, anchor.R))
    return out, reasons


def _with_hidden_side(points: np.ndarray, anchor: Box3D) -> np.ndarray:
    """The shell plus its copy shifted away from the camera by (lateral - depth) extent."""
    local = (points - anchor.center) @ anchor.R  # x forward, y left, z up
    depth_extent = np.ptp(local[:, 0])
    lateral_extent = np.ptp(local[:, 1])
    if lateral_extent <= depth_extent:
        return points
    shift = (lateral_extent - depth_extent) * anchor.R[:, 0]
    return np.vstack([points, points + shift])


# --------------------------------------------------------------------------- Eq. 4-5


@dataclass(frozen=True)
class FrameLift:
    """One frame's lifting: the table rows (LIFTED_COLUMNS), the anchor cubes (None where
    refused), the carving of the valid ones (for recordings and the notebook; None for the
    geometric lifting), and for the geometric lifting the frame's ground plane and each
    detection's object points ((M, 3) world; None where refused) with the floor's height
    noise around it (``lift.object_points``), which a track's box is fitted to."""

    table: pd.DataFrame
    anchor_boxes: list[Box3D | None]
    carving: Carving | None
    ground: GroundPlane | None = None
    points: list[np.ndarray | None] | None = None
    z_noise: np.ndarray | None = None


def frame_ground(camera: Camera, depth: np.ndarray, config: RgbdLiftConfig) -> GroundPlane | None:
    """The frame's ground plane by ``config.ground`` (None for "none" or when RANSAC finds
    no horizontal plane)."""
    if config.ground == "none":
        return None
    points, _ = depth_points(camera, depth, int(config.ground_stride))
    return fit_ground_plane(points, config.ground_threshold)


def geometric_lift(camera, depth, b2, labels, candidates, config: RgbdLiftConfig, priors, boxes, reason):  # fmt: skip
    """The geometric lifting of the detections ``candidates`` (indices into ``b2`` (N, 4)
    and ``labels``): each one's object points and upright box (hidden side from its class's
    ``priors`` when given), written into ``boxes`` (None where refused) and ``reason``.
    Returns the frame's ground plane, the points and the floor's height noise per detection."""
    ground = frame_ground(camera, depth, config) if len(candidates) else None
    points, z_noise = [None] * len(boxes), np.full(len(boxes), np.nan)
    eye = camera.T_world_from_cam[:3, 3][None]
    for i in candidates:
        found, noise, why = object_points(camera, depth, b2[i], ground, config.points)
        reason[i] = why
        if why:
            boxes[i] = None
            continue
        prior = priors.get(labels[i]) if priors is not None else None
        boxes[i] = upright_box(found, eye, ground, prior, config.points, noise)
        points[i], z_noise[i] = found, noise
    return ground, points, z_noise


def cube_around(box: Box3D, margin: float) -> Box3D:
    """The upright cube on ``box``'s centre and yaw, ``margin`` times its largest side: the
    learned refinement's anchor when it refines the geometric lifting."""
    return Box3D.from_upright(box.center, [margin * float(np.max(box.size))] * 3, box.yaw)


def lift_detections(
    camera: Camera,
    detections: pd.DataFrame,
    depth: np.ndarray,
    color: np.ndarray | None,
    config: RgbdLiftConfig,
    lifting: str = "geometric",
    refiner=None,
    priors: SizePriors | None = None,
) -> FrameLift:
    """One frame's detections (rows of a detection table) lifted to world boxes: the
    frustum anchors (Eq. 1-3), then for ``lifting`` "anchor" the raw cubes, "carved" the
    carved voxels' box (the paper's geometric baseline), "geometric" the object points' box
    (``lift.object_points``: floor removed, own cluster, yaw, hidden side from the class's
    ``priors`` when given), "learned" ``refiner(carving, anchor_boxes, labels) ->
    list[Box3D]`` on the frustum cubes, or, for a refiner whose ``anchors`` are
    "geometric", on cubes around the geometric boxes (``cube_around``; its own priors),
    whose ``refine`` also gives ``score_3d`` when it ``gives_quality``.
    ``depth``: (H, W) metres; ``color``: (H, W, 3) uint8 (the refiner's input) or None."""
    c = config
    b2 = detections[["x1", "y1", "x2", "y2"]].to_numpy(float)
    anchors = frustum_anchors(b2, depth, camera, None, c.min_depth_pixels, c.border_px)
    T = camera.T_world_from_cam
    cubes = anchor_boxes_world(anchors, T)
    ok = np.flatnonzero(anchors.valid)
    valid_cubes = [cubes[i] for i in ok]
    reason = anchors.reason.copy()
    boxes: list[Box3D | None] = list(cubes)
    carving, ground, points, z_noise = None, None, None, None
    labels = detections["class"].to_numpy()
    quality = None  # the refiner's box-quality scores, where it gives them
    on_geometry = lifting == "learned" and getattr(refiner, "anchors", "frustum") == "geometric"
    if lifting == "geometric" or on_geometry:
        if on_geometry:  # the boxes it was trained to refine: its own priors' geometric ones
            priors = refiner.priors
        ground, points, z_noise = geometric_lift(camera, depth, b2, labels, ok, c, priors, boxes, reason)  # fmt: skip
    if on_geometry:
        found = [i for i in ok if boxes[i] is not None]
        if found:
            around = [cube_around(boxes[i], refiner.anchor_margin) for i in found]
            carving = carve(around, depth, camera, color, b2[found], None, refiner.grid_size, c.surface_band_voxels)  # fmt: skip
            starts = [boxes[i] for i in found]
            scored = getattr(refiner, "gives_quality", False)
            refined, scores = refiner.refine(carving, around, labels[found], starts) if scored else (refiner(carving, around, labels[found], starts), None)  # fmt: skip
            quality = np.full(len(detections), np.nan) if scored else None
            for k, (i, cube, box) in enumerate(zip(found, around, refined, strict=True)):
                cubes[i], boxes[i] = cube, box
                if not min(box.size) > 0:  # a correction that shrank an axis to nothing
                    boxes[i], reason[i] = None, "the refined box has no volume"
                elif scores is not None:
                    quality[i] = scores[k]
        ground, points, z_noise = None, None, None
    elif len(ok) and lifting in ("carved", "learned"):
        # The learned refinement reads grids of the size it was trained on.
        grid = getattr(refiner, "grid_size", c.grid_size) if lifting == "learned" else c.grid_size  # fmt: skip
        carving = carve(valid_cubes, depth, camera, color, b2[ok], None, grid, c.surface_band_voxels)  # fmt: skip
        if lifting == "carved":
            fitted, why = carved_boxes(
                valid_cubes, carving, c.box_fit, c.min_occupied_voxels, c.robust_fraction
            )
        else:
            if refiner is None:
                raise ValueError("lifting 'learned' needs a trained refiner (--refine DIR)")
            fitted = refiner(carving, valid_cubes, detections["class"].to_numpy()[ok])
            why = np.full(len(ok), "", dtype=object)
        for k, i in enumerate(ok):
            boxes[i] = fitted[k]
            reason[i] = why[k]
    centre_world = anchors.center_cam @ T[:3, :3].T + T[:3, 3]
    rows = detections[["det_id", "frame_id", "class", "score", "x1", "y1", "x2", "y2"]].copy()
    rows["anchor_x"], rows["anchor_y"], rows["anchor_z"] = centre_world.T
    rows["anchor_side"] = anchors.side
    rows["n_depth_pixels"] = anchors.n_pixels
    values = np.full((len(rows), 7), np.nan)
    for i, b in enumerate(boxes):
        if b is not None:
            values[i] = [*b.center, *b.size, b.yaw]
    for k, name in enumerate(("cx", "cy", "cz", "sx", "sy", "sz", "yaw")):
        rows[name] = values[:, k]
    # What a box's quality score reads besides the box: its range, and a 2D box at the border.
    rows["range_m"] = np.linalg.norm(values[:, :3] - T[:3, 3], axis=1)
    w, h, edge = camera.intrinsics.width - 0.5 - c.border_px, camera.intrinsics.height - 0.5 - c.border_px, c.border_px - 0.5  # fmt: skip
    rows["at_border"] = (b2[:, 0] <= edge) | (b2[:, 1] <= edge) | (b2[:, 2] >= w) | (b2[:, 3] >= h)
    rows["reason"] = reason.astype(str)
    if on_geometry and getattr(refiner, "gives_quality", False):  # every frame's table has it
        rows["score_3d"] = quality if quality is not None else np.nan
    return FrameLift(rows.reset_index(drop=True), cubes, carving, ground, points, z_noise)
