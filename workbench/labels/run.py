"""Labelling many scenes: one worker process per scene behind a small executor interface
(anything with ``map(fn, items) -> iterator`` can take its place, e.g. a distributed
engine), re-runs skipped when inputs and config are unchanged, a summary table at the end.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import pandas as pd

from workbench.dataio.atomic import check_output_dir, output_kind
from workbench.dataio.errors import OutputError
from workbench.dataio.names import safe_component
from workbench.labels.export import (
    MANIFEST_FORMAT,
    config_hash,
    hash_inputs,
    outputs_intact,
    package_versions,
    write_label_dataset,
)
from workbench.labels.pipeline import LabelConfig, label_scene


class Executor(Protocol):
    def map(self, fn: Callable, items: Iterable) -> Iterator: ...


class SerialExecutor:
    def map(self, fn, items):
        return map(fn, items)


@dataclass
class ProcessExecutor:
    workers: int = 2

    def map(self, fn, items):
        items = list(items)
        if self.workers <= 1 or len(items) <= 1:
            yield from map(fn, items)
            return
        with ProcessPoolExecutor(max_workers=self.workers) as pool:
            yield from pool.map(fn, items)


@dataclass(frozen=True)
class SceneJob:
    scene_dir: str
    out_dir: str  # the scene's own output folder (dataset / safe name)
    config: dict
    progress: bool = False
    force: bool = False
    inputs: tuple[str, ...] = ()  # every scene folder of the run (no output may touch one)


def skip_reason(target: Path, input_hash: str, config_hash_: str) -> str | None:
    """Why an existing output can be kept as it is ("skipped (unchanged)"), or None when the
    scene must be labelled: the manifest must be ours, name the same inputs, config and
    workbench version, and every output file it lists must exist with its recorded hash."""
    if output_kind(target) != "labels":
        return None
    try:
        manifest = json.loads((target / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError, RecursionError):
        return None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        return None
    if (
        manifest.get("input_hash") != input_hash
        or manifest.get("config_hash") != config_hash_
        or manifest.get("versions", {}).get("workbench") != package_versions()["workbench"]
    ):
        return None
    if not outputs_intact(target, manifest.get("files")):
        return None
    return "skipped (unchanged)"


def label_one(job: SceneJob) -> dict:
    """Label one scene folder into its output folder; returns its summary row."""
    from workbench.dataio.scene_folder import read_scene

    scene_dir = Path(job.scene_dir)
    target = Path(job.out_dir)
    scene = read_scene(scene_dir)
    input_hash = hash_inputs(scene_dir)
    if not job.force:
        status = skip_reason(target, input_hash, config_hash(job.config))
        if status:
            return {
                **_summary(json.loads((target / "manifest.json").read_text())),
                "status": status,
            }
    result = label_scene(scene, LabelConfig.from_dict(job.config), progress=job.progress)
    write_label_dataset(target, scene, result, job.config, input_hash, job.inputs or (scene_dir,))
    return {**_summary(json.loads((target / "manifest.json").read_text())), "status": "labelled"}


def _summary(manifest: dict) -> dict:
    row = {
        "scene": manifest["scene"],
        "objects": manifest["n_objects"],
        "objects_kept": manifest["n_objects_kept"],
        "labels_kept": manifest["n_labels_kept"],
    }
    row.update({f"n_{k}": v for k, v in manifest["counts"].items() if k != "kept"})
    return row


def plan_outputs(scene_dirs: list[Path], out_dir: Path) -> list[Path]:
    """The output folder of each scene (``out_dir / safe name``), all checked before anything
    is written: scene names made single safe path components, no two scenes (nor one scene
    given twice) mapping to one folder, ``out_dir`` neither inside nor holding a scene, and
    every existing target a label output of the workbench."""
    from workbench.dataio.scene_folder import read_scene_name

    out_dir = Path(out_dir)
    scene_dirs = [Path(d) for d in scene_dirs]
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(out_dir, "--out exists and is not a folder")
    if output_kind(out_dir) is not None:
        raise OutputError(
            out_dir,
            "--out is itself a workbench output (a scene or a label folder); give the dataset "
            "folder that holds one sub-folder per scene",
        )
    seen_inputs: dict[Path, Path] = {}
    for scene_dir in scene_dirs:
        real = scene_dir.resolve()
        if real in seen_inputs:
            raise OutputError(scene_dir, f"scene folder given twice ({seen_inputs[real]})")
        seen_inputs[real] = scene_dir
        out_real = out_dir.resolve()
        if out_real == real or real in out_real.parents:
            raise OutputError(out_dir, f"--out lies inside the input scene {scene_dir}")
        if out_real in real.parents:
            raise OutputError(
                out_dir,
                f"--out contains an input of this run ({scene_dir}); keep scenes and labels "
                "in separate folders",
            )
    targets, owners = [], {}
    for scene_dir in scene_dirs:
        meta_path = scene_dir / "scene.json"
        folder = safe_component(read_scene_name(scene_dir), meta_path, "name")
        key = folder.casefold()
        if key in owners:
            raise OutputError(
                out_dir / folder,
                f"scenes {owners[key]} and {scene_dir} both map to this output folder "
                "(same scene name); rename one in its scene.json",
            )
        owners[key] = scene_dir
        target = out_dir / folder
        check_output_dir(target, "labels", scene_dirs)
        targets.append(target)
    return targets


def label_scenes(
    scene_dirs: list[Path], out_dir: Path, config: LabelConfig | None = None, executor: Executor | None = None,
    progress: bool = True, force: bool = False,
) -> pd.DataFrame:  # fmt: skip
    """Label every scene into ``out_dir/<scene name>``; returns the summary table (one row
    per scene). Every output folder is checked (``plan_outputs``) before any scene runs."""
    config = config or LabelConfig()
    config_dict = json.loads(json.dumps(config.to_dict(), default=list))
    targets = plan_outputs(list(scene_dirs), Path(out_dir))
    executor = executor or ProcessExecutor(workers=min(2, len(scene_dirs)))
    inputs = tuple(str(d) for d in scene_dirs)
    jobs = [
        SceneJob(str(d), str(t), config_dict, progress and len(scene_dirs) == 1, force, inputs)
        for d, t in zip(scene_dirs, targets, strict=True)
    ]
    rows = []
    iterator = executor.map(label_one, jobs)
    if progress and len(jobs) > 1:
        from tqdm import tqdm

        iterator = tqdm(iterator, total=len(jobs), desc="scenes", unit="scene")
    for row in iterator:
        rows.append(row)
    table = pd.DataFrame(rows)
    counts = [c for c in table.columns if c.startswith("n_")]
    table[counts] = table[counts].fillna(0).astype(int)
    return table[[c for c in table.columns if c != "status"] + ["status"]]
