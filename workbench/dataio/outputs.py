"""The workflows' output folders: tables as parquet and summary.json, written atomically as
owned outputs (``dataio.atomic``: replaced only when the workbench wrote them, never inside
an input) and read back by a typed reader that refuses any other folder.

    write_worksite(out, {"model": ..., "tracks": ..., ...}, summary, inputs=[scene_dir])
    read_worksite(out).tables["model"], read_worksite(out).summary

One shape for every workflow: the worksite (model, tracks, events, lifted, evaluation), the
localisation (keypoints, poses, objects) and mono3d (boxes, states, evaluation).
``dataio.backprojection`` and ``dataio.reconstruction`` hold the two outputs with more than
tables (the faces of view boxes, a scene folder).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from workbench.dataio.atomic import atomic_directory, output_kind
from workbench.dataio.errors import DataFormatError, read_json
from workbench.dataio.scene_folder import read_parquet
from workbench.dataio.summary_json import summary_text

# The tables of each output kind, in the order they are written; a table given as None
# (an evaluation without truth) is left out.
OUTPUT_TABLES = {
    "worksite": ("model", "tracks", "events", "lifted", "evaluation"),
    "localisation": ("keypoints", "poses", "objects"),
    "mono3d": ("boxes", "states", "evaluation"),
}


@dataclass(frozen=True)
class OutputFolder:
    """An output folder read back: its kind, its tables by name, and summary.json."""

    kind: str
    tables: dict[str, pd.DataFrame]
    summary: dict


def write_output_folder(
    out_dir: str | Path,
    kind: str,
    tables: dict[str, pd.DataFrame | None],
    summary: dict,
    inputs=(),
) -> Path:
    """Write ``tables`` (names of ``OUTPUT_TABLES[kind]``) and summary.json into ``out_dir``,
    atomically. Raises ValueError for a table name the kind does not have."""
    names = OUTPUT_TABLES[kind]
    unknown = sorted(set(tables) - set(names))
    if unknown:
        raise ValueError(f"{kind} output: no tables named {unknown} (has {list(names)})")
    with atomic_directory(Path(out_dir), kind, inputs) as tmp:
        for name in names:
            table = tables.get(name)
            if table is not None:
                table.to_parquet(tmp / f"{name}.parquet", index=False)
        (tmp / "summary.json").write_text(summary_text(summary))
    return Path(out_dir)


def read_output_folder(folder: str | Path, kind: str) -> OutputFolder:
    """Read a folder ``write_output_folder`` wrote as ``kind`` (DataFormatError otherwise)."""
    folder = Path(folder)
    found = output_kind(folder)
    if found != kind:
        what = f"a {found} output" if found else "not a workbench output"
        raise DataFormatError(folder, f"{what}, expected a {kind} output of the workbench")
    tables = {
        name: read_parquet(folder / f"{name}.parquet")
        for name in OUTPUT_TABLES[kind]
        if (folder / f"{name}.parquet").is_file()
    }
    summary = read_json(folder / "summary.json")
    if not isinstance(summary, dict):
        raise DataFormatError(folder / "summary.json", "expected a JSON object")
    return OutputFolder(kind, tables, summary)


def write_worksite(out_dir, tables: dict, summary: dict, inputs=()) -> Path:
    """OUT/model, tracks, events, lifted, evaluation (with truth) .parquet and summary.json
    (kind "worksite")."""
    return write_output_folder(out_dir, "worksite", tables, summary, inputs)


def read_worksite(folder) -> OutputFolder:
    """A worksite output folder read back."""
    return read_output_folder(folder, "worksite")


def write_localisation(out_dir, tables: dict, summary: dict, inputs=()) -> Path:
    """OUT/keypoints, poses, objects .parquet and summary.json (kind "localisation")."""
    return write_output_folder(out_dir, "localisation", tables, summary, inputs)


def read_localisation(folder) -> OutputFolder:
    """A localisation output folder read back."""
    return read_output_folder(folder, "localisation")


def write_mono3d(out_dir, tables: dict, summary: dict, inputs=()) -> Path:
    """OUT/boxes, states, evaluation (with truth) .parquet and summary.json (kind
    "mono3d")."""
    return write_output_folder(out_dir, "mono3d", tables, summary, inputs)


def read_mono3d(folder) -> OutputFolder:
    """A mono3d output folder read back."""
    return read_output_folder(folder, "mono3d")
