"""TUM fr1_rpy without a reconstruction: its depth frames fused into a mesh (``import tum
--mesh tsdf``) predict a frame they were not fused from. Mocap poses and the other frames'
depth are the reference, not the mesh itself.

Cost: about 3 s on one test worker."""

from dataclasses import replace

import numpy as np

from workbench.cli import main
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_depth
from workbench.dataio.scene_folder import read_scene
from workbench.dataio.tum import read_tum_rgbd
from workbench.pipelines.rgbd import mesh_from_depth
from workbench.render import Renderer
from workbench.sfm.tsdf import TsdfConfig


def test_fused_mesh_predicts_a_held_out_depth_frame(shared_data):
    scene = read_tum_rgbd(shared_data / "tum_fr1_rpy", only_existing_images=True)
    held_out = scene.frames[len(scene.frames) // 2]
    others = replace(scene, frames=tuple(f for f in scene.frames if f is not held_out))
    mesh = mesh_from_depth(others, TsdfConfig(voxel_length=0.01)).mesh
    rendered = Renderer.from_mesh(mesh).render(held_out.camera, with_rgb=False).depth
    measured = read_depth(frame_image_path(scene, held_out, "depth"), scene.depth_scale)
    both = (rendered > 0) & (measured > 0)
    assert both.mean() > 0.5  # the mesh covers most of the held-out view
    error = np.abs(rendered[both] - measured[both])
    # Kinect-class depth noise at 1-2 m is about 1-3 cm; the mocap poses add a little.
    assert np.median(error) < 0.03, np.median(error)


def test_import_tum_with_a_tsdf_mesh_gives_a_scene_back_projection_can_use(shared_data, tmp_path):
    out = tmp_path / "fr1_rpy"
    argv = [
        "import",
        "tum",
        str(shared_data / "tum_fr1_rpy"),
        "--out",
        str(out),
        "--mesh",
        "tsdf",
        "--voxel",
        "0.02",
        "--quiet",
    ]
    assert main(argv) == 0
    scene = read_scene(out)
    assert scene.mesh is not None and scene.mesh.n_faces > 1000
    assert len(scene.frames) == 8 and all(f.depth_path for f in scene.frames)
    assert (
        main(["import", "colmap", str(tmp_path), "--out", str(tmp_path / "x"), "--mesh", "tsdf"])
        == 2
    )
