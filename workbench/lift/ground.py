"""The ground plane of an RGB-D frame: the floor the objects stand on, fitted by RANSAC.

The geometric lifting (``lift.object_points``) removes the floor from a detection's points
and stands the box on it, so it needs the plane in the world frame. The RANSAC is written
here in numpy: Open3D's ``PointCloud.segment_plane`` runs its iterations on parallel threads,
and which of two near-equal planes wins depends on their timing (the same frame gave boxes
differing in the 4th decimal from run to run), while the workbench promises the same bytes
for the same input; it also finds the dominant plane, which in a corridor is often a wall.
Here every candidate is drawn from a seeded generator, only candidates within
``max_tilt_deg`` of horizontal are scored, and the lowest well-supported one is the floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench.camera import undistort_pixels
from workbench.structs import Camera


@dataclass(frozen=True)
class GroundPlane:
    """The plane {p : normal . p + offset = 0}, normal (3,) unit, pointing up; ``inliers``: the
    share of the fitted points within the RANSAC threshold; ``noise``: the RMS distance of the
    inliers below the plane (metres), the depth noise on the floor."""

    normal: np.ndarray
    offset: float
    inliers: float
    noise: float

    def height(self, points: np.ndarray) -> np.ndarray:
        """(N,) signed heights above the plane of (N, 3) world points."""
        return np.asarray(points, np.float64) @ self.normal + self.offset


def box_pixels(box: np.ndarray, width: int, height: int) -> tuple[slice, slice]:
    """Rows and columns of the pixels whose centres lie inside a box (x1, y1, x2, y2)."""
    u0 = max(int(math.ceil(box[0])), 0)
    v0 = max(int(math.ceil(box[1])), 0)
    u1 = min(int(math.floor(box[2])), width - 1)
    v1 = min(int(math.floor(box[3])), height - 1)
    return slice(v0, max(v1 + 1, v0)), slice(u0, max(u1 + 1, u0))


def depth_points(
    camera: Camera, depth: np.ndarray, stride: int = 1, rows=slice(None), cols=slice(None)
) -> tuple[np.ndarray, np.ndarray]:
    """World points of the measured depth pixels of an image region.

    Args:
        camera: the frame's camera (lens model and T_world_from_cam).
        depth: (H, W) metres, 0 where there is no measurement.
        stride: every stride-th row and column.
        rows, cols: the region (slices of the image).
    Returns:
        (N, 3) world points and (N, 2) their pixels (u, v).
    """
    depth = np.asarray(depth)
    r0, r1, _ = rows.indices(depth.shape[0])
    c0, c1, _ = cols.indices(depth.shape[1])
    v, u = np.mgrid[r0:r1:stride, c0:c1:stride]
    z = depth[v, u].astype(np.float64)
    keep = z > 0
    uv = np.column_stack([u[keep], v[keep]]).astype(np.float64)
    if not len(uv):
        return np.zeros((0, 3)), uv
    xy = undistort_pixels(camera, uv)
    cam = np.column_stack([xy * z[keep][:, None], z[keep]])
    T = camera.T_world_from_cam
    return cam @ T[:3, :3].T + T[:3, 3], uv


def fit_ground_plane(
    points: np.ndarray,
    threshold: float = 0.02,
    max_tilt_deg: float = 10.0,
    iterations: int = 300,
    min_inliers: float = 0.05,
    max_points: int = 20000,
    seed: int = 0,
) -> GroundPlane | None:
    """The floor among (N, 3) world points (+z up), or None when no near-horizontal plane
    holds ``min_inliers`` of them.

    ``iterations`` planes through random point triples (at most ``max_points`` points, drawn
    with ``seed``); those tilted more than ``max_tilt_deg`` are dropped; a candidate's
    support is its points within ``threshold`` metres. Of the candidates with at least half
    the best support, the lowest is the floor (a table top is above it, and so is the ceiling
    a corridor shows too), refined by least squares on its inliers and again on those within
    2.5 RMS of the refined plane (a wall's foot inside the band tilts the first fit).
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    n = len(pts)
    if n < 3:
        return None
    rng = np.random.default_rng(seed)
    if n > max_points:
        pts = pts[np.sort(rng.choice(n, max_points, replace=False))]
    triples = pts[rng.integers(0, len(pts), (iterations, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-12
    normals = normals[ok] / length[ok, None]
    normals *= np.where(normals[:, 2] < 0, -1.0, 1.0)[:, None]
    offsets = -np.einsum("ij,ij->i", normals, triples[ok, 0])
    level = normals[:, 2] >= math.cos(math.radians(max_tilt_deg))
    normals, offsets = normals[level], offsets[level]
    if not len(normals):
        return None
    support = np.zeros(len(normals), dtype=np.int64)
    for start in range(0, len(normals), 32):  # blocks of candidates: bounded memory
        d = pts @ normals[start : start + 32].T + offsets[start : start + 32]
        support[start : start + 32] = np.sum(np.abs(d) <= threshold, axis=0)
    if support.max() < min_inliers * len(pts):
        return None
    strong = np.flatnonzero(support >= max(0.5 * support.max(), min_inliers * len(pts)))
    centre = pts.mean(axis=0)
    heights = -(offsets[strong] + normals[strong, :2] @ centre[:2]) / normals[strong, 2]
    best = strong[int(np.argmin(heights))]
    normal, offset, band = normals[best], float(offsets[best]), threshold
    for _ in range(2):  # least squares on the inliers, then on those within 2.5 RMS of it
        on = pts[np.abs(pts @ normal + offset) <= band]
        if len(on) < 3:
            break
        mean = on.mean(axis=0)
        _, _, vt = np.linalg.svd(on - mean, full_matrices=False)
        normal = vt[2] if vt[2][2] > 0 else -vt[2]
        offset = -float(normal @ mean)
        band = min(threshold, 2.5 * float(np.sqrt(np.mean((on @ normal + offset) ** 2))))
    on = pts[np.abs(pts @ normal + offset) <= threshold]
    h = on @ normal + offset
    below = h[h < 0]
    noise = float(np.sqrt(np.mean(below**2))) if len(below) else 0.0
    return GroundPlane(normal, offset, len(on) / len(pts), noise)
