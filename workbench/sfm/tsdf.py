"""A mesh from posed RGB-D frames: Open3D's voxel block grid (Curless & Levoy's truncated
signed distance fusion on a hashed grid of voxel blocks, as KinectFusion and BundleFusion
use), then marching cubes. (Open3D 0.20's legacy ``ScalableTSDFVolume`` extracted no
surface at all from TUM fr1_rpy here, with float or 16-bit depth; the tensor API does.) This is what lets an RGB-D sequence without a reconstruction (TUM, a robot's
own recordings) go on to back-projection.

Nothing is written by hand but the undistortion: Open3D integrates pinhole images, so frames
with lens distortion are first remapped to the undistorted pinhole camera with the same K
(OpenCV's ``initUndistortRectifyMap``; depth with nearest-neighbour sampling, so no depth is
invented between a foreground and a background pixel).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from workbench.structs import Frame, Mesh
from workbench.transforms import is_rigid_transform


@dataclass(frozen=True)
class TsdfConfig:
    """TSDF fusion settings (metres): voxel size, truncation of the signed distance (a few
    voxels; Open3D's voxel block grid fixes it at 4 voxels, so only ``voxel_length`` is
    set), the farthest depth integrated, every ``frame_step``-th frame, and the weight a
    voxel must exceed to be meshed (each frame that sees a voxel adds 1: 0 meshes what one
    frame saw, 1 needs two frames, which drops one-frame noise and one-view surfaces)."""

    voxel_length: float = 0.01
    depth_trunc: float = 4.0
    frame_step: int = 1
    min_weight: float = 0.0
    undistort: bool = True

    def __post_init__(self) -> None:
        if not self.voxel_length > 0:
            raise ValueError(f"TsdfConfig.voxel_length must be > 0, got {self.voxel_length}")
        if self.min_weight < 0:
            raise ValueError(f"TsdfConfig.min_weight must be >= 0, got {self.min_weight}")
        if not self.depth_trunc > 0:
            raise ValueError(f"TsdfConfig.depth_trunc must be > 0, got {self.depth_trunc}")
        if self.frame_step < 1:
            raise ValueError(f"TsdfConfig.frame_step must be >= 1, got {self.frame_step}")
        if self.voxel_length * 4 > self.depth_trunc:
            # The signed distance is truncated at 4 voxels: voxels this large hold no surface
            # within the depth range, and the fusion would end with an empty mesh.
            raise ValueError(f"TsdfConfig.voxel_length (--voxel) {self.voxel_length:g} m must be at most a "
                             f"quarter of depth_trunc (--depth-trunc) {self.depth_trunc:g} m")  # fmt: skip


def _undistort_maps(camera):

    K = camera.intrinsics
    size = (K.width, K.height)
    return cv2.initUndistortRectifyMap(K.K, camera.distortion.coeffs, None, K.K, size, cv2.CV_32FC1)


def integrate_tsdf(
    frames: Iterable[Frame],
    rgbd: Callable[[Frame], tuple[np.ndarray | None, np.ndarray]],
    config: TsdfConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> Mesh:
    """Fuse posed depth frames into a triangle mesh.

    Args:
        frames: the frames; those not valid or without a rigid pose are skipped, and only
            every ``config.frame_step``-th of the rest is used.
        rgbd: frame -> (colour (H, W, 3) uint8 RGB or None, depth (H, W) float metres, 0 = no
            measurement); ``pipelines`` read them from the files.
        progress: called with 1 after each integrated frame.

    Returns:
        the mesh (vertices in the world frame, vertex colours when every frame has colour,
        no instance or class labels). Raises ValueError when no frame can be integrated or
        the volume holds no surface.
    """
    import open3d as o3d  # heavy: loaded on first use, so importing this module stays cheap
    import open3d.core as o3c  # heavy: loaded on first use, so importing this module stays cheap

    config = config or TsdfConfig()
    usable = [f for f in frames if f.valid and is_rigid_transform(f.camera.T_world_from_cam)]
    usable = usable[:: config.frame_step]
    if not usable:
        raise ValueError("TSDF fusion: no frame with a valid pose")
    first = rgbd(usable[0])
    with_color = first[0] is not None
    names, dtypes, channels = ("tsdf", "weight"), (o3c.float32, o3c.float32), (1, 1)
    if with_color:
        names, dtypes, channels = names + ("color",), dtypes + (o3c.float32,), channels + (3,)
    # 8^3 voxels a block; the block hash map grows as the surface does.
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=names, attr_dtypes=dtypes, attr_channels=channels,
        voxel_size=config.voxel_length, block_resolution=8, block_count=10000,
        device=o3c.Device("CPU:0"),
    )  # fmt: skip
    maps = {}
    for n, frame in enumerate(usable):
        color, depth = first if n == 0 else rgbd(frame)
        camera = frame.camera
        K = camera.intrinsics
        depth = np.asarray(depth, np.float32)
        if depth.shape != (K.height, K.width):
            raise ValueError(
                f"frame {frame.frame_id}: depth is {depth.shape[1]}x{depth.shape[0]}, the camera {K.width}x{K.height}"
            )
        if with_color and color is None:
            raise ValueError(f"frame {frame.frame_id}: no colour image (the first frame had one)")
        if config.undistort and not camera.distortion.is_zero:
            key = (K.K.tobytes(), camera.distortion)
            if key not in maps:
                maps[key] = _undistort_maps(camera)
            map_x, map_y = maps[key]
            depth = cv2.remap(depth, map_x, map_y, cv2.INTER_NEAREST)
            if with_color:
                color = cv2.remap(np.ascontiguousarray(color), map_x, map_y, cv2.INTER_LINEAR)
        depth = np.ascontiguousarray(np.where(np.isfinite(depth), depth, 0.0), np.float32)
        if not np.any((depth > 0) & (depth < config.depth_trunc)):  # nothing to fuse here
            if progress is not None:
                progress(1)
            continue
        intrinsic = o3c.Tensor(K.K, o3c.float64)
        extrinsic = o3c.Tensor(np.asarray(camera.T_cam_from_world, np.float64))
        depth_image = o3d.t.geometry.Image(o3c.Tensor(depth))
        blocks = grid.compute_unique_block_coordinates(
            depth_image, intrinsic, extrinsic, 1.0, config.depth_trunc
        )
        if with_color:
            color_image = o3d.t.geometry.Image(
                o3c.Tensor(np.ascontiguousarray(color, np.float32) / 255.0)
            )
            grid.integrate(
                blocks,
                depth_image,
                color_image,
                intrinsic,
                intrinsic,
                extrinsic,
                1.0,
                config.depth_trunc,
            )
        else:
            grid.integrate(blocks, depth_image, intrinsic, extrinsic, 1.0, config.depth_trunc)
        if progress is not None:
            progress(1)
    faces = np.zeros((0, 3), np.int64)
    if grid.hashmap().size() > 0:  # some frame had depth to fuse
        mesh = grid.extract_triangle_mesh(weight_threshold=config.min_weight)
        if "indices" in mesh.triangle:
            faces = mesh.triangle.indices.numpy().astype(np.int64)
    if not len(faces):
        raise ValueError(
            f"TSDF fusion of {len(usable)} frames gave no surface (depth all beyond "
            f"{config.depth_trunc} m or missing, or min_weight {config.min_weight} too high?)"
        )
    vertices = mesh.vertex.positions.numpy().astype(np.float64)
    colors = (
        np.clip(mesh.vertex.colors.numpy() * 255.0 + 0.5, 0, 255).astype(np.uint8)
        if with_color and "colors" in mesh.vertex
        else None
    )
    return Mesh(vertices, faces, vertex_colors=colors)
