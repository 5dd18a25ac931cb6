"""The back-projection output folder: view_boxes.parquet, objects.parquet, the evaluation
tables (map_2d, map_reprojected, map_reprojected_visible, ap_3d .parquet) and summary.json,
written atomically as an owned output (``dataio.atomic``) and read back."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.atomic import atomic_directory, output_kind
from workbench.dataio.errors import DataFormatError, read_json
from workbench.dataio.scene_folder import read_parquet
from workbench.dataio.summary_json import summary_text

TABLES = ("view_boxes", "objects", "map_2d", "map_reprojected", "map_reprojected_visible", "ap_3d")


def write_backprojection(
    out_dir: str | Path,
    view_boxes: pd.DataFrame,
    objects: pd.DataFrame,
    summary: dict,
    evaluation: dict | None = None,
    inputs=(),
) -> Path:
    """Write the tables and summary.json into ``out_dir``, atomically; an existing ``out_dir``
    is replaced only when it is a back-projection output of the workbench, and it may
    neither hold nor lie inside any of ``inputs``. ``evaluation``: name -> table (other
    values, such as the counts already in the summary, are not written)."""
    with atomic_directory(Path(out_dir), "backprojection", inputs) as tmp:
        vb = view_boxes.copy()
        vb["faces"] = [np.asarray(f, np.int64).tolist() for f in vb["faces"]]
        vb.to_parquet(tmp / "view_boxes.parquet", index=False)
        objects.to_parquet(tmp / "objects.parquet", index=False)
        for name, table in (evaluation or {}).items():
            if isinstance(table, pd.DataFrame):
                table.to_parquet(tmp / f"{name}.parquet", index=False)
        (tmp / "summary.json").write_text(summary_text(summary))
    return Path(out_dir)


@dataclass(frozen=True)
class BackprojectionOutput:
    """A back-projection folder read back: its tables by name, and summary.json."""

    tables: dict[str, pd.DataFrame]
    summary: dict


def read_backprojection(folder: str | Path) -> BackprojectionOutput:
    """Read a folder ``write_backprojection`` wrote (refused when it is not one)."""
    folder = Path(folder)
    if output_kind(folder) != "backprojection":
        raise DataFormatError(folder, "not a back-projection output of the workbench")
    tables = {
        name: read_parquet(folder / f"{name}.parquet")
        for name in TABLES
        if (folder / f"{name}.parquet").is_file()
    }
    summary = read_json(folder / "summary.json")
    if not isinstance(summary, dict):
        raise DataFormatError(folder / "summary.json", "expected a JSON object")
    return BackprojectionOutput(tables, summary)
