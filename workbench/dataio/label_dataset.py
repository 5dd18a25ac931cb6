"""A label dataset on disk: one folder per scene with objects.parquet, frame_labels.parquet,
sweeps.parquet, coco.json (boxes + 9 keypoints), singleshotpose/NNNNNN.txt and manifest.json
(config, input hash, counts per reason, versions, and the SHA-256 of every file), written
atomically as an owned output (``dataio.atomic``) and read back.

The skip rule lives here too: a scene's labels are kept ("skipped (unchanged)") only when
the manifest names the same input hash, config hash and workbench version and every file it
lists is intact.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.atomic import MARKER, atomic_directory, output_kind
from workbench.dataio.errors import DataFormatError, read_json
from workbench.dataio.scene_folder import read_parquet

MANIFEST_FORMAT = "workbench-labels/1"
TABLES = ("objects", "frame_labels", "sweeps")


def hash_file(path: Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def hash_inputs(scene_dir: Path) -> str:
    """SHA-256 over the scene folder's input files (everything but truth/), names and bytes.

    The walk does not leave the folder: symbolic links are followed only where they resolve
    inside it (read_scene refuses frames whose images lie elsewhere), so every file a label
    result depends on is hashed and nothing outside the scene is read."""
    scene_dir = Path(scene_dir)
    base = scene_dir.resolve()
    digest = hashlib.sha256()
    files = []
    for folder, dirs, names in os.walk(scene_dir):
        rel_folder = Path(folder).relative_to(scene_dir)
        if rel_folder.parts[:1] == ("truth",):
            dirs[:] = []
            continue
        dirs.sort()
        files += [rel_folder / name for name in names]
    for rel in sorted(files, key=str):
        path = scene_dir / rel
        real = path.resolve()
        if base not in real.parents or not real.is_file():
            continue
        digest.update(str(rel).encode())
        digest.update(hash_file(real).encode())
    return digest.hexdigest()


def output_hashes(folder: Path) -> dict[str, str]:
    """{relative path: SHA-256} of every file in an output folder (the marker excluded)."""
    hashes = {}
    for path in sorted(Path(folder).rglob("*")):
        if path.is_file() and path.name != MARKER:
            hashes[path.relative_to(folder).as_posix()] = hash_file(path)
    return hashes


def outputs_intact(folder: Path, hashes: dict) -> bool:
    """True when every file listed in ``hashes`` exists in ``folder`` with that hash."""
    if not isinstance(hashes, dict) or not hashes:
        return False
    for rel, expected in hashes.items():
        path = Path(folder) / str(rel)
        if ".." in Path(str(rel)).parts or not path.is_file() or hash_file(path) != expected:
            return False
    return True


def config_hash(config_dict: dict) -> str:
    """SHA-256 of a config dict (keys sorted)."""
    return hashlib.sha256(json.dumps(config_dict, sort_keys=True, default=str).encode()).hexdigest()


def package_versions() -> dict[str, str]:
    """The versions of python and the packages a label result depends on (recorded in the
    manifest)."""
    versions = {"python": platform.python_version()}
    for name in (
        "workbench",
        "numpy",
        "pandas",
        "pyarrow",
        "open3d",
        "opencv-python-headless",
        "scipy",
        "torch",
        "kornia",
        "safetensors",
    ):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def write_label_dataset(
    out_dir: str | Path,
    tables: dict[str, pd.DataFrame],
    coco: dict,
    singleshotpose: dict[int, list[str]],
    manifest: dict,
    inputs=(),
) -> Path:
    """Write one scene's labels to ``out_dir``: ``tables`` (objects, frame_labels, sweeps),
    the COCO dict, singleshotpose lines per frame id, and ``manifest`` completed with the
    format tag and the SHA-256 of every file. Replaced atomically, and only when it is a
    label output the workbench wrote; it may neither hold nor lie inside ``inputs``."""
    with atomic_directory(out_dir, "labels", inputs) as tmp:
        for name in TABLES:
            tables[name].to_parquet(tmp / f"{name}.parquet", index=False)
        (tmp / "coco.json").write_text(json.dumps(coco))
        ssp = tmp / "singleshotpose"
        ssp.mkdir()
        for frame_id, lines in singleshotpose.items():
            (ssp / f"{frame_id:06d}.txt").write_text("\n".join(lines) + "\n")
        manifest = {"format": MANIFEST_FORMAT, **manifest, "files": output_hashes(tmp)}
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2, default=str) + "\n")
    return Path(out_dir)


@dataclass(frozen=True)
class LabelDataset:
    """One scene's label folder read back."""

    objects: pd.DataFrame
    frame_labels: pd.DataFrame
    sweeps: pd.DataFrame
    manifest: dict


def read_label_dataset(folder: str | Path) -> LabelDataset:
    """Read a folder ``write_label_dataset`` wrote (refused when it is not one)."""
    folder = Path(folder)
    if output_kind(folder) != "labels":
        raise DataFormatError(folder, "not a label dataset of the workbench (no marker)")
    manifest = read_json(folder / "manifest.json")
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        raise DataFormatError(
            folder / "manifest.json", f"not a {MANIFEST_FORMAT} manifest", key="format"
        )
    tables = {name: read_parquet(folder / f"{name}.parquet") for name in TABLES}
    for name, columns in KEPT_FINITE.items():
        _check_kept_finite(folder / f"{name}.parquet", tables[name], columns)
    return LabelDataset(**tables, manifest=manifest)


# What a kept label must have as finite numbers (a model trains on them): the 9 projected
# points and the 2D box of a frame label, the box of an object.
KEPT_FINITE = {
    "frame_labels": [*(f"{a}{k}" for k in range(9) for a in "uv"), "x1", "y1", "x2", "y2"],
    "objects": ["cx", "cy", "cz", "sx", "sy", "sz", "yaw"],
}


def _check_kept_finite(path: Path, table: pd.DataFrame, columns: list[str]) -> None:
    """DataFormatError naming the column and the first row of a kept label whose value in
    ``columns`` is missing or not finite."""
    missing = [c for c in [*columns, "kept"] if c not in table.columns]
    if missing:
        raise DataFormatError(path, f"missing columns {missing}")
    kept = table[table["kept"].astype(bool)]
    for column in columns:
        values = pd.to_numeric(kept[column], errors="coerce").to_numpy(float)
        bad = ~np.isfinite(values)
        if bad.any():
            row = kept.iloc[int(np.flatnonzero(bad)[0])]
            where = ", ".join(
                f"{k} {row[k]}" for k in ("frame_id", "object_id") if k in kept.columns
            )
            raise DataFormatError(path, f"{column} of a kept label ({where}) is {values[bad][0]}, expected a finite number", key=column)  # fmt: skip


def read_manifest(folder: str | Path) -> dict | None:
    """The manifest of a label folder of ours, or None (absent, damaged, someone else's)."""
    folder = Path(folder)
    if output_kind(folder) != "labels":
        return None
    try:
        manifest = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError, RecursionError):
        return None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        return None
    return manifest


def unchanged(folder: str | Path, input_hash: str, config_hash_: str) -> dict | None:
    """The manifest when the labels in ``folder`` can be kept as they are: same input hash,
    config hash and workbench version, every listed output file intact. Else None."""
    manifest = read_manifest(folder)
    if manifest is None:
        return None
    if (
        manifest.get("input_hash") != input_hash
        or manifest.get("config_hash") != config_hash_
        or manifest.get("versions", {}).get("workbench") != package_versions()["workbench"]
    ):
        return None
    return manifest if outputs_intact(Path(folder), manifest.get("files")) else None
