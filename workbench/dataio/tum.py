"""TUM RGB-D sequences: rgb.txt, depth.txt, groundtruth.txt associated by timestamp.

Colour and depth are paired as TUM's associate.py does (greedy on the smallest time
difference, each stamp used once, |dt| < max_difference). Each colour frame's pose is the
ground truth interpolated at its timestamp (linear in translation, slerp in rotation) from
the two mocap samples around it; a frame with no samples within ``max_pose_gap`` on both
sides is kept but marked invalid.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation, Slerp

from workbench.dataio.checks import confined_path
from workbench.dataio.errors import DataFormatError
from workbench.dataio.frame_images import SIXTEEN_BIT_MODES, image_size
from workbench.dataio.textfiles import expect_fields, parse_floats, read_lines
from workbench.structs import Camera, Distortion, Frame, Intrinsics, Scene
from workbench.transforms import pose_from_Rt

# TUM's published calibrations (https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats).
TUM_CAMERAS = {
    "freiburg1": (Intrinsics(517.3, 516.5, 318.6, 255.3, 640, 480), Distortion(0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "freiburg2": (Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480), Distortion(0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "freiburg3": (Intrinsics(535.4, 539.2, 320.1, 247.6, 640, 480), Distortion()),
    "ros_default": (Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480), Distortion()),
}  # fmt: skip
TUM_DEPTH_SCALE = 5000.0


def read_file_list(path: str | Path) -> pd.DataFrame:
    """rgb.txt / depth.txt -> DataFrame(timestamp, path, line); each path must stay inside
    the sequence folder (the file's own folder)."""
    path = Path(path)
    rows = []
    for line, fields in read_lines(path):
        expect_fields(path, line, fields, (2,), "TUM file list entry")
        stamp = parse_floats(path, line, fields[:1], "timestamp", finite=True)[0]
        confined_path(path.parent, fields[1], path, line=line)
        rows.append((stamp, fields[1], line))
    return pd.DataFrame(rows, columns=["timestamp", "path", "line"])


def read_trajectory(path: str | Path) -> pd.DataFrame:
    """groundtruth.txt (timestamp tx ty tz qx qy qz qw) -> DataFrame with those columns."""
    path = Path(path)
    rows = []
    for line, fields in read_lines(path):
        expect_fields(path, line, fields, (8,), "TUM pose (timestamp tx ty tz qx qy qz qw)")
        values = parse_floats(path, line, fields, "pose")
        if not np.all(np.isfinite(values)):
            raise DataFormatError(path, "pose has non-finite values", line=line)
        norm = float(np.linalg.norm(values[4:]))
        if abs(norm - 1.0) > 1e-2:
            raise DataFormatError(
                path, f"quaternion norm {norm:.4f} is not 1 (not a rotation)", line=line
            )
        rows.append(values)
    table = pd.DataFrame(rows, columns=["timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"])
    if not table["timestamp"].is_monotonic_increasing:
        raise DataFormatError(path, "timestamps are not increasing")
    return table


def associate(
    first: np.ndarray, second: np.ndarray, max_difference: float = 0.02, offset: float = 0.0
):
    """Greedy one-to-one association of two timestamp lists, as TUM's associate.py.

    Returns (i, j) index pairs sorted by i.
    """
    first = np.asarray(first, np.float64)
    second = np.asarray(second, np.float64) + offset
    pairs = []
    # Candidates within max_difference of each first stamp (second is sorted in TUM files).
    order = np.argsort(second, kind="stable")
    sorted_second = second[order]
    for i, stamp in enumerate(first):
        lo = np.searchsorted(sorted_second, stamp - max_difference, side="left")
        hi = np.searchsorted(sorted_second, stamp + max_difference, side="right")
        for k in range(lo, hi):
            diff = abs(stamp - sorted_second[k])
            if diff < max_difference:
                pairs.append((diff, i, int(order[k])))
    pairs.sort()
    used_first, used_second, matches = set(), set(), []
    for _, i, j in pairs:
        if i in used_first or j in used_second:
            continue
        used_first.add(i)
        used_second.add(j)
        matches.append((i, j))
    return sorted(matches)


def interpolate_poses(trajectory: pd.DataFrame, stamps: np.ndarray, max_gap: float = 0.05):
    """(N,) stamps -> (N, 4, 4) T_world_from_cam and (N,) bool valid."""
    t = trajectory["timestamp"].to_numpy()
    stamps = np.asarray(stamps, np.float64)
    poses = np.full((len(stamps), 4, 4), np.nan)
    valid = np.zeros(len(stamps), dtype=bool)
    if len(t) < 2:
        return poses, valid
    rotations = Rotation.from_quat(trajectory[["qx", "qy", "qz", "qw"]].to_numpy())
    slerp = Slerp(t, rotations)
    translations = trajectory[["tx", "ty", "tz"]].to_numpy()
    idx = np.searchsorted(t, stamps, side="right")
    for n, (stamp, k) in enumerate(zip(stamps, idx, strict=True)):
        if k == 0 or k == len(t):
            continue
        before, after = t[k - 1], t[k]
        if stamp - before > max_gap or after - stamp > max_gap:
            continue
        w = (stamp - before) / (after - before)
        translation = (1 - w) * translations[k - 1] + w * translations[k]
        poses[n] = pose_from_Rt(slerp([stamp]).as_matrix()[0], translation)
        valid[n] = True
    return poses, valid


def read_tum_rgbd(
    sequence_dir: str | Path,
    camera: str | tuple[Intrinsics, Distortion] | None = None,
    max_difference: float = 0.02,
    max_pose_gap: float = 0.05,
    only_existing_images: bool = False,
) -> Scene:
    """Read a TUM RGB-D sequence folder into a Scene (no mesh).

    ``camera`` names an entry of TUM_CAMERAS or gives (Intrinsics, Distortion); by default it
    is picked from the folder name (freiburg1/2/3), else ROS' default. With
    ``only_existing_images`` frames whose colour or depth file is absent are left out (for
    partial copies of a sequence).
    """
    root = Path(sequence_dir)
    if not root.is_dir():
        raise DataFormatError(root, "sequence folder not found")
    if camera is None:
        name = root.name.replace("_", "")
        camera = next(
            (
                k
                for k in ("freiburg1", "freiburg2", "freiburg3")
                if k in name or f"fr{k[-1]}" in name
            ),
            "ros_default",
        )
    intrinsics, distortion = TUM_CAMERAS[camera] if isinstance(camera, str) else camera
    rgb = read_file_list(root / "rgb.txt")
    depth = read_file_list(root / "depth.txt")
    trajectory = read_trajectory(root / "groundtruth.txt")
    pairs = associate(rgb["timestamp"].to_numpy(), depth["timestamp"].to_numpy(), max_difference)
    if only_existing_images:
        pairs = [
            (i, j) for i, j in pairs
            if (root / rgb["path"].iloc[i]).is_file() and (root / depth["path"].iloc[j]).is_file()
        ]  # fmt: skip
    stamps = rgb["timestamp"].to_numpy()[[i for i, _ in pairs]] if pairs else np.zeros(0)
    poses, valid = interpolate_poses(trajectory, stamps, max_pose_gap)
    frames = []
    for n, (i, j) in enumerate(pairs):
        depth_file = root / depth["path"].iloc[j]
        if depth_file.is_file():
            # An 8-bit depth (a preview, a converted copy) would import and then be refused by
            # every reader of the scene; TUM's depth is 16-bit, 5000 per metre.
            mode = image_size(depth_file)[2]
            if mode not in SIXTEEN_BIT_MODES:
                raise DataFormatError(depth_file, f"depth image must be a 16-bit single-channel PNG ({TUM_DEPTH_SCALE:g} per metre), got mode {mode}")  # fmt: skip
        frames.append(
            Frame(
                frame_id=n,
                camera=Camera(intrinsics, distortion, poses[n]),
                timestamp=float(rgb["timestamp"].iloc[i]),
                color_path=str(rgb["path"].iloc[i]),
                depth_path=str(depth["path"].iloc[j]),
                valid=bool(valid[n]),
            )
        )
    return Scene(
        name=root.name,
        mesh=None,
        frames=tuple(frames),
        up_axis="+z",
        source=f"tum_rgbd:{root}",
        depth_scale=TUM_DEPTH_SCALE,
        root=root,
    )
