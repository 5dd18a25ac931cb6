"""Generated scenes' extra truth, beside ``truth/objects.parquet``: the true camera poses
(``truth/poses.parquet``, when the stored poses drift, as the worksite's odometry) and the
per-frame boxes of moving objects (``truth/tracks.parquet``). Used only for training targets
and evaluation, never by the stages themselves."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.box_table import boxes_to_table
from workbench.dataio.checks import confined_path
from workbench.dataio.errors import DataFormatError
from workbench.dataio.scene_folder import read_parquet
from workbench.structs import Box3D, Scene

TRACK_COLUMNS = ("frame_id", "object_id", "class", "cx", "cy", "cz", "sx", "sy", "sz", "yaw")


def _truth_file(scene_dir: Path, name: str) -> Path | None:
    rel = f"truth/{name}"
    path = confined_path(scene_dir, rel, scene_dir / rel)
    return path if path.is_file() else None


def read_truth_poses(scene_dir: str | Path) -> dict[int, np.ndarray] | None:
    """frame_id -> true T_world_from_cam (4, 4), or None when the scene has no
    truth/poses.parquet."""
    scene_dir = Path(scene_dir)
    path = _truth_file(scene_dir, "poses.parquet")
    if path is None:
        return None
    table = read_parquet(path)
    for column in ("frame_id", "T_world_from_cam"):
        if column not in table.columns:
            raise DataFormatError(path, "missing column", key=column)
    poses = {}
    for row, (frame_id, values) in enumerate(
        zip(table["frame_id"], table["T_world_from_cam"], strict=True)
    ):
        T = np.asarray(values, dtype=np.float64)
        if T.size != 16 or not np.all(np.isfinite(T)):
            raise DataFormatError(path, f"row {row}: T_world_from_cam needs 16 finite values", key="T_world_from_cam")  # fmt: skip
        poses[int(frame_id)] = T.reshape(4, 4)
    return poses


def read_truth_tracks(scene_dir: str | Path) -> pd.DataFrame | None:
    """Per frame, the true upright boxes of moving objects (TRACK_COLUMNS), or None when the
    scene has no truth/tracks.parquet."""
    scene_dir = Path(scene_dir)
    path = _truth_file(scene_dir, "tracks.parquet")
    if path is None:
        return None
    table = read_parquet(path)
    if not len(table):
        return pd.DataFrame(columns=list(TRACK_COLUMNS))
    for column in TRACK_COLUMNS:
        if column not in table.columns:
            raise DataFormatError(path, "missing column", key=column)
    values = table[["cx", "cy", "cz", "sx", "sy", "sz", "yaw"]].to_numpy(float)
    if not np.all(np.isfinite(values)):
        raise DataFormatError(path, "box values are not finite")
    return table[list(TRACK_COLUMNS)].reset_index(drop=True)


def with_moving_objects(scene: Scene) -> Scene:
    """The scene with its moving objects (truth/tracks.parquet: people) added to the truth
    table at their first frame's box, so that truth boxes from the instance masks (the
    oracle, detector training and evaluation) include them; evaluations of static objects
    leave them out again. The scene itself when it has no such file."""
    if scene.root is None or scene.truth is None:
        return scene
    tracks = read_truth_tracks(scene.root)
    if tracks is None or not len(tracks):
        return scene
    first = tracks.sort_values("frame_id", kind="stable").groupby("object_id", sort=True).head(1)
    first = first[~first["object_id"].isin(scene.truth["object_id"])]
    boxes = [Box3D.from_upright([r.cx, r.cy, r.cz], [r.sx, r.sy, r.sz], r.yaw) for r in first.itertuples(index=False)]  # fmt: skip
    extra = boxes_to_table(boxes, scene.name, first["object_id"].tolist(), first["class"].tolist())
    return replace(scene, truth=pd.concat([scene.truth, extra], ignore_index=True))
