"""Monocular 3D boxes: translation from a 2D box, dimensions and yaw (the ship thesis,
Section 3.4.3, Eq. 3.19-3.25; Deep3DBox, Mousavian et al. 2017).

The box is in a camera frame with KITTI's convention: x right, y down, z forward, the box's
reference point at its bottom centre, dimensions (h, w, l), yaw ``rotation_y`` about the
camera's y axis. Its corners are numbered as ``Box3D``'s, with box axes (length, height,
width): corners 0, 1, 4, 5 are the top (box-local y < 0), 2, 3, 6, 7 the bottom.

The correspondence constraint: each side of the 2D box (x_min, y_min, x_max, y_max) is the
projection of one corner. For a side with value s on image row i (0 for x, 1 for y) and
a corner X (rotated, relative to the bottom centre), P [R X + T; 1] projects to s, so

    (P[i, :3] - s P[2, :3]) . T = s (P[2, :3] . X + P[2, 3]) - (P[i, :3] . X + P[i, 3])

(Eq. 3.23-3.24). The left side A does not depend on the corner, only the right side b
does, so one pseudo-inverse per object, A^+ (3, 4), solves all of its configurations at
once: T (C, 3) = b (C, 4) A^+^T (Eq. 3.25). The configuration sets:

- 4096 (general): every side any of the 8 corners;
- 1024 (upright): y_min a top corner, y_max a bottom corner, x any corner;
- 256 (upright, no roll or pitch): the x sides one corner of each vertical edge (top and
  bottom corners of an edge project to the same column when the box is upright in a level
  camera), y_min a top corner, y_max a bottom corner.

Choosing among the candidates (the thesis leaves this open): ``fit`` keeps the candidate
whose reprojected box (the 8 corners' enclosing box, clipped to the image) best fits the
2D box (the smallest sum of squared side differences over the sides used); ``lidar``
keeps the candidate nearest a lidar reference (a measured position, or the points of a
lidar cluster: the smallest mean distance of the points to the candidate box). Candidates
with a corner behind ``min_depth`` are never chosen.

Truncation: a side within ``border_px`` of the image border is not the projection of a
corner, so it is dropped from the least squares; three sides still determine T. Boxes
with fewer than three sides left, or with both x sides cut, are refused with the reason.

Written here because no well-kept library solves the constraint (the Deep3DBox
implementations loop over configurations in Python per object); cv2.solvePnP needs
point correspondences, which a 2D box does not give.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from workbench.transforms import wrap_angle

CONFIGURATION_SETS = (4096, 1024, 256)
SIDES = ("x_min", "y_min", "x_max", "y_max")
SIDE_ROW = np.array([0, 1, 0, 1])  # image row of each side: u for x, v for y
TOP_CORNERS = (0, 1, 4, 5)
BOTTOM_CORNERS = (2, 3, 6, 7)
CRITERIA = ("fit", "lidar")
_LOCAL_SIGNS = np.array(
    [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
     [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=np.float64,
)  # fmt: skip


@dataclass(frozen=True)
class MonocularConfig:
    """configurations: 4096 | 1024 | 256; criterion: "fit" | "lidar"; border_px: a side this
    close to the image border is truncated; min_depth (m): the nearest a corner may be."""

    configurations: int = 256
    criterion: str = "fit"
    border_px: float = 2.0
    min_depth: float = 0.5

    def __post_init__(self):
        if self.configurations not in CONFIGURATION_SETS:
            raise ValueError(
                f"configurations must be one of {CONFIGURATION_SETS}, got {self.configurations}"
            )
        if self.criterion not in CRITERIA:
            raise ValueError(f"criterion must be one of {CRITERIA}, got {self.criterion!r}")


def configuration_table(configurations: int = 256) -> np.ndarray:
    """(C, 4) corner indices for the sides (x_min, y_min, x_max, y_max), C = configurations."""
    all_corners = range(8)
    if configurations == 4096:
        choices = (all_corners, all_corners, all_corners, all_corners)
    elif configurations == 1024:
        choices = (all_corners, TOP_CORNERS, all_corners, BOTTOM_CORNERS)
    elif configurations == 256:
        choices = (BOTTOM_CORNERS, TOP_CORNERS, BOTTOM_CORNERS, BOTTOM_CORNERS)
    else:
        raise ValueError(
            f"configurations must be one of {CONFIGURATION_SETS}, got {configurations}"
        )
    return np.array(list(itertools.product(*choices)), dtype=np.int64)


def rotation_y_matrices(rotation_y: np.ndarray) -> np.ndarray:
    """(N,) yaw about the camera's y axis -> (N, 3, 3) R = Ry (KITTI's convention)."""
    c, s = np.cos(rotation_y), np.sin(rotation_y)
    R = np.zeros((len(c), 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
    return R


def box_corners(hwl: np.ndarray, rotation_y: np.ndarray) -> np.ndarray:
    """(N, 3) dimensions h, w, l and (N,) yaw -> (N, 8, 3) corners relative to the bottom
    centre, in camera axes, in Box3D's corner order (box axes length, height, width)."""
    hwl = np.asarray(hwl, dtype=np.float64).reshape(-1, 3)
    h, w, l = hwl[:, 0], hwl[:, 1], hwl[:, 2]  # noqa: E741 (KITTI's name for the length)
    half = np.stack([l / 2, h / 2, w / 2], axis=1)
    local = _LOCAL_SIGNS[None] * half[:, None]
    local[:, :, 1] -= h[:, None] / 2  # the reference point is the bottom centre (y down)
    R = rotation_y_matrices(np.asarray(rotation_y, dtype=np.float64).reshape(-1))
    return np.einsum("nij,nkj->nki", R, local)


