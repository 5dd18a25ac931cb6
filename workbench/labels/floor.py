"""The floor under the labelled objects, and boxes extended down to it.

A reconstruction loses what the camera saw badly: the thin legs of chairs and tables go
first, from the floor up (ScanNet's meshes do this, and the recipe's ``thin_legs``
degradation imitates it). A box fitted to the remaining vertices then floats above the
floor, and its four bottom corners are projected too high in every frame, by tens of
pixels at a few metres. Furniture stands on the floor, so for the classes that do
(``ClassSpec.on_floor``) the label stage moves the box's bottom face down to the floor
under the box's footprint centre (``extend_to_floor``), and keeps the gap it closed in the
objects table (``floor_gap_m``).

The floor (``fit_floor``): the reconstruction's faces that belong to no object and face up
(within ``max_tilt_deg`` of the scene's up axis), least-squares plane z = a x + b y + c
through their vertices in the levelled frame, refitted once without the vertices farther
than ``inlier_m`` from it, and the lowest such set: faces that face up above the floor
(a shelf of the room's structure) are dropped by keeping those within ``band_m`` of the
lowest up-facing background face's median height. A scene without up-facing background
faces has no floor, and its boxes are left as fitted.

Written by hand: a plane through a few thousand labelled, already-selected vertices is a
3 x 3 least-squares solve, deterministic, where Open3D's RANSAC ``segment_plane`` would
look for the largest plane (often a wall) at random.

Shapes: vertices (N, 3) in the levelled frame (up +z), faces (F, 3) indices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench.boxes import Box3D


@dataclass(frozen=True)
class FloorConfig:
    """How the floor is found: up-facing faces within ``max_tilt_deg`` of up, within
    ``band_m`` of the lowest ones, the plane refitted without vertices farther than
    ``inlier_m``; and a box is extended only when its bottom lies at least ``min_gap_m``
    and at most ``max_gap_m`` above the floor (a higher object is not standing on it)."""

    max_tilt_deg: float = 10.0
    band_m: float = 0.3
    inlier_m: float = 0.03
    min_gap_m: float = 0.01
    max_gap_m: float = 1.2

    def __post_init__(self) -> None:
        if not 0 < self.max_tilt_deg < 90:
            raise ValueError(f"FloorConfig.max_tilt_deg must lie in (0, 90), got {self.max_tilt_deg}")  # fmt: skip
        if not (self.band_m > 0 and self.inlier_m > 0):
            raise ValueError("FloorConfig: band_m and inlier_m must be > 0")
        if not 0 <= self.min_gap_m < self.max_gap_m:
            raise ValueError("FloorConfig: need 0 <= min_gap_m < max_gap_m")


@dataclass(frozen=True)
class Floor:
    """The plane z = a x + b y + c in the levelled frame and how many vertices support it."""

    a: float
    b: float
    c: float
    n_vertices: int

    def height(self, x: float, y: float) -> float:
        """The floor's z under (x, y)."""
        return self.a * x + self.b * y + self.c


def _plane(points: np.ndarray) -> np.ndarray:
    design = np.column_stack([points[:, 0], points[:, 1], np.ones(len(points))])
    return np.linalg.lstsq(design, points[:, 2], rcond=None)[0]


def fit_floor(vertices: np.ndarray, faces: np.ndarray, background: np.ndarray,
              config: FloorConfig | None = None) -> Floor | None:  # fmt: skip
    """The floor plane from the (F, 3) faces whose three vertices are all ``background``
    ((N,) bool: belonging to no object) and face up; None when there are fewer than three
    such vertices."""
    config = config or FloorConfig()
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return None
    faces = faces[np.asarray(background, bool)[faces].all(axis=1)]
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    lengths = np.linalg.norm(normals, axis=1)
    up = normals[:, 2] > lengths * math.cos(math.radians(config.max_tilt_deg))
    if not up.any():
        return None
    heights = (a[up, 2] + b[up, 2] + c[up, 2]) / 3
    lowest = np.median(heights[heights <= heights.min() + config.band_m])
    chosen = faces[up][np.abs(heights - lowest) <= config.band_m]
    points = vertices[np.unique(chosen)]
    if len(points) < 3:
        return None
    coefficients = _plane(points)
    residual = np.abs(points @ np.array([coefficients[0], coefficients[1], 0.0]) + coefficients[2] - points[:, 2])  # fmt: skip
    inliers = points[residual <= config.inlier_m]
    if len(inliers) >= 3:
        coefficients, points = _plane(inliers), inliers
    return Floor(
        float(coefficients[0]), float(coefficients[1]), float(coefficients[2]), len(points)
    )


def extend_to_floor(box: Box3D, floor: Floor, config: FloorConfig | None = None) -> tuple[Box3D, float]:  # fmt: skip
    """An upright box (levelled frame) with its bottom moved down to the floor under its
    centre, and the gap closed (metres; 0 when the bottom is already within ``min_gap_m``
    of the floor, below it, or more than ``max_gap_m`` above it: then the box is returned
    as it is)."""
    config = config or FloorConfig()
    if not box.is_upright():
        raise ValueError("extend_to_floor takes an upright box")
    bottom = float(box.center[2] - box.size[2] / 2)
    top = float(box.center[2] + box.size[2] / 2)
    floor_z = floor.height(float(box.center[0]), float(box.center[1]))
    gap = bottom - floor_z
    if not config.min_gap_m <= gap <= config.max_gap_m:
        return box, 0.0
    center = np.array([box.center[0], box.center[1], (floor_z + top) / 2])
    size = np.array([box.size[0], box.size[1], top - floor_z])
    return Box3D(center, size, box.R), gap
