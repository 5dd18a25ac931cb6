"""A lidar measurement of a detected object (for the ship thesis' fusion and its choice of
translation): the scan's points inside the detection's frustum, the water removed, split
into Euclidean clusters, the largest cluster kept; its ground footprint's orientation, and
the ground centre of a box of the camera's dimensions fitted to the sides the lidar sees.

The thesis simulates its lidar as truth plus noise; with a scan, the object's points must
be found first. The frustum test is plain numpy, the Euclidean clustering scipy's k-d tree
and connected components. The footprint's orientation comes from L-shape fitting (Zhang et
al. 2017, the closeness criterion: the rectangle whose edges the points hug), written here
because no well-kept library has it; OpenCV's minimum-area rectangle follows a ship's
pointed bow instead of its sides. It is ambiguous by quarter turns: when one side of the
footprint is longer than the object is wide (``length_ratio`` times the camera's width),
that side is the length and only bow or stern is left to the reference yaw (the camera's);
otherwise the quarter turn nearest the reference is taken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from workbench.transforms import invert_pose, wrap_angle


@dataclass(frozen=True)
class LidarClusterConfig:
    """min_points: fewer points in the cluster is no measurement; cluster_radius (m): points
    this close belong to one cluster; water_height (m): points this close to the sea plane
    are dropped; min_extent (m): a footprint shorter than this gives no yaw; a cluster whose
    median range is more than max_range_ratio times off the camera's estimate is another
    object in the detection's frustum (an occluder, or what lies behind a far target), and so
    is one that spans less than min_coverage of the 2D box's width in the image."""

    min_points: int = 8
    cluster_radius: float = 2.0
    water_height: float = 0.3
    min_extent: float = 1.0
    min_depth: float = 1.0
    max_range_ratio: float = 2.0  # the cluster's range may differ from the camera's this much
    min_coverage: float = 0.6  # the cluster's share of the 2D box's width
    length_ratio: float = 1.2  # a footprint side this much longer than the width (and than
    # half the length) is the length


def frustum_points(points_cam: np.ndarray, boxes_2d: np.ndarray, P: np.ndarray, min_depth: float) -> list[np.ndarray]:  # fmt: skip
    """(k, 3) points in the camera frame, (N, 4) boxes, P (3, 4) -> per box the indices of
    the points in front of the camera whose projection falls inside the box."""
    points_cam = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    h = points_cam @ P[:, :3].T + P[:, 3]
    front = h[:, 2] > min_depth
    uv = np.full((len(points_cam), 2), np.nan)
    uv[front] = h[front, :2] / h[front, 2:]
    out = []
    for x1, y1, x2, y2 in np.asarray(boxes_2d, dtype=np.float64).reshape(-1, 4):
        inside = front & (uv[:, 0] >= x1) & (uv[:, 0] <= x2) & (uv[:, 1] >= y1) & (uv[:, 1] <= y2)
        out.append(np.flatnonzero(inside))
    return out


def largest_cluster(points: np.ndarray, radius: float) -> np.ndarray:
    """(k, 3) points -> the indices of the largest Euclidean cluster (connected components
    of the points within ``radius`` of each other; ties: the one holding the nearest point
    to the origin)."""

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not len(points):
        return np.zeros(0, np.int64)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points),) * 2)  # fmt: skip
    _, labels = connected_components(graph, directed=False)
    counts = np.bincount(labels)
    candidates = np.flatnonzero(counts == counts.max())
    nearest = {c: np.linalg.norm(points[labels == c], axis=1).min() for c in candidates}
    return np.flatnonzero(labels == min(candidates, key=lambda c: nearest[c]))


def footprint_axis(points_xy: np.ndarray, step_deg: float = 0.5) -> tuple[float, float, float]:
    """(k, 2) ground points -> (axis angle in [0, pi / 2), the footprint's extent along that
    axis and across it (m)):
    L-shape fitting with the closeness criterion (Zhang et al., "Efficient L-shape fitting
    for vehicle detection using laser scanners", 2017): the rectangle orientation whose
    edges the points lie closest to, searched over a quarter turn."""
    points = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    angles = np.arange(0.0, 90.0, step_deg) * math.pi / 180
    c, s = np.cos(angles), np.sin(angles)
    a = points @ np.stack([c, s])  # (k, T) along each candidate axis
    b = points @ np.stack([-s, c])
    da = np.minimum(a - a.min(axis=0), a.max(axis=0) - a)
    db = np.minimum(b - b.min(axis=0), b.max(axis=0) - b)
    distance = np.maximum(np.minimum(da, db), 0.05)  # Zhang et al.'s d0, here 5 cm
    best = int(np.argmax((1.0 / distance).sum(axis=0)))
    return float(angles[best]), float(np.ptp(a[:, best])), float(np.ptp(b[:, best]))


def resolve_quarter_turn(axis: float, reference: float, step: float = math.pi / 2) -> float:
    """The angle among axis + k ``step`` (a quarter turn by default) nearest ``reference``,
    wrapped to [-pi, pi)."""
    candidates = axis + np.arange(-8, 9) * step
    best = candidates[np.argmin(np.abs(wrap_angle(candidates - reference)))]
    return float(wrap_angle(best))


