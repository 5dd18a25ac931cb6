"""Lidar scans beside a scene folder: lidar/index.parquet (frame_id, timestamp, path,
T_world_from_lidar as 16 floats) and one lidar/NNNNNN.npz per scan holding ``points``
(k, 3) float32 in the lidar frame (x forward, y left, z up) and, for generated scenes,
``truth_instance`` (k,) int32 (the object each point hit; truth, for evaluation only).

npz files are read with ``allow_pickle=False``: a scan is arrays, never objects.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.checks import confined_path
from workbench.dataio.errors import DataFormatError
from workbench.dataio.scene_folder import read_parquet

INDEX = "lidar/index.parquet"
INDEX_COLUMNS = ("frame_id", "timestamp", "path", "T_world_from_lidar")
# The median range of a scan's points (metres, from the sensor) that a lidar can give: the
# longest-range automotive and maritime lidars reach a few hundred metres and none measures
# its own housing; outside this, the points are in another unit (millimetres, kilometres).
PLAUSIBLE_MEDIAN_RANGE = (0.1, 2000.0)


@dataclass(frozen=True)
class Scan:
    """One scan: points (k, 3) in the lidar frame, its pose, and the truth ids (or None)."""

    frame_id: int
    timestamp: float
    points: np.ndarray
    T_world_from_lidar: np.ndarray
    truth_instance: np.ndarray | None = None

    def points_world(self) -> np.ndarray:
        """(k, 3) the points in the world frame."""
        return self.points @ self.T_world_from_lidar[:3, :3].T + self.T_world_from_lidar[:3, 3]


def write_scan(folder: Path, frame_id: int, points: np.ndarray, truth_instance=None) -> str:
    """Write lidar/<frame_id:06d>.npz under ``folder``; returns its relative path."""
    rel = f"lidar/{frame_id:06d}.npz"
    (folder / rel).parent.mkdir(parents=True, exist_ok=True)
    arrays = {"points": np.asarray(points, np.float32).reshape(-1, 3)}
    if truth_instance is not None:
        arrays["truth_instance"] = np.asarray(truth_instance, np.int32).reshape(-1)
    with open(folder / rel, "wb") as f:
        np.savez_compressed(f, **arrays)
    return rel


def write_scan_index(folder: Path, scans) -> None:
    """lidar/index.parquet from (frame_id, timestamp, relative path, T_world_from_lidar)."""
    (folder / INDEX).parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(
        {
            "frame_id": [int(s[0]) for s in scans],
            "timestamp": [float(s[1]) for s in scans],
            "path": [s[2] for s in scans],
            "T_world_from_lidar": [np.asarray(s[3], float).reshape(16).tolist() for s in scans],
        }
    ).to_parquet(folder / INDEX, index=False)


def read_scan_index(scene_dir: str | Path) -> pd.DataFrame | None:
    """The scene's lidar index (INDEX_COLUMNS), or None when it has no lidar."""
    scene_dir = Path(scene_dir)
    path = confined_path(scene_dir, INDEX, scene_dir / INDEX)
    if not path.is_file():
        return None
    table = read_parquet(path)
    for column in INDEX_COLUMNS:
        if column not in table.columns:
            raise DataFormatError(path, "missing column", key=column)
    for row, values in enumerate(table["T_world_from_lidar"]):
        T = np.asarray(values, dtype=np.float64)
        if T.size != 16 or not np.all(np.isfinite(T)):
            raise DataFormatError(path, f"row {row}: T_world_from_lidar needs 16 finite values", key="T_world_from_lidar")  # fmt: skip
    return table


def read_scan(scene_dir: str | Path, row) -> Scan:
    """The scan of one index row (a row of ``read_scan_index``)."""
    scene_dir = Path(scene_dir)
    index = scene_dir / INDEX
    path = confined_path(scene_dir, str(row["path"]), index, key="path")
    try:
        with np.load(path, allow_pickle=False) as data:
            points = np.asarray(data["points"], dtype=np.float64)
            truth = np.asarray(data["truth_instance"]) if "truth_instance" in data else None
    except (OSError, ValueError, KeyError) as err:
        raise DataFormatError(path, f"cannot read lidar scan: {err}") from err
    if points.ndim != 2 or points.shape[1] != 3:
        raise DataFormatError(path, f"points must be (k, 3), got {points.shape}", key="points")
    if not np.all(np.isfinite(points)):
        raise DataFormatError(path, "points are not finite", key="points")
    if len(points):
        median = float(np.median(np.linalg.norm(points, axis=1)))
        low, high = PLAUSIBLE_MEDIAN_RANGE
        if not low <= median <= high:
            unit = "millimetres" if median > high else "kilometres"
            raise DataFormatError(path, f"the points' median range is {median:g} m; a lidar measures {low:g}-{high:g} m "
                                  f"(are the points in {unit}?)", key="points")  # fmt: skip
    if truth is not None and truth.shape != (len(points),):
        raise DataFormatError(path, "truth_instance does not match the points", key="truth_instance")  # fmt: skip
    T = np.asarray(row["T_world_from_lidar"], dtype=np.float64).reshape(4, 4)
    return Scan(int(row["frame_id"]), float(row["timestamp"]), points, T, truth)
