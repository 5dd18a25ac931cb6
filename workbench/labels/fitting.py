"""Box alignment for upright objects (the localisation thesis, section 4.1.2).

All methods take an object's vertices (N, 3) in a frame whose up axis is +z and return a
``Fit``: the box, the yaw, the footprint area and (for sweeps) the whole sweep table.

- ``pca``: the footprint's principal axes (the thesis' starting point).
- ``sweep``: yaw angles around the PCA angle (default -30..30 degrees by 5), keeping the
  smallest-volume box; the sweep (angle, volume, footprint area) is returned for plots.
- ``min_area``: the exact minimum-area footprint rectangle by rotating calipers on the
  convex hull (one of the hull's edges is always flush with the optimal rectangle);
  ``cv2.minAreaRect`` is its test reference.
- ``robust_fraction`` > 0 in any method first drops that fraction of vertices farthest from
  the footprint's median, and takes the height from the matching quantiles, so a few stray
  vertices do not stretch the box.
- ``tilt_sweep``: optional small rotations in the zx and yz planes for floors that are not
  level (off by default: the thesis found them unreliable where bottoms are missing).

Written by hand because no library fits boxes under these rules; scipy's ConvexHull gives
the hull.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.transform import Rotation

from workbench.boxes import Box3D

METHODS = ("pca", "sweep", "min_area")


@dataclass(frozen=True)
class FitConfig:
    """How an object's upright box is fitted (``method``: pca, sweep, min_area; sweep range and
    step in degrees; robust_fraction of vertices ignored; optional tilt sweeps)."""

    method: str = "sweep"
    sweep_range_deg: float = 30.0
    sweep_step_deg: float = 5.0
    robust_fraction: float = 0.0
    tilt_sweep: bool = False
    tilt_range_deg: float = 5.0
    tilt_step_deg: float = 1.0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"FitConfig.method must be one of {METHODS}, got {self.method!r}")
        if not 0.0 <= self.robust_fraction < 0.5:
            raise ValueError(
                f"FitConfig.robust_fraction must lie in [0, 0.5), got {self.robust_fraction}"
            )
        if self.sweep_step_deg <= 0 or self.sweep_range_deg < 0:
            raise ValueError("FitConfig: sweep step must be positive and range non-negative")

    @property
    def label(self) -> str:
        name = self.method if self.method != "sweep" else f"sweep{self.sweep_step_deg:g}"
        if self.robust_fraction:
            name += f"_robust{self.robust_fraction:g}"
        if self.tilt_sweep:
            name += "_tilt"
        return name


@dataclass(frozen=True)
class Fit:
    """A fitted box: the box (centre and size in metres, yaw), its footprint area (m^2) and the
    sweep that chose it (None for pca / min_area)."""

    box: Box3D
    yaw: float
    footprint_area: float
    n_vertices: int
    sweep: pd.DataFrame = field(default=None, repr=False)  # angle_deg, volume, footprint_area


def _rot2(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def pca_yaw(xy: np.ndarray) -> float:
    """Angle of the footprint's first principal axis, in (-pi/2, pi/2]."""
    centred = xy - xy.mean(axis=0)
    cov = centred.T @ centred / max(len(xy) - 1, 1)
    eigvals, eigvecs = np.linalg.eigh(cov)
    major = eigvecs[:, int(np.argmax(eigvals))]
    angle = math.atan2(major[1], major[0])
    if angle <= -math.pi / 2:
        angle += math.pi
    elif angle > math.pi / 2:
        angle -= math.pi
    return angle


