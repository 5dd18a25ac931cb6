"""Labelling many scenes: scene folders in, one label folder per scene out
(``dataio.label_dataset``), each scene a task of an executor (``workbench.executors``).

Before any scene runs, every output folder is checked (``plan_outputs``): names made safe,
no two scenes on one folder, no output touching an input, no folder of the user's replaced.
A scene whose inputs, config and workbench version are unchanged, and whose outputs are
intact, is skipped.

    result = run(LabelConfig(), [Path("scenes/room0")], Path("labels"))
    result.summary      # one row per scene: objects, labels kept, counts per reason, status
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from workbench.dataio.atomic import check_output_dir, output_kind
from workbench.dataio.errors import OutputError
from workbench.dataio.frame_images import first_depth_checked, read_frame_images
from workbench.dataio.label_dataset import (
    config_hash,
    hash_inputs,
    package_versions,
    read_label_dataset,
    read_manifest,
    unchanged,
    write_label_dataset,
)
from workbench.dataio.names import safe_component
from workbench.dataio.scene_folder import read_frame_count, read_scene, read_scene_name
from workbench.executors import Executor, ProcessExecutor, SerialExecutor
from workbench.labels.export import coco_dict, singleshotpose_lines
from workbench.labels.pipeline import LabelConfig, LabelResult, label_scene
from workbench.pipelines.progress import Progress, progress_or_quiet
from workbench.structs import Scene


@dataclass(frozen=True)
class SceneJob:
    """One scene's task: its folder, its output folder, the config as a dict, and the run's flags."""

    scene_dir: str
    out_dir: str  # the scene's own output folder (dataset / safe name)
    config: dict
    progress: bool = False
    force: bool = False
    inputs: tuple[str, ...] = ()  # every scene folder of the run (no output may touch one)
    frames_done: object = None  # a queue that gets 1 per labelled frame (the driver's bar)


@dataclass(frozen=True)
class LabelRunResult:
    """What ``run`` returns: the summary table (one row per scene) and each scene's folder."""

    summary: pd.DataFrame
    folders: tuple[Path, ...]


def label_scene_folder(
    scene: Scene, config: LabelConfig, progress: bool = False, on_frame=None
) -> LabelResult:
    """``label_scene`` with the frames' depth and instance images read from the folder."""
    return label_scene(
        scene, config, lambda frame: read_frame_images(scene, frame), progress, on_frame
    )


def write_labels(
    target: Path, scene: Scene, result: LabelResult, config_dict: dict, input_hash: str, inputs=()
) -> Path:
    """One scene's labels as a label folder (``dataio.label_dataset``)."""
    classes = list(scene.classes) or sorted(result.objects["class"].unique())
    manifest = {
        "scene": scene.name,
        "scene_dir": str(scene.root),
        "config": config_dict,
        "config_hash": config_hash(config_dict),
        "input_hash": input_hash,
        "counts": result.counts(),
        "n_objects": int(len(result.objects)),
        "n_objects_kept": int(result.objects["kept"].sum()),
        "n_labels_kept": int(result.frame_labels["kept"].sum()),
        "classes": classes,
        "versions": package_versions(),
    }
    tables = {
        "objects": result.objects,
        "frame_labels": result.frame_labels,
        "sweeps": result.sweeps,
    }
    return write_label_dataset(
        target,
        tables,
        coco_dict(scene, result.frame_labels, classes, image_names_from(target, scene)),
        singleshotpose_lines(result.frame_labels, scene, classes),
        manifest,
        list(inputs) or ([scene.root] if scene.root is not None else []),
    )


def image_names_from(folder: Path, scene: Scene):
    """frame -> its colour image's path relative to ``folder`` (the label folder), so that
    COCO's ``file_name`` opens from where coco.json lies (pycocotools, FiftyOne with the
    labels folder as data path); scene and labels moved together stay valid."""
    base = Path(folder).resolve()
    root = Path(scene.root).resolve() if scene.root is not None else None

    def name(frame) -> str:
        if root is None:
            return frame.color_path
        return Path(os.path.relpath(root / frame.color_path, base)).as_posix()

    return name


def label_one(job: SceneJob) -> dict:
    """Label one scene folder into its output folder; returns its summary row."""
    scene_dir = Path(job.scene_dir)
    target = Path(job.out_dir)
    scene = read_scene(scene_dir)
    input_hash = hash_inputs(scene_dir)
    if not job.force:
        manifest = unchanged(target, input_hash, config_hash(job.config))
        if manifest is not None:
            if job.frames_done is not None:  # the run's frames bar counts it as done
                job.frames_done.put(len(scene.frames))
            return {**_summary(manifest), "status": "skipped (unchanged)"}
    first_depth_checked(scene)  # the occlusion test compares depth with the mesh: same units
    on_frame = (lambda: job.frames_done.put(1)) if job.frames_done is not None else None
    result = label_scene_folder(scene, LabelConfig.from_dict(job.config), job.progress, on_frame)
    write_labels(target, scene, result, job.config, input_hash, job.inputs or (scene_dir,))
    # "frames" feeds the run's frames/s and is not a column of the summary.
    return {**_summary(read_manifest(target)), "status": "labelled", "frames": len(scene.frames)}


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
    out_real = out_dir.resolve()
    for scene_dir in scene_dirs:
        real = scene_dir.resolve()
        if real in seen_inputs:
            raise OutputError(scene_dir, f"scene folder given twice ({seen_inputs[real]})")
        seen_inputs[real] = scene_dir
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
        folder = safe_component(read_scene_name(scene_dir), scene_dir / "scene.json", "name")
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


