"""Reconstruction of Middlebury's temple (16 views on a ring, true K, R, t): two-view
relative poses next to COLMAP's two-view geometry on the same matches, and the pycolmap
backend's cameras after a similarity alignment.

Cost: about 6 s on one test worker."""

import json

import numpy as np
import pytest

from workbench.cli import main
from workbench.dataio.camera_file import camera_json_text
from workbench.dataio.images import read_color
from workbench.dataio.middlebury import read_middlebury_cameras
from workbench.dataio.scene_folder import read_scene
from workbench.evaluate.poses import (
    aligned_pose_errors,
    relative_camera_pose,
    relative_pose_error,
)
from workbench.sfm.colmap import colmap_two_view
from workbench.sfm.two_view import reconstruct_two_view, triangulate

pytestmark = pytest.mark.realdata
# Neighbouring views on the ring (views 2-3 and 5-6 are 54 and 122 degrees apart; 1 and 11
# are the same viewpoint): see the data set's README.
PAIRS = [(8, 9), (12, 13), (6, 7), (1, 2), (7, 8), (9, 10), (15, 16), (10, 11)]


@pytest.fixture(scope="module")
def temple(shared_data):
    folder = shared_data / "middlebury_templeSR"
    return folder, read_middlebury_cameras(folder / "templeSR_par.txt")


def test_two_view_relative_poses_against_the_truth_and_colmap(temple):
    folder, cameras = temple
    ours, colmap = [], []
    for i, j in PAIRS:
        a, b = cameras.iloc[i - 1], cameras.iloc[j - 1]
        truth = relative_camera_pose(a.camera.T_world_from_cam, b.camera.T_world_from_cam)
        result = reconstruct_two_view(
            read_color(folder / a["name"]), read_color(folder / b["name"]), a.camera, b.camera
        )
        ours.append(relative_pose_error(result.T_cam2_from_cam1, truth))
        uv1 = result.keypoints1[result.matches[:, 0]]
        uv2 = result.keypoints2[result.matches[:, 1]]
        colmap.append(relative_pose_error(colmap_two_view(uv1, uv2, a.camera, b.camera)[0], truth))
        # the inlier matches, triangulated with the true poses, lie on the temple: inside
        # its tight bounding box (README_original_middlebury.txt), give or take 5 mm
        kept = result.kept
        points = triangulate(kept[["u1", "v1"]].to_numpy(), kept[["u2", "v2"]].to_numpy(),
                             a.camera, b.camera, truth)  # fmt: skip
        T = a.camera.T_world_from_cam
        world = points @ T[:3, :3].T + T[:3, 3]
        low = np.array([-0.073568, 0.021728, -0.012445])
        high = np.array([0.028855, 0.181892, 0.062736])
        inside = np.all((world > low - 0.005) & (world < high + 0.005), axis=1)
        assert inside.mean() > 0.95, (i, j)
    ours, colmap = np.array(ours), np.array(colmap)
    assert ours[:, 0].max() < 2.5 and ours[:, 1].max() < 3.0
    # no worse than COLMAP's own estimator on the same matches
    assert np.median(ours[:, 0]) <= np.median(colmap[:, 0]) + 0.25


def test_many_views_through_pycolmap_recover_the_ring(temple, tmp_path, capsys):
    folder, cameras = temple
    camera = tmp_path / "camera.json"
    camera.write_text(camera_json_text(cameras.camera[0]))
    out, record = tmp_path / "temple", tmp_path / "temple.rrd"
    images = [str(folder / name) for name in cameras["name"]]
    code = main(["reconstruct", *images, "--camera", str(camera), "--backend", "pycolmap",
                 "--out", str(out), "--record", str(record), "--quiet"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    scene = read_scene(out)
    report = json.loads((out / "reconstruction" / "report.json").read_text())
    assert len(scene.frames) + len(report["unregistered"]) == 16
    assert len(scene.frames) >= 12 and scene.mesh.n_faces > 500
    np.testing.assert_allclose(scene.frames[0].camera.T_world_from_cam, np.eye(4), atol=1e-12)
    names = cameras["name"].tolist()
    estimated = np.array([f.camera.T_world_from_cam for f in scene.frames])
    truth = np.array([cameras.camera[f.frame_id].T_world_from_cam for f in scene.frames])
    assert all(names[f.frame_id] for f in scene.frames)
    errors = aligned_pose_errors(estimated, truth)
    size = np.linalg.norm(np.ptp(truth[:, :3, 3], axis=0))
    assert np.median(errors["position"]) / size < 0.01
    assert np.median(errors["rotation_deg"]) < 1.0
    assert record.stat().st_size > 10_000
