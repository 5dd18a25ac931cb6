"""TSDF fusion (sfm.tsdf) against generator truth: the depth frames of a recipe scene, fused,
give a surface on the true mesh; bad settings and frames are clear errors.

Cost: about 2 s on one test worker."""

from dataclasses import replace

import numpy as np
import pytest

import data_recipes
from workbench.camera import in_image, project
from workbench.dataio.frame_images import read_frame_images
from workbench.dataio.scene_folder import read_scene
from workbench.pipelines.rgbd import mesh_from_depth
from workbench.sfm.tsdf import TsdfConfig, integrate_tsdf


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return read_scene(
        data_recipes.run(
            "indoor_rooms", tmp_path_factory.mktemp("tsdf") / "room", preset="tiny", progress=False
        )
    )


def distances_to(mesh, points):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)),
        o3d.core.Tensor(mesh.faces.astype(np.uint32)),
    )
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def test_fused_surface_lies_on_the_true_mesh(room):
    fused = mesh_from_depth(room, TsdfConfig(voxel_length=0.02)).mesh
    assert fused.n_faces > 1000 and fused.vertex_colors is not None
    assert fused.instance_id is None  # fusion knows no objects
    d = distances_to(room.mesh, fused.vertices)
    # The recipe's depth has noise and holes; marching cubes puts vertices within a voxel.
    assert np.median(d) < 0.02 and np.percentile(d, 90) < 0.05
    # ... and it covers what the cameras saw: true vertices that some frame's depth sees
    # (projected inside the image, within 2 cm of the depth there) are near the fused surface.
    seen = np.zeros(room.mesh.n_vertices, bool)
    for frame in room.frames:
        depth = read_frame_images(room, frame)[0]
        uv, valid = project(frame.camera, room.mesh.vertices)
        inside = valid & in_image(np.where(valid[:, None], uv, -1), depth.shape[1], depth.shape[0])
        z = (
            room.mesh.vertices @ frame.camera.T_cam_from_world[:3, :3].T
            + frame.camera.T_cam_from_world[:3, 3]
        )[:, 2]
        col, row = (
            np.rint(uv[inside])
            .astype(int)
            .T.clip([[0], [0]], [[depth.shape[1] - 1], [depth.shape[0] - 1]])
        )
        seen[np.flatnonzero(inside)[np.abs(depth[row, col] - z[inside]) < 0.02]] = True
    assert seen.sum() > 1000
    near = distances_to(fused, room.mesh.vertices[seen]) < 0.05
    assert near.mean() > 0.95, near.mean()
    # min_weight 1 keeps only voxels two frames saw: most once-seen surface goes.
    strict = mesh_from_depth(room, TsdfConfig(voxel_length=0.02, min_weight=1.0)).mesh
    assert (distances_to(strict, room.mesh.vertices[seen]) < 0.05).mean() < near.mean()


def test_fusion_without_colour_and_errors(room):
    frames = [f for f in room.frames if f.valid]
    mesh = integrate_tsdf(
        frames, lambda f: (None, read_frame_images(room, f)[0]), TsdfConfig(voxel_length=0.03)
    )
    assert mesh.vertex_colors is None and mesh.n_faces > 100
    with pytest.raises(ValueError, match="no frame with a valid pose"):
        integrate_tsdf([replace(f, valid=False) for f in frames], lambda f: (None, None))
    with pytest.raises(ValueError, match="depth is 3x2"):
        integrate_tsdf(frames[:1], lambda f: (None, np.ones((2, 3))))
    with pytest.raises(ValueError, match="gave no surface"):
        integrate_tsdf(
            frames[:1], lambda f: (None, np.zeros((240, 320))), TsdfConfig(voxel_length=0.05)
        )
    for bad, message in (({"voxel_length": 0}, "voxel_length"), ({"frame_step": 0}, "frame_step"),
                         ({"min_weight": -1}, "min_weight"), ({"depth_trunc": 0}, "depth_trunc"),
                         ({"voxel_length": 1e6}, r"voxel_length \(--voxel\) 1e\+06 m must be at most a quarter of depth_trunc")):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            TsdfConfig(**bad)
    with pytest.raises(ValueError, match="no depth frames"):
        mesh_from_depth(replace(room, frames=tuple(replace(f, depth_path="") for f in room.frames)))