def truncated_sides(
    boxes_2d: np.ndarray, image_size: tuple[int, int], border_px: float
) -> np.ndarray:
    """(N, 4) boxes, image (width, height) -> (N, 4) bool: the side touches the image border."""
    width, height = image_size
    b = np.asarray(boxes_2d, dtype=np.float64).reshape(-1, 4)
    return np.stack(
        [b[:, 0] <= border_px, b[:, 1] <= border_px,
         b[:, 2] >= width - 1 - border_px, b[:, 3] >= height - 1 - border_px], axis=1,
    )  # fmt: skip


def side_rows(boxes_2d: np.ndarray, P: np.ndarray) -> np.ndarray:
    """(N, 4) 2D boxes (x_min, y_min, x_max, y_max) -> A (N, 4, 3): row r is
    P[i, :3] - side_r P[2, :3] (Eq. 3.24's left side, the same for every configuration)."""
    P = np.asarray(P, dtype=np.float64)
    sides = np.asarray(boxes_2d, dtype=np.float64).reshape(-1, 4)
    return P[SIDE_ROW, :3][None] - sides[:, :, None] * P[2, :3][None, None]


def candidate_translations(
    boxes_2d: np.ndarray,
    corners: np.ndarray,
    P: np.ndarray,
    configurations: np.ndarray,
    sides_used: np.ndarray | None = None,
) -> np.ndarray:
    """Least-squares T per object and configuration (Eq. 3.25), all at once.

    boxes_2d (N, 4); corners (N, 8, 3) relative to the reference point, in camera axes;
    P (3, 4); configurations (C, 4) corner indices per side; sides_used (N, 4) bool
    (default all): a side not used is left out of the least squares (needs >= 3 used).
    Returns (N, C, 3)."""
    P = np.asarray(P, dtype=np.float64)
    sides = np.asarray(boxes_2d, dtype=np.float64).reshape(-1, 4)
    n = len(sides)
    if sides_used is None:
        sides_used = np.ones((n, 4), dtype=bool)
    A = side_rows(sides, P) * sides_used[:, :, None]
    # b[n, c, r] = side_r (P[2] . X + P[2, 3]) - (P[i_r] . X + P[i_r, 3]), X = corner c[r].
    projected = np.einsum("ij,nkj->nki", P[:, :3], corners) + P[:, 3]  # (N, 8, 3): rows of P . X
    rows = np.arange(4)
    chosen = projected[:, configurations, :]  # (N, C, 4, 3): for side r, the corner c[r]
    own_row = chosen[:, :, rows, SIDE_ROW]  # (N, C, 4)
    depth_row = chosen[:, :, rows, 2]
    b = (sides[:, None, :] * depth_row - own_row) * sides_used[:, None, :]
    pinv = np.linalg.pinv(A)  # (N, 3, 4)
    return np.einsum("nij,ncj->nci", pinv, b)