def main(
    config: LabelConfig | None,
    scene_dirs: list[Path],
    out_dir: Path,
    executor: Executor | None = None,
    *,
    progress: Progress | None = None,
    force: bool = False,
    on_task: Callable[[int, int, int, float], None] | None = None,
) -> LabelRunResult:
    """Label every scene into ``out_dir/<scene name>``. Every output folder is checked
    (``plan_outputs``) before any scene runs. A scene that fails gets the status "failed:
    <error>" and does not stop the others. ``progress``: the scenes' and frames' bars (None:
    quiet); ``on_task(done, total, frames, seconds)`` after each task (progress logging)."""
    progress = progress_or_quiet(progress).bars
    config = config or LabelConfig()
    config_dict = json.loads(json.dumps(config.to_dict(), default=list))
    targets = plan_outputs(list(scene_dirs), Path(out_dir))
    executor = executor or ProcessExecutor(workers=min(2, len(scene_dirs)))
    inputs = tuple(str(d) for d in scene_dirs)
    several = progress and len(scene_dirs) > 1
    # The frames bar counts through a multiprocessing queue, which Ray's workers cannot
    # reach; there the scenes bar says tasks done and frames per second.
    counted = several and isinstance(executor, ProcessExecutor | SerialExecutor)
    frame_counts = [read_frame_count(d) for d in scene_dirs] if counted else []
    total_frames = None if None in frame_counts else sum(frame_counts)
    with frame_counter(counted, total_frames) as frames_done:
        jobs = [
            SceneJob(str(d), str(t), config_dict, progress and not several, force, inputs, frames_done)
            for d, t in zip(scene_dirs, targets, strict=True)
        ]  # fmt: skip
        # Largest scenes first (their folders' bytes as the cost), so that no big scene starts
        # last and keeps one worker busy alone; the summary keeps the given order.
        order = sorted(range(len(jobs)), key=lambda k: -folder_bytes(scene_dirs[k]))
        rows = [None] * len(jobs)
        iterator = executor.outcomes(label_one, [jobs[k] for k in order])
        bar = None
        if several:
            bar = tqdm(total=len(jobs), desc="scenes", unit="scene", position=0)
        started = time.perf_counter()
        frames = 0
        for done, outcome in enumerate(iterator, 1):
            k = order[outcome.index]
            if outcome.ok:
                rows[k] = outcome.result
                frames += outcome.result.pop("frames", 0)
            else:
                name = Path(outcome.item.scene_dir).name
                rows[k] = {"scene": name, "status": f"failed: {outcome.error}"}
            if bar is not None:
                bar.update()
                bar.set_postfix(frames_per_s=f"{frames / (time.perf_counter() - started):.1f}")
            if on_task is not None:
                on_task(done, len(jobs), frames, time.perf_counter() - started)
        if bar is not None:
            bar.close()
    table = pd.DataFrame(rows)
    counts = [c for c in table.columns if c.startswith("n_")]
    table[counts] = table[counts].fillna(0).astype(int)
    table = table[[c for c in table.columns if c != "status"] + ["status"]]
    return LabelRunResult(table, tuple(targets))


def folder_bytes(folder: Path) -> int:
    """The bytes of the files in ``folder`` (symbolic links not followed): a scene's cost."""
    total = 0
    for root, _, names in os.walk(folder):
        for name in names:
            path = Path(root) / name
            if not path.is_symlink():
                total += path.stat().st_size
    return total


@contextlib.contextmanager
def frame_counter(enabled: bool, total: int | None = None):
    """A queue that worker processes put a frame count in (1 per labelled frame, a skipped
    scene's all at once), drained by a thread into a "frames" progress bar of ``total``
    frames (with its ETA), so that a run over several scenes is never silent; None when not
    ``enabled``."""
    if not enabled:
        yield None
        return
    import multiprocessing
    import threading

    with multiprocessing.Manager() as manager:
        queue = manager.Queue()
        bar = tqdm(total=total, desc="frames labelled", unit="frame", position=1)

        def drain():
            while (count := queue.get()) is not None:
                bar.update(count)

        thread = threading.Thread(target=drain, daemon=True)
        thread.start()
        try:
            yield queue
        finally:
            queue.put(None)
            thread.join()
            bar.close()


def read_labels(folder: Path) -> LabelResult:
    """A label folder read back as the stage's result (its per-object fits are not stored)."""
    data = read_label_dataset(folder)
    return LabelResult(objects=data.objects, frame_labels=data.frame_labels, sweeps=data.sweeps)
