"""TUM RGB-D freiburg1_rpy on the real files in ../shared/data.

Cost: under 1 s on one test worker."""

import numpy as np

from workbench.dataio.images import read_depth
from workbench.dataio.textfiles import read_lines
from workbench.dataio.tum import read_trajectory, read_tum_rgbd
from workbench.transforms import is_rigid_transform, pose_from_tum


def test_tum_poses_parse_and_associate_with_listed_frames(shared_data):
    root = shared_data / "tum_fr1_rpy"
    trajectory = read_trajectory(root / "groundtruth.txt")
    assert len(trajectory) > 2000
    scene = read_tum_rgbd(root, only_existing_images=True)
    assert scene.frames and scene.frames[0].camera.intrinsics.fx == 517.3
    listed = [f for _, f in read_lines(root / "associations_staged_subset.txt")]
    assert [(f.color_path, f.depth_path) for f in scene.frames] == [
        (row[1], row[3]) for row in listed
    ]
    for frame in scene.frames:
        assert frame.valid and is_rigid_transform(frame.camera.T_world_from_cam)
        # The interpolated pose lies between the mocap samples around the frame (10 ms apart).
        t = trajectory["timestamp"].to_numpy()
        k = np.searchsorted(t, frame.timestamp)
        before = pose_from_tum(trajectory.iloc[k - 1, 1:].to_numpy(float))
        assert np.linalg.norm(frame.camera.T_world_from_cam[:3, 3] - before[:3, 3]) < 0.01
        depth = read_depth(root / frame.depth_path, scene.depth_scale)
        assert depth.shape == (480, 480 * 4 // 3) and 0.3 < np.median(depth[depth > 0]) < 5.0


def test_tum_full_association_matches_reference_file(shared_data):
    root = shared_data / "tum_fr1_rpy"
    scene = read_tum_rgbd(root)
    reference = [(row[1], row[3]) for _, row in read_lines(root / "rgbd_assoc.txt")]
    ours = {(f.color_path, f.depth_path) for f in scene.frames}
    # The repository's association file was made with TUM's associate.py.
    assert len(set(reference) & ours) >= 0.99 * len(reference)