def _extents(values: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    if fraction > 0:
        return np.quantile(values, fraction / 2, axis=0), np.quantile(
            values, 1 - fraction / 2, axis=0
        )
    return values.min(axis=0), values.max(axis=0)


def _footprint_box(xy: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    local = xy @ _rot2(yaw)  # rotate points by -yaw: coordinates along the box axes
    return local.min(axis=0), local.max(axis=0)


def _box_at(points: np.ndarray, yaw: float, z_fraction: float) -> tuple[Box3D, float]:
    lo, hi = _footprint_box(points[:, :2], yaw)
    z_lo, z_hi = _extents(points[:, 2], z_fraction)
    center_local = (lo + hi) / 2
    center_xy = _rot2(yaw) @ center_local
    size = np.array([hi[0] - lo[0], hi[1] - lo[1], z_hi - z_lo])
    box = Box3D.from_upright([center_xy[0], center_xy[1], (z_lo + z_hi) / 2], size, yaw)
    return box, float(size[0] * size[1])


def _drop_outliers(points: np.ndarray, fraction: float) -> np.ndarray:
    if fraction <= 0 or len(points) < 10:
        return points
    median = np.median(points[:, :2], axis=0)
    distance = np.linalg.norm(points[:, :2] - median, axis=1)
    keep = distance <= np.quantile(distance, 1 - fraction)
    return points[keep]


def min_area_yaw(xy: np.ndarray) -> float:
    """Yaw of the minimum-area enclosing rectangle (rotating calipers on the hull)."""

    try:
        hull = xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):
        return pca_yaw(xy) if len(xy) > 1 else 0.0  # degenerate (collinear) footprint
    edges = np.roll(hull, -1, axis=0) - hull
    angles = np.arctan2(edges[:, 1], edges[:, 0]) % (math.pi / 2)
    best, best_area = 0.0, math.inf
    for angle in np.unique(angles):
        lo, hi = _footprint_box(hull, angle)
        area = float(np.prod(hi - lo))
        if area < best_area - 1e-15:
            best, best_area = float(angle), area
    return best


def _yaw_for(points: np.ndarray, config: FitConfig) -> tuple[float, pd.DataFrame | None]:
    xy = points[:, :2]
    if config.method == "pca":
        return pca_yaw(xy), None
    if config.method == "min_area":
        return min_area_yaw(xy), None
    start = pca_yaw(xy)
    n_steps = int(round(config.sweep_range_deg / config.sweep_step_deg))
    offsets = np.arange(-n_steps, n_steps + 1) * config.sweep_step_deg
    rows = []
    for offset in offsets:
        yaw = start + math.radians(offset)
        box, area = _box_at(points, yaw, config.robust_fraction)
        rows.append((float(offset), math.degrees(yaw), box.volume, area))
    sweep = pd.DataFrame(rows, columns=["offset_deg", "yaw_deg", "volume", "footprint_area"])
    best = int(np.argmin(sweep["volume"].to_numpy()))
    return math.radians(sweep["yaw_deg"].iloc[best]), sweep


def fit_upright(vertices: np.ndarray, config: FitConfig | None = None) -> Fit:
    """Fit an upright box (rotation about +z) to (N, 3) vertices."""
    config = config or FitConfig()
    points = np.asarray(vertices, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 3:
        raise ValueError(f"fit_upright: need (N >= 3, 3) vertices, got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("fit_upright: vertices are not finite")
    n = len(points)
    points = _drop_outliers(points, config.robust_fraction)
    if config.tilt_sweep:
        return _fit_with_tilt(points, config, n)
    yaw, sweep = _yaw_for(points, config)
    box, area = _box_at(points, yaw, config.robust_fraction)
    return Fit(box, yaw, area, n, sweep)


def _fit_with_tilt(points: np.ndarray, config: FitConfig, n_vertices: int) -> Fit:
    """Tilt sweeps in the zx and yz planes around the upright fit, smallest volume wins."""

    base = replace(config, tilt_sweep=False)
    center = points.mean(axis=0)
    n_steps = int(round(config.tilt_range_deg / config.tilt_step_deg))
    angles = np.radians(np.arange(-n_steps, n_steps + 1) * config.tilt_step_deg)
    best = None
    for ax in angles:
        for ay in angles:
            tilt = Rotation.from_euler("xy", [ax, ay]).as_matrix()
            local = (points - center) @ tilt  # undo the tilt: level the object
            yaw, _ = _yaw_for(local, base)
            box, area = _box_at(local, yaw, config.robust_fraction)
            if best is None or box.volume < best[0].volume - 1e-15:
                best = (box, area, tilt, yaw)
    box, area, tilt, yaw = best
    world = Box3D(tilt @ box.center + center, box.size, tilt @ box.R)
    return Fit(world, yaw, area, n_vertices, None)
