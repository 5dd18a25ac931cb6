"""Accumulation across a track's frames: the object points of all its detections fused (in
the world frame, thinned to one point per ``voxel``), and the box fitted to them.

One depth image sees an object's near side; the frames of a track see it from the
positions the robot drove through, so the fused points hold more of its surface and the
box (``lift.object_points.upright_box``) needs less of the class prior. The hidden share of
each box axis is taken over all the views, so an axis that one view saw across is taken as
measured.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from workbench.lift.ground import GroundPlane
from workbench.lift.object_points import PointLiftConfig, upright_box
from workbench.lift.size_priors import ClassSize
from workbench.structs import Box3D


@dataclass
class FusedPoints:
    """One object's fused points: (N, 3) world points (one per voxel), the camera centres
    (V, 3) that saw them, the floor's height noise and ground plane (normal, offset) of each
    view."""

    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    origins: list = field(default_factory=list)
    z_noise: list = field(default_factory=list)
    planes: list = field(default_factory=list)

    def add(self, points: np.ndarray, origin: np.ndarray, z_noise: float, ground: GroundPlane | None, voxel: float) -> None:  # fmt: skip
        """One detection's points (M, 3), seen from ``origin`` (3,)."""
        merged = np.vstack([self.points, np.asarray(points, np.float64).reshape(-1, 3)])
        self.points = thin(merged, voxel)
        self.origins.append(np.asarray(origin, np.float64).reshape(3))
        self.z_noise.append(float(z_noise))
        if ground is not None:
            self.planes.append(np.append(ground.normal, ground.offset))

    def absorb(self, other: FusedPoints, voxel: float) -> None:
        """Another track's points (a track merged into the same model object)."""
        self.points = thin(np.vstack([self.points, other.points]), voxel)
        self.origins += other.origins
        self.z_noise += other.z_noise
        self.planes += other.planes

    def ground(self) -> GroundPlane | None:
        """The median of the views' ground planes (one floor seen many times)."""
        if not self.planes:
            return None
        plane = np.median(np.stack(self.planes), axis=0)
        normal = plane[:3] / np.linalg.norm(plane[:3])
        return GroundPlane(normal, float(plane[3] / np.linalg.norm(plane[:3])), float("nan"), float(np.median(self.z_noise)))  # fmt: skip

    def box(self, prior: ClassSize | None, config: PointLiftConfig) -> Box3D | None:
        """The upright box of the fused points (None with fewer than ``config.min_points``)."""
        if len(self.points) < config.min_points:
            return None
        noise = float(np.median(self.z_noise)) if self.z_noise else 0.0
        return upright_box(self.points, np.stack(self.origins), self.ground(), prior, config, noise)


def thin(points: np.ndarray, voxel: float) -> np.ndarray:
    """(N, 3) points -> one per occupied voxel of side ``voxel`` (the voxel's first point in
    input order), sorted by voxel: the set of occupied voxels does not depend on the order
    the detections were added."""
    if len(points) == 0 or voxel <= 0:
        return points
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[first]
