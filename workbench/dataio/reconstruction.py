"""The reconstruction output: a scene folder (the registered images as frames, the mesh)
with ``reconstruction/points.parquet`` (the sparse points, with the reason for each one left
out of the mesh), ``reconstruction/images.parquet`` (one row per input image: registered or
why not) and ``reconstruction/report.json``, written atomically as an owned scene folder and
read back."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.atomic import atomic_directory
from workbench.dataio.errors import DataFormatError, read_json
from workbench.dataio.images import write_color
from workbench.dataio.scene_folder import read_parquet, read_scene, write_scene_files
from workbench.dataio.summary_json import summary_text
from workbench.structs import Scene


def write_reconstruction(
    out_dir: str | Path,
    scene: Scene,
    images: list[np.ndarray],
    points: pd.DataFrame,
    image_table: pd.DataFrame,
    report: dict,
    inputs=(),
) -> Path:
    """Write the scene folder (``out_dir`` replaced only when the workbench wrote it) with
    the registered frames' images (``images[frame_id]``, (H, W, 3) uint8 RGB), the points
    and images tables and the report."""
    out_dir = Path(out_dir)
    with atomic_directory(out_dir, "scene", inputs) as tmp:
        (tmp / "frames" / "color").mkdir(parents=True)
        for frame in scene.frames:
            write_color(tmp / frame.color_path, images[frame.frame_id])
        write_scene_files(tmp, scene)
        folder = tmp / "reconstruction"
        folder.mkdir()
        points.to_parquet(folder / "points.parquet", index=False)
        image_table.to_parquet(folder / "images.parquet", index=False)
        (folder / "report.json").write_text(summary_text(report))
    return out_dir


@dataclass(frozen=True, eq=False)
class ReconstructionOutput:
    """A reconstruction folder read back: the scene, the sparse points, the per-image table
    and the report."""

    scene: Scene
    points: pd.DataFrame
    images: pd.DataFrame
    report: dict


def read_reconstruction(folder: str | Path) -> ReconstructionOutput:
    """Read a folder ``write_reconstruction`` wrote (DataFormatError when the scene folder
    has no reconstruction/ beside it)."""
    folder = Path(folder)
    scene = read_scene(folder)
    sub = folder / "reconstruction"
    if not (sub / "report.json").is_file():
        raise DataFormatError(folder, "a scene folder without reconstruction/report.json")
    report = read_json(sub / "report.json")
    if not isinstance(report, dict):
        raise DataFormatError(sub / "report.json", "expected a JSON object")
    return ReconstructionOutput(
        scene, read_parquet(sub / "points.parquet"), read_parquet(sub / "images.parquet"), report
    )
