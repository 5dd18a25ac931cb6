"""How much of an object a frame sees, measured two ways (both kept in the labels):

(a) ``visible_fraction_mask``, the localisation thesis' test: project the object's mesh
    vertices and count those landing inside the image on pixels whose instance id is the
    object's (fraction over the vertices inside the image);
(b) ``visible_fraction_depth``, a depth test like BOP's visib_fract: cast the object's
    silhouette alone, including the part outside the image, and count the silhouette pixels
    inside the image where the frame's depth is not in front of the object by more than a
    tolerance (15 mm as BOP), or has no measurement (BOP 2019's rule), over all silhouette
    pixels. Large silhouettes are sampled on a regular pixel grid of at most ``max_rays``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from workbench.camera import project, undistort_pixels
from workbench.render import raycasting_scene, single_threaded_blas
from workbench.structs import Camera


def visible_fraction_mask(
    camera: Camera, vertices: np.ndarray, instance_mask: np.ndarray, object_id: int
) -> float:
    """Fraction of the vertices inside the image that land on the object's own pixels."""
    uv, valid = project(camera, vertices)
    H, W = instance_mask.shape
    pix = np.round(uv[valid]).astype(np.int64)
    inside = (pix[:, 0] >= 0) & (pix[:, 0] < W) & (pix[:, 1] >= 0) & (pix[:, 1] < H)
    if not inside.any():
        return math.nan
    pix = pix[inside]
    return float(np.mean(instance_mask[pix[:, 1], pix[:, 0]] == object_id))


class SilhouetteCaster:
    """Ray casts against one object's triangles alone (an Open3D RaycastingScene)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.scene = raycasting_scene(np.asarray(vertices), np.asarray(faces))

    def depth_at(self, camera: Camera, uv: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N,) z depth of the object's first hit (inf = miss)."""
        import open3d as o3d  # heavy: loaded on first use, so importing this module stays cheap

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # pixels past a lens' fold: no ray
            xy = undistort_pixels(camera, uv)
        ok = np.all(np.isfinite(xy), axis=1)
        T = camera.T_world_from_cam
        d_cam = np.concatenate([xy[ok], np.ones((ok.sum(), 1))], axis=1)
        rays = np.empty((ok.sum(), 6), np.float32)
        rays[:, :3] = T[:3, 3]
        with single_threaded_blas():
            rays[:, 3:] = d_cam @ T[:3, :3].T
        t = np.full(len(uv), np.inf, np.float32)
        if len(rays):
            t[ok] = self.scene.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
        return t


def silhouette_grid(
    box_uv: np.ndarray, width: int, height: int, max_rays: int, max_extent: float = 3.0
) -> np.ndarray:
    """Pixel centres covering a projected box's bounding rectangle (beyond the image too,
    up to ``max_extent`` image sizes), on a grid coarse enough for at most ``max_rays``."""
    x1, y1 = np.floor(box_uv.min(axis=0))
    x2, y2 = np.ceil(box_uv.max(axis=0))
    x1, x2 = max(x1, -max_extent * width), min(x2, (1 + max_extent) * width)
    y1, y2 = max(y1, -max_extent * height), min(y2, (1 + max_extent) * height)
    area = max((x2 - x1 + 1) * (y2 - y1 + 1), 1.0)
    stride = max(1, int(math.ceil(math.sqrt(area / max_rays))))
    us = np.arange(x1, x2 + 1, stride)
    vs = np.arange(y1, y2 + 1, stride)
    U, V = np.meshgrid(us, vs)
    return np.column_stack([U.ravel(), V.ravel()])


def visible_fraction_depth(
    caster: SilhouetteCaster,
    camera: Camera,
    box_uv: np.ndarray,
    frame_depth: np.ndarray,
    tolerance: float = 0.015,
    max_rays: int = 20000,
) -> tuple[float, int]:
    """(visible fraction, silhouette samples). ``box_uv``: the object's projected box corners
    (only valid ones); ``frame_depth`` (H, W) metres with 0 = no measurement."""
    H, W = frame_depth.shape
    grid = silhouette_grid(box_uv, W, H, max_rays)
    z = caster.depth_at(camera, grid)
    hit = np.isfinite(z)
    n = int(hit.sum())
    if n == 0:
        return math.nan, 0
    pix = grid[hit].astype(np.int64)
    z = z[hit]
    inside = (pix[:, 0] >= 0) & (pix[:, 0] < W) & (pix[:, 1] >= 0) & (pix[:, 1] < H)
    scene = np.zeros(n, np.float32)
    scene[inside] = frame_depth[pix[inside, 1], pix[inside, 0]]
    visible = inside & ((scene == 0) | (z <= scene + tolerance))
    return float(visible.sum() / n), n
