"""Geometric RGB-D lifting without a trained model: an upright box with its own yaw from the
object's depth points, the floor removed, the hidden side completed from class size priors.

Per detection (``object_points``):
1. the measured depth pixels inside the 2D box (its mask's pixels when it has one), as world
   points, at most ``max_points`` of them (a regular pixel stride);
2. the floor removed: points less than ``floor_sigmas`` floor-noise deviations above the
   frame's ground plane (``lift.ground``; the noise measured on the floor points below the
   plane inside the same box, so a far, noisy floor gets a wider band);
3. the object's own cluster: the remaining points' voxel occupancy split into connected
   components (26-neighbourhood, voxels of ``cluster_voxel`` metres or wider where the pixel
   stride spaces the points wider). With ``cluster="foot"`` (and a ground plane), the
   component whose foot stands where the ray through the middle of the box's lower edge
   meets the floor (an occluder in front stands nearer); when even that one stands more
   than ``foot_tolerance`` metres (or ``foot_tolerance_share`` of the range) off, the
   detection is refused: its object is beyond the sensor's range or not there. With
   ``cluster="mode"`` (or no ground), the component holding most points at the depth mode
   (the most common depth along the optical axis in ``mode_bin`` bins). The parts stacked
   on the chosen component join it;

Per object, from one detection's points or from all of a track's (``upright_box``):
4. the yaw of the footprint by the closeness criterion of L-shape fitting (Zhang et al.,
   "Efficient L-Shape Fitting for Vehicle Detection Using Laser Scanners", 2017): of the
   yaws in 1-degree steps over a quarter turn, the one whose rectangle has the points
   nearest its edges (sum of 1 / max(distance to the nearest edge, ``closeness_floor``)).
   The minimum-area rectangle cannot be used: a corner seen from outside gives an L whose
   hull is a right triangle, and a rectangle along its hypotenuse has the same area;
   the points with the ``robust_fraction`` farthest from the footprint's median are left out;
5. the box stands on the ground plane (objects rest on the floor) and reaches the points'
   top;
6. the hidden side: a depth image sees an object's near faces only, so the footprint's
   extent along a box axis is complete when some view saw that axis across (perpendicular
   to the viewing ray) and short when every view looked along it. With the class's size
   prior (``lift.size_priors``: mean length >= width), the axis is extended away from the
   cameras by (prior - observed) x min over views of cos^2(axis, viewing ray), and the prior's
   length goes to the axis that makes the visible extents agree with it best.

No library fits such boxes (L-shape fitting lives in ROS packages, not in a Python library): Frustum PointNet-style lifting is learned; Open3D gives the
RANSAC plane and oriented boxes of point sets but no floor contact nor completion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.special import ndtr

from workbench.camera import undistort_pixels
from workbench.lift.ground import GroundPlane, box_pixels, depth_points
from workbench.lift.size_priors import ClassSize
from workbench.structs import Box3D, Camera


@dataclass(frozen=True)
class PointLiftConfig:
    """The object points and their box: points per detection, the floor band (in floor-noise
    deviations, and its least width in metres), the cluster voxel and depth-mode bin
    (metres), the fewest object points for a box, the share of outlying footprint points
    left out of the yaw and the extents, how the object's component is chosen (step 3) and
    the yaw search (step 4)."""

    max_points: int = 4000
    floor_sigmas: float = 3.0
    min_floor_band: float = 0.01
    cluster_voxel: float = 0.04
    mode_bin: float = 0.1
    min_points: int = 20
    robust_fraction: float = 0.02
    cluster: str = "foot"
    foot_tolerance: float = 0.3
    foot_tolerance_share: float = 0.15
    yaw_step_deg: float = 1.0
    closeness_floor: float = 0.01

    def __post_init__(self) -> None:
        if int(self.max_points) < 10:
            raise ValueError(f"PointLiftConfig.max_points must be >= 10, got {self.max_points}")
        for name in ("floor_sigmas", "min_floor_band", "cluster_voxel", "mode_bin", "yaw_step_deg", "closeness_floor", "foot_tolerance", "foot_tolerance_share"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"PointLiftConfig.{name} must be a positive number, got {value!r}")  # fmt: skip
        if self.cluster not in ("foot", "mode"):
            raise ValueError(f"PointLiftConfig.cluster must be 'foot' or 'mode', got {self.cluster!r}")  # fmt: skip
        if int(self.min_points) < 3:
            raise ValueError(f"PointLiftConfig.min_points must be >= 3, got {self.min_points}")
        if not 0.0 <= self.robust_fraction < 0.5:
            raise ValueError(f"PointLiftConfig.robust_fraction must lie in [0, 0.5), got {self.robust_fraction}")  # fmt: skip


def floor_noise(heights: np.ndarray, ground: GroundPlane) -> float:
    """The RMS height (metres) of a detection's floor points below the plane: the height
    noise of the floor around the object (the frame's floor noise when it has fewer than 10
    such points)."""
    below = heights[(heights < 0) & (heights > -0.1)]
    return float(np.sqrt(np.mean(below**2))) if len(below) >= 10 else ground.noise


def voxel_components(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """(N,) component labels of (N, 3) points by their voxel occupancy (26-neighbourhood) and
    (N, 3) their cells; cells grow when the region would need more than 32 M of them."""
    cells = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    shape = tuple(cells.max(axis=0) + 1)
    if np.prod(shape, dtype=np.float64) > 32e6:  # a region wider than 12 m at 4 cm: coarser cells
        factor = (np.prod(shape, dtype=np.float64) / 32e6) ** (1 / 3)
        return voxel_components(points, voxel * factor * 1.01)
    occupied = np.zeros(shape, dtype=bool)
    occupied[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    labels, _ = ndimage.label(occupied, structure=np.ones((3, 3, 3), dtype=bool))
    return labels[cells[:, 0], cells[:, 1], cells[:, 2]], cells


def mode_component(point_label: np.ndarray, depth: np.ndarray, mode_bin: float) -> int:
    """The label holding most of the points at the depth mode (``mode_bin`` bins)."""
    bins = np.floor((depth - depth.min()) / mode_bin).astype(np.int64)
    mode = int(np.argmax(np.bincount(bins)))
    votes = np.bincount(point_label[np.abs(bins - mode) <= 1], minlength=int(point_label.max()) + 1)  # fmt: skip
    return int(np.argmax(votes))


def foot_component(
    point_label: np.ndarray, ranges: np.ndarray, heights: np.ndarray, foot_range: float, min_share: float = 0.1
) -> tuple[int, float] | None:  # fmt: skip
    """The label whose foot stands where the detection's lower edge meets the floor, and how
    far (metres, in range) its foot is from there.

    An object on the floor shows its foot at the box's lower edge; an object in front of it
    (an occluder inside the box) stands nearer, with its foot below the edge. Of the
    components with at least ``min_share`` of the points, the one whose nearest foot point
    (its points within 0.15 m of its lowest) is nearest in horizontal range (``ranges``,
    from the camera) to ``foot_range``; None when no component is that large.
    """
    labels, counts = np.unique(point_label, return_counts=True)
    best = None
    for label, count in zip(labels.tolist(), counts.tolist(), strict=True):
        if count < min_share * len(point_label):
            continue
        mine = point_label == label
        low = heights[mine] <= heights[mine].min() + 0.15
        gap = abs(float(ranges[mine][low].min()) - foot_range)
        if best is None or gap < best[0]:
            best = (gap, label)
    return None if best is None else (best[1], best[0])


def with_stacked_parts(point_label: np.ndarray, cells: np.ndarray, chosen_label: int) -> np.ndarray:
    """(N,) bool: the chosen component and the components stacked on it.

    Parts stacked on an object (a head above a body, a valve on a canister) are split from it
    by a depth step; with the floor gone, a component that starts where the chosen one ends
    in height and whose footprint overlaps its footprint (grown by 3 cells: the step) is part
    of the same object.
    """
    chosen = point_label == chosen_label
    lo, hi = cells[chosen, :2].min(axis=0) - 3, cells[chosen, :2].max(axis=0) + 3
    top = cells[chosen, 2].max()
    for label in np.unique(point_label[~chosen]):
        part = point_label == label
        c = cells[part]
        touches = abs(int(c[:, 2].min()) - int(top)) <= 2
        overlaps = np.all(c[:, :2].min(axis=0) <= hi) and np.all(c[:, :2].max(axis=0) >= lo)
        if touches and overlaps:
            chosen |= part
    return chosen


def _foot_range(camera: Camera, box_2d: np.ndarray, ground: GroundPlane) -> float | None:
    """Horizontal range from the camera to where the ray through the middle of the box's
    lower edge meets the ground plane (None when it does not, in front of the camera)."""
    xy = undistort_pixels(camera, np.array([[(box_2d[0] + box_2d[2]) / 2, box_2d[3]]]))[0]
    T = camera.T_world_from_cam
    direction = T[:3, :3] @ np.array([xy[0], xy[1], 1.0])
    origin = T[:3, 3]
    denominator = float(ground.normal @ direction)
    if abs(denominator) < 1e-9:
        return None
    t = -(float(ground.normal @ origin) + ground.offset) / denominator
    if t <= 0:
        return None
    return float(np.linalg.norm(t * direction[:2]))


def object_points(
    camera: Camera,
    depth: np.ndarray,
    box_2d: np.ndarray,
    ground: GroundPlane | None,
    config: PointLiftConfig,
    mask: np.ndarray | None = None,
) -> tuple[np.ndarray, float, str]:
    """Steps 1-3 for one detection: (M, 3) world points of its object, the height noise of
    the floor around it (``floor_noise``; 0 without a ground plane), and "" or the reason
    there are too few points.

    Args:
        camera: the frame's camera (T_world_from_cam set).
        depth: (H, W) metres, 0 = no measurement.
        box_2d: (4,) x1, y1, x2, y2 pixels.
        ground: the frame's ground plane, or None (no floor removal).
        mask: (H, W) bool, the detection's mask, or None.
    """
    K = camera.intrinsics
    rows, cols = box_pixels(np.asarray(box_2d, np.float64), K.width, K.height)
    area = (rows.stop - rows.start) * (cols.stop - cols.start)
    stride = max(1, int(math.ceil(math.sqrt(area / config.max_points))))
    points, uv = depth_points(camera, depth, stride, rows, cols)
    if mask is not None and len(points):
        inside = np.asarray(mask, dtype=bool)[uv[:, 1].astype(np.int64), uv[:, 0].astype(np.int64)]
        points = points[inside]
    z_noise = 0.0
    if len(points) < config.min_points:
        return (
            np.zeros((0, 3)),
            z_noise,
            f"too few depth points ({len(points)} < {config.min_points})",
        )
    if ground is not None:
        heights = ground.height(points)
        z_noise = floor_noise(heights, ground)
        points = points[heights > max(config.min_floor_band, config.floor_sigmas * z_noise)]
        if len(points) < config.min_points:
            return np.zeros((0, 3)), z_noise, f"too few points above the floor ({len(points)} < {config.min_points})"  # fmt: skip
    T = camera.T_world_from_cam
    z = (points - T[:3, 3]) @ T[:3, 2]
    spacing = float(np.median(z)) * stride / min(K.fx, K.fy)
    point_label, cells = voxel_components(points, max(config.cluster_voxel, 2.5 * spacing))
    chosen = None
    if config.cluster == "foot" and ground is not None:
        foot = _foot_range(camera, np.asarray(box_2d, np.float64), ground)
        found = None
        if foot is not None:
            ranges = np.linalg.norm(points[:, :2] - T[:2, 3], axis=1)
            found = foot_component(point_label, ranges, ground.height(points), foot)
        if found is not None:
            chosen, gap = found
            if gap > max(config.foot_tolerance, config.foot_tolerance_share * foot):
                # What the depth shows in the box stands elsewhere: the object is beyond the
                # sensor's range behind an occluder, or the box holds no object.
                return np.zeros((0, 3)), z_noise, f"no object at the box's foot (the nearest stands {gap:.2f} m off)"  # fmt: skip
    if chosen is None:
        chosen = mode_component(point_label, z, config.mode_bin)
    points = points[with_stacked_parts(point_label, cells, chosen)]
    if len(points) < config.min_points:
        return np.zeros((0, 3)), z_noise, f"too few points in the object's cluster ({len(points)} < {config.min_points})"  # fmt: skip
    return points, z_noise, ""


def _trimmed(points: np.ndarray, fraction: float) -> np.ndarray:
    if fraction <= 0 or len(points) < 10:
        return points
    distance = np.linalg.norm(points[:, :2] - np.median(points[:, :2], axis=0), axis=1)
    return points[distance <= np.quantile(distance, 1 - fraction)]


def closeness_yaw(xy: np.ndarray, step_deg: float = 1.0, floor: float = 0.01) -> float:
    """The yaw in [0, pi/2) of the rectangle whose edges the (N, 2) points lie nearest
    (step 4's closeness criterion): score(yaw) = sum over points of 1 / max(d, floor), d the
    distance to the nearest edge of the points' extent along (cos yaw, sin yaw) and its
    normal."""
    xy = np.asarray(xy, np.float64)
    xy = xy - xy.mean(axis=0)
    yaws = np.radians(np.arange(0.0, 90.0, step_deg))
    c, s = np.cos(yaws), np.sin(yaws)
    along = xy @ np.stack([c, s])  # (N, A)
    across = xy @ np.stack([-s, c])

    def edge_distance(x):
        return np.minimum(x.max(axis=0) - x, x - x.min(axis=0))

    d = np.minimum(edge_distance(along), edge_distance(across))
    score = np.sum(1.0 / np.maximum(d, floor), axis=0)
    return float(yaws[int(np.argmax(score))])


def expected_size(observed: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """E[size | size >= observed] under the prior N(mean, std): what a visible extent (a
    lower bound of the object's, as hidden or unmeasured parts only add) and the class prior
    say together. Near ``mean`` when far less was observed, ``observed`` when more was."""
    sigma = np.maximum(np.asarray(std, np.float64), 1e-3 * np.maximum(mean, 1e-3))
    alpha = (np.asarray(observed, np.float64) - mean) / sigma
    tail = np.maximum(ndtr(-alpha), 1e-300)
    density = np.exp(-0.5 * alpha**2) / math.sqrt(2 * math.pi)
    return np.maximum(mean + sigma * density / tail, observed)


def upright_box(
    points: np.ndarray,
    view_origins: np.ndarray,
    ground: GroundPlane | None,
    prior: ClassSize | None,
    config: PointLiftConfig,
    z_noise: float = 0.0,
) -> Box3D:
    """Steps 4-6: the upright box of an object's (N, 3) world points seen from the (V, 3)
    camera centres ``view_origins``.

    The extents are the points' ``robust_fraction`` quantiles along the box axes; the top is
    their upper quantile less twice ``z_noise`` (the RMS height noise of the floor around the
    object: a thin object's top, as gloves', is otherwise raised by the noise); the box
    stands on ``ground`` when given (else on its lowest point); with ``prior`` every extent
    becomes ``expected_size``, the hidden side growing away from the cameras.
    """
    points = _trimmed(np.asarray(points, np.float64), config.robust_fraction)
    if len(points) < 3:
        raise ValueError(f"upright_box: need >= 3 points, got {len(points)}")
    origins = np.asarray(view_origins, np.float64).reshape(-1, 3)
    yaw = closeness_yaw(points[:, :2], config.yaw_step_deg, config.closeness_floor)
    axes = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])  # rows
    local = points[:, :2] @ axes.T
    q = config.robust_fraction if len(points) >= 10 else 0.0
    lo, hi = np.quantile(local, q, axis=0), np.quantile(local, 1 - q, axis=0)
    rays = points.mean(axis=0) - origins
    rays = rays / np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-9)
    along = rays[:, :2] @ axes.T  # (V, 2): cos(axis, ray) times the ray's horizontal share
    top = float(np.quantile(points[:, 2], 1 - q)) - 2.0 * z_noise
    centre_xy = ((lo + hi) / 2) @ axes
    if ground is not None:
        n, d = ground.normal, ground.offset
        bottom = -(d + n[:2] @ centre_xy) / n[2]
    else:
        bottom = float(np.quantile(points[:, 2], q))
    top = max(top, bottom + 1e-3)
    if prior is not None:
        lo, hi, height = _completed(lo, hi, top - bottom, along, prior)
        top = bottom + height
        centre_xy = ((lo + hi) / 2) @ axes
    centre = np.array([centre_xy[0], centre_xy[1], (top + bottom) / 2])
    return Box3D.from_upright(centre, np.array([hi[0] - lo[0], hi[1] - lo[1], top - bottom]), yaw)


def _completed(lo, hi, height, along, prior: ClassSize):
    """Every extent to ``expected_size`` (step 6): a footprint axis grows away from the
    cameras in the share min over views of cos^2(axis, ray) (hidden from every view), and on
    both sides for the rest; the height grows upwards."""
    hidden = np.min(along**2, axis=0) / np.maximum(np.max(np.sum(along**2, axis=1)), 1e-9)
    extent = hi - lo
    best = None
    for order in ((0, 1), (1, 0)):
        mean, std = prior.mean[list(order)], prior.std[list(order)]
        # A seen extent should match the prior, a hidden one only not exceed it.
        cost = np.sum((1 - hidden) * (mean - extent) ** 2 + hidden * np.maximum(extent - mean, 0) ** 2)  # fmt: skip
        if best is None or cost < best[0] - 1e-12:
            best = (cost, mean, std)
    _, mean, std = best
    grow = expected_size(extent, mean, std) - extent
    far_is_hi = np.mean(along, axis=0) > 0  # the rays run towards +axis: the far side is hi
    far = grow * (hidden + (1 - hidden) / 2)
    near = grow - far
    lo = np.where(far_is_hi, lo - near, lo - far)
    hi = np.where(far_is_hi, hi + far, hi + near)
    height = float(expected_size(np.array([height]), prior.mean[2:], prior.std[2:])[0])
    return lo, hi, height
