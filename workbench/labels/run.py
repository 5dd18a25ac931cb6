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

from workbench.labels.export import config_hash, hash_inputs, write_label_dataset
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
    out_dir: str
    config: dict
    progress: bool = False
    force: bool = False


def label_one(job: SceneJob) -> dict:
    """Label one scene folder into out_dir/<scene name>; returns its summary row."""
    from workbench.dataio.scene_folder import read_scene

    scene_dir = Path(job.scene_dir)
    input_hash = hash_inputs(scene_dir)
    scene = read_scene(scene_dir)
    target = Path(job.out_dir) / scene.name
    manifest_path = target / "manifest.json"
    if not job.force and manifest_path.exists():
        manifest = json.loads(manifest_path.read_text())
        if manifest.get("input_hash") == input_hash and manifest.get("config_hash") == config_hash(
            job.config
        ):
            return {**_summary(manifest), "status": "skipped (unchanged)"}
    result = label_scene(scene, LabelConfig.from_dict(job.config), progress=job.progress)
    write_label_dataset(target, scene, result, job.config, input_hash)
    return {**_summary(json.loads(manifest_path.read_text())), "status": "labelled"}


def _summary(manifest: dict) -> dict:
    row = {
        "scene": manifest["scene"],
        "objects": manifest["n_objects"],
        "objects_kept": manifest["n_objects_kept"],
        "labels_kept": manifest["n_labels_kept"],
    }
    row.update({f"n_{k}": v for k, v in manifest["counts"].items() if k != "kept"})
    return row


def label_scenes(
    scene_dirs: list[Path], out_dir: Path, config: LabelConfig | None = None, executor: Executor | None = None,
    progress: bool = True, force: bool = False,
) -> pd.DataFrame:  # fmt: skip
    """Label every scene; returns the summary table (one row per scene)."""
    config = config or LabelConfig()
    config_dict = json.loads(json.dumps(config.to_dict(), default=list))
    executor = executor or ProcessExecutor(workers=min(2, len(scene_dirs)))
    jobs = [
        SceneJob(str(d), str(out_dir), config_dict, progress and len(scene_dirs) == 1, force)
        for d in scene_dirs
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