def footprint_centre(points_xy: np.ndarray, yaw: float, length: float, width: float, sensor_xy) -> np.ndarray:  # fmt: skip
    """The ground centre (2,) of a box of known length and width at ``yaw`` fitted to the
    points a sensor at ``sensor_xy`` sees of it: along each box axis the side facing the
    sensor is where the points begin, the hidden side half a size beyond the centre (when
    the points span more than the size, their middle)."""
    c, s = math.cos(yaw), math.sin(yaw)
    axes = np.array([[c, s], [-s, c]])  # box x (length) and y (width) in the ground plane
    local = np.asarray(points_xy, dtype=np.float64) @ axes.T
    sensor = np.asarray(sensor_xy, dtype=np.float64) @ axes.T
    centre = np.empty(2)
    for a, size in enumerate((length, width)):
        lo, hi = local[:, a].min(), local[:, a].max()
        if hi - lo >= size or lo <= sensor[a] <= hi:
            centre[a] = (lo + hi) / 2  # the whole extent is seen (or the side faces the sensor)
        elif sensor[a] < lo:
            centre[a] = lo + size / 2
        else:
            centre[a] = hi - size / 2
    return centre @ axes


@dataclass(frozen=True)
class LidarMeasurements:
    """Per detection: the cluster's point indices into the scan, its centroid (world, NaN
    when too few points), the footprint yaw (world, NaN when none), the ground centre of
    the box fitted to the points with the given dimensions (world x, y; NaN when no yaw),
    and why something is missing."""

    points: list[np.ndarray]
    centroid: np.ndarray
    yaw: np.ndarray
    centre: np.ndarray
    reason: np.ndarray


def measure(
    points_world: np.ndarray,
    T_cam_from_world: np.ndarray,
    boxes_2d: np.ndarray,
    P: np.ndarray,
    reference_yaw: np.ndarray,
    footprint: np.ndarray | None = None,
    camera_range: np.ndarray | None = None,
    config: LidarClusterConfig = LidarClusterConfig(),
) -> LidarMeasurements:
    """The lidar's view of each detection (see the module docstring). ``points_world`` (k, 3)
    with z up and the sea at z = 0; ``reference_yaw`` (N,) world yaws (the camera's);
    ``footprint`` (N, 2) length and width for the fitted centre (default: none fitted);
    ``camera_range`` (N,) the camera's range to each object (m) for the range gate."""
    points_world = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    above = points_world[:, 2] > config.water_height
    kept = np.flatnonzero(above)
    cam = points_world[kept] @ T_cam_from_world[:3, :3].T + T_cam_from_world[:3, 3]
    n = len(np.asarray(boxes_2d).reshape(-1, 4))
    clusters, centroid = [], np.full((n, 3), np.nan)
    yaw, reason = np.full(n, np.nan), np.full(n, "", dtype=object)
    centre = np.full((n, 2), np.nan)
    sensor_xy = invert_pose(T_cam_from_world)[:2, 3]
    for i, idx in enumerate(frustum_points(cam, boxes_2d, P, config.min_depth)):
        cluster = idx[largest_cluster(cam[idx], config.cluster_radius)]
        clusters.append(kept[cluster])
        if len(cluster) < config.min_points:
            reason[i] = f"too few lidar points ({len(cluster)} < {config.min_points})"
            continue
        h = cam[cluster] @ P[:, :3].T + P[:, 3]
        u = h[:, 0] / h[:, 2]
        x1, _, x2, _ = np.asarray(boxes_2d, dtype=np.float64).reshape(-1, 4)[i]
        coverage = (u.max() - u.min()) / max(x2 - x1, 1e-6)
        if coverage < config.min_coverage:
            reason[i] = f"lidar cluster covers {coverage:.0%} of the box's width"
            continue
        if camera_range is not None and np.isfinite(camera_range[i]):
            ratio = float(np.median(np.linalg.norm(cam[cluster], axis=1))) / max(float(camera_range[i]), 1e-6)  # fmt: skip
            if not 1 / config.max_range_ratio <= ratio <= config.max_range_ratio:
                reason[i] = f"lidar cluster at {ratio:.2f} x the camera's range"
                continue
        world = points_world[kept[cluster]]
        centroid[i] = world.mean(axis=0)
        axis, along, across = footprint_axis(world[:, :2])
        if max(along, across) < config.min_extent:
            reason[i] = f"footprint too short for a yaw ({max(along, across):.2f} m)"
            continue
        yaw[i] = resolve_quarter_turn(axis, float(reference_yaw[i]))
        longest = max(along, across)
        if footprint is not None and longest > max(config.length_ratio * footprint[i][1], footprint[i][0] / 2):  # fmt: skip
            # Longer than the object is wide: that side is its length, which fixes the
            # quarter turn; the reference only chooses bow or stern.
            length_axis = axis if along >= across else axis + math.pi / 2
            yaw[i] = resolve_quarter_turn(length_axis, float(reference_yaw[i]), math.pi)
        if footprint is not None:
            centre[i] = footprint_centre(world[:, :2], yaw[i], *footprint[i], sensor_xy)
    return LidarMeasurements(clusters, centroid, yaw, centre, reason)