def reprojected_boxes(
    candidates: np.ndarray, corners: np.ndarray, P: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Candidates (N, C, 3), corners (N, 8, 3), P (3, 4) -> the 8 corners' enclosing 2D boxes
    (N, C, 4) and their smallest depth (N, C)."""
    P = np.asarray(P, dtype=np.float64)
    # P [T + X; 1] = P T + (P X + p4): two small products instead of one over (N, C, 8).
    h = (candidates @ P[:, :3].T)[:, :, None, :] + (corners @ P[:, :3].T + P[:, 3])[:, None]
    depth = h[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[..., :2] / depth[..., None]
    boxes = np.concatenate([uv.min(axis=2), uv.max(axis=2)], axis=-1)
    return boxes, depth.min(axis=2)


def fit_errors(
    reprojected: np.ndarray,
    boxes_2d: np.ndarray,
    sides_used: np.ndarray,
    image_size: tuple[int, int] | None = None,
) -> np.ndarray:
    """(N, C, 4) reprojected boxes vs (N, 4) 2D boxes -> (N, C) sum of squared side
    differences (px^2) over the sides used, the reprojection clipped to the image."""
    b = reprojected
    if image_size is not None:
        width, height = image_size
        b = np.clip(b, 0.0, [width - 1, height - 1, width - 1, height - 1])
    diff = (b - np.asarray(boxes_2d, dtype=np.float64)[:, None, :]) * sides_used[:, None, :]
    return np.sum(diff**2, axis=-1)


def point_box_distances(
    candidates: np.ndarray, hwl: np.ndarray, rotation_y: np.ndarray, points: list[np.ndarray]
) -> np.ndarray:
    """Mean distance (m) of each object's lidar points (list of (k, 3), camera frame) to each
    candidate box (0 inside): (N, C); inf where an object has no points."""
    hwl = np.asarray(hwl, dtype=np.float64).reshape(-1, 3)
    R = rotation_y_matrices(np.asarray(rotation_y, dtype=np.float64).reshape(-1))
    out = np.full(candidates.shape[:2], np.inf)
    for i, pts in enumerate(points):
        if pts is None or len(pts) == 0:
            continue
        centre = candidates[i] - np.array([0.0, hwl[i, 0] / 2, 0.0])  # (C, 3) box centres
        half = np.array([hwl[i, 2], hwl[i, 0], hwl[i, 1]]) / 2  # along the box axes l, h, w
        local = np.einsum("ji,ckj->cki", R[i], pts[None] - centre[:, None])  # R^T (p - c)
        outside = np.maximum(np.abs(local) - half, 0.0)
        out[i] = np.linalg.norm(outside, axis=-1).mean(axis=1)
    return out


@dataclass(frozen=True)
class MonocularResult:
    """Per object: location (N, 3) bottom centre in the camera frame (NaN where refused),
    chosen (N,) configuration index (-1 refused), candidates (N, C, 3), fit_error (N, C)
    px^2, in_front (N, C), sides_used (N, 4), reason (N,) '' or why the object was refused."""

    location: np.ndarray
    chosen: np.ndarray
    candidates: np.ndarray
    fit_error: np.ndarray
    in_front: np.ndarray
    sides_used: np.ndarray
    reason: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.chosen >= 0


def _refusals(sides_used: np.ndarray) -> np.ndarray:
    reasons = np.full(len(sides_used), "", dtype=object)
    for i, used in enumerate(sides_used):
        cut = [SIDES[k] for k in range(4) if not used[k]]
        if used.sum() < 3 or not (used[0] or used[2]):
            reasons[i] = f"truncated ({', '.join(cut)} at the image border; too few sides)"
    return reasons


def solve_translation(
    boxes_2d: np.ndarray,
    hwl: np.ndarray,
    rotation_y: np.ndarray,
    P: np.ndarray,
    config: MonocularConfig = MonocularConfig(),
    image_size: tuple[int, int] | None = None,
    reference: np.ndarray | None = None,
    points: list[np.ndarray] | None = None,
) -> MonocularResult:
    """Translations for N objects: boxes_2d (N, 4), hwl (N, 3), rotation_y (N,), P (3, 4).

    image_size (width, height) enables the truncation handling and clips reprojections.
    The "lidar" criterion needs ``reference`` (N, 3) positions (NaN rows: no lidar; those
    fall back to "fit") or ``points`` (per object (k, 3) lidar points, camera frame)."""
    boxes_2d = np.asarray(boxes_2d, dtype=np.float64).reshape(-1, 4)
    n = len(boxes_2d)
    hwl = np.asarray(hwl, dtype=np.float64).reshape(n, 3)
    rotation_y = np.asarray(rotation_y, dtype=np.float64).reshape(n)
    for name, values in (("boxes_2d", boxes_2d), ("hwl", hwl), ("rotation_y", rotation_y)):
        if not np.all(np.isfinite(values)):
            raise ValueError(f"solve_translation: {name} is not finite")
    if np.any(hwl <= 0):
        raise ValueError("solve_translation: dimensions must be positive")
    table = configuration_table(config.configurations)
    if image_size is None:
        sides_used = np.ones((n, 4), dtype=bool)
    else:
        sides_used = ~truncated_sides(boxes_2d, image_size, config.border_px)
    reason = _refusals(sides_used)
    refused = reason != ""
    corners = box_corners(hwl, rotation_y)
    candidates = candidate_translations(boxes_2d, corners, P, table, np.where(refused[:, None], True, sides_used))  # fmt: skip
    reprojected, nearest_depth = reprojected_boxes(candidates, corners, P)
    in_front = nearest_depth > config.min_depth
    fit = fit_errors(reprojected, boxes_2d, sides_used, image_size)
    score = np.where(in_front, fit, np.inf)
    if config.criterion == "lidar":
        if points is not None:
            lidar = point_box_distances(candidates, hwl, rotation_y, points)
        elif reference is not None:
            reference = np.asarray(reference, dtype=np.float64).reshape(n, 3)
            lidar = np.linalg.norm(candidates - reference[:, None], axis=-1)
        else:
            raise ValueError("solve_translation: the lidar criterion needs reference or points")
        has_lidar = np.isfinite(lidar).any(axis=1)
        # Ties (the configurations that give one T) go to the better fit.
        lidar_score = np.where(in_front, lidar + 1e-9 * np.minimum(fit, 1e9), np.inf)
        score = np.where(has_lidar[:, None], lidar_score, score)
    chosen = np.argmin(score, axis=1)
    nothing_in_front = ~in_front.any(axis=1)
    reason = np.where(nothing_in_front & ~refused, "no candidate in front of the camera", reason)
    chosen = np.where(refused | nothing_in_front, -1, chosen)
    location = np.full((n, 3), np.nan)
    ok = chosen >= 0
    location[ok] = candidates[np.flatnonzero(ok), chosen[ok]]
    return MonocularResult(location, chosen, candidates, fit, in_front, sides_used, reason)


def ray_angle(u: np.ndarray, P: np.ndarray) -> np.ndarray:
    """(N,) image columns -> (N,) the horizontal angle of the ray through them, atan2(x, z)
    of the camera-frame ray (Eq. 3.13's theta_ray, with the sign of the side the object is on;
    the thesis writes the unsigned distance d, which only holds right of the centre)."""
    K = np.asarray(P, dtype=np.float64)[:, :3]
    return np.arctan2(np.asarray(u, dtype=np.float64) - K[0, 2], K[0, 0])


def global_yaw(local_yaw: np.ndarray, u: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Eq. 3.13: rotation_y = local yaw (KITTI's alpha) + the ray angle, wrapped to [-pi, pi)."""
    return wrap_angle(np.asarray(local_yaw, dtype=np.float64) + ray_angle(u, P))


def local_yaw(rotation_y: np.ndarray, u: np.ndarray, P: np.ndarray) -> np.ndarray:
    """The inverse of ``global_yaw``: alpha = rotation_y - the ray angle, wrapped."""
    return wrap_angle(np.asarray(rotation_y, dtype=np.float64) - ray_angle(u, P))


def kitti_translation(
    boxes_2d: np.ndarray,
    hwl: np.ndarray,
    rotation_y: np.ndarray,
    P: np.ndarray,
    configurations: int = 256,
) -> np.ndarray:
    """KITTI's convention: 2D boxes (N, 4) x1 y1 x2 y2, dimensions (N, 3) h w l, rotation_y
    (N,), P (3, 4) -> (N, 3) locations (bottom centre, rectified camera frame), chosen by
    the reprojection fit; NaN rows where no candidate lies in front of the camera."""
    config = MonocularConfig(configurations=configurations)
    return solve_translation(boxes_2d, hwl, rotation_y, P, config).location


def camera_boxes_from_upright(
    center: np.ndarray, size: np.ndarray, yaw: np.ndarray, T_cam_from_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upright world boxes (z up: centre (N, 3), size (N, 3) along (length, width, height),
    yaw (N,)) in a level camera's frame, KITTI's way: hwl (N, 3), location (N, 3) (bottom
    centre) and rotation_y (N,) (the heading's angle about the camera's y axis). For a
    camera that is not level the yaw is that of the heading's projection."""
    center, size = np.asarray(center, float).reshape(-1, 3), np.asarray(size, float).reshape(-1, 3)
    yaw = np.asarray(yaw, float).reshape(-1)
    R, t = T_cam_from_world[:3, :3], T_cam_from_world[:3, 3]
    bottom = center - np.c_[np.zeros((len(center), 2)), size[:, 2] / 2]
    location = bottom @ R.T + t
    heading = np.c_[np.cos(yaw), np.sin(yaw), np.zeros(len(yaw))] @ R.T
    rotation_y = np.arctan2(-heading[:, 2], heading[:, 0])
    return size[:, [2, 1, 0]], location, rotation_y


def upright_from_camera_boxes(
    hwl: np.ndarray, location: np.ndarray, rotation_y: np.ndarray, T_world_from_cam: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The inverse of ``camera_boxes_from_upright``: (centre (N, 3), size (N, 3), yaw (N,))
    of upright world boxes (z up)."""
    hwl = np.asarray(hwl, float).reshape(-1, 3)
    location = np.asarray(location, float).reshape(-1, 3)
    rotation_y = np.asarray(rotation_y, float).reshape(-1)
    R, t = T_world_from_cam[:3, :3], T_world_from_cam[:3, 3]
    bottom = location @ R.T + t
    center = bottom + np.c_[np.zeros((len(bottom), 2)), hwl[:, 0] / 2]
    heading = np.c_[np.cos(rotation_y), np.zeros(len(rotation_y)), -np.sin(rotation_y)] @ R.T
    return center, hwl[:, [2, 1, 0]], np.arctan2(heading[:, 1], heading[:, 0])


def pinhole_projection(K: np.ndarray) -> np.ndarray:
    """P = K [I | 0] (3, 4): the camera frame is the solver's frame."""
    return np.hstack([np.asarray(K, dtype=np.float64), np.zeros((3, 1))])


def box_centre_columns(boxes: np.ndarray) -> np.ndarray:
    """(N, 4) boxes -> (N,) the column of each box's centre (the ray of Eq. 3.13)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return (boxes[:, 0] + boxes[:, 2]) / 2
