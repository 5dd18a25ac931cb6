"""Back-projection's ray casting as tasks of an executor (``workbench.executors``): the
detections cut into batches of frames, each batch lifted by ``lift.backproject`` in its own
task (which reads the scene folder and builds the mesh index itself), the per-view boxes
and ray counts gathered by the driver in the detections' order. A detection's box depends
only on its own rays, so the gathered table equals one in-process call's, byte for byte
once written; the merge, the evaluation and the one atomic output stay with the driver.

    view_boxes, rays = cast_in_batches(scene_dir, detections, LiftConfig(), RayExecutor())
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.scene_folder import read_scene
from workbench.executors import Executor
from workbench.lift.backproject import backproject
from workbench.lift.config import STATUS, LiftConfig
from workbench.pipelines.progress import tasks_progress
from workbench.pipelines.scene_inputs import mesh_index


@dataclass(frozen=True)
class CastTask:
    """One batch: the scene folder, the batch's detections and the lift config."""

    scene_dir: str
    detections: pd.DataFrame
    lift: LiftConfig
    use_segmenter_labels: bool = True


def cast_batch(task: CastTask) -> tuple[pd.DataFrame, dict]:
    """Lift one batch (in a worker): ``lift.backproject`` on the scene's mesh index."""
    scene = read_scene(task.scene_dir)
    return backproject(
        scene, task.detections, mesh_index(scene, task.use_segmenter_labels), task.lift
    )


def frame_batches(detections: pd.DataFrame, frames_per_task: int) -> list[np.ndarray]:
    """Row indices of ``detections`` per batch of ``frames_per_task`` frames (frames in
    sorted order; each batch's rows in the table's order)."""
    if frames_per_task < 1:
        raise ValueError(f"frames_per_task must be >= 1, got {frames_per_task}")
    frames = np.unique(detections["frame_id"].to_numpy())
    out = []
    for start in range(0, len(frames), frames_per_task):
        chosen = np.isin(detections["frame_id"].to_numpy(), frames[start : start + frames_per_task])
        out.append(np.flatnonzero(chosen))
    return out


def merge_ray_stats(parts: list[dict]) -> dict:
    """Sum the per-batch ray counts of ``lift.backproject``; statuses in STATUS order."""
    out = {key: sum(p[key] for p in parts) for key in parts[0] if key != "status"}
    status = {name: sum(p["status"].get(name, 0) for p in parts) for name in STATUS}
    out["status"] = {name: count for name, count in status.items() if count}
    return out


def cast_in_batches(
    scene_dir: Path,
    detections: pd.DataFrame,
    lift: LiftConfig,
    executor: Executor,
    frames_per_task: int = 32,
    use_segmenter_labels: bool = True,
    progress: bool = False,
) -> tuple[pd.DataFrame, dict]:
    """``lift.backproject``'s (view boxes, ray stats) for all detections, computed in
    batches of frames on ``executor``. A failed batch fails the run (RuntimeError naming
    its frames and error): the back-projection output is one whole. ``progress``: a bar of
    tasks done with frames per second."""
    batches = frame_batches(detections, frames_per_task)
    if not batches:
        scene = read_scene(scene_dir)
        return backproject(scene, detections, mesh_index(scene, use_segmenter_labels), lift)
    tasks = [
        CastTask(str(scene_dir), detections.iloc[rows].reset_index(drop=True), lift, use_segmenter_labels)
        for rows in batches
    ]  # fmt: skip
    tables, stats = [], []
    outcomes = tasks_progress(
        executor.outcomes(cast_batch, tasks), len(tasks), "casting",
        lambda o: o.item.detections["frame_id"].nunique(), progress,
    )  # fmt: skip
    for outcome in outcomes:
        if not outcome.ok:
            frames = sorted({int(f) for f in outcome.item.detections["frame_id"]})
            raise RuntimeError(
                f"casting frames {frames[0]}..{frames[-1]} of {scene_dir} failed: {outcome.error}"
            )
        tables.append(outcome.result[0])
        stats.append(outcome.result[1])
    order = np.concatenate(batches)
    table = pd.concat(tables, ignore_index=True)
    table = table.iloc[np.argsort(order, kind="stable")].reset_index(drop=True)
    for column, dtype in tables[0].dtypes.items():  # categories as one call gives them
        if isinstance(dtype, pd.CategoricalDtype):
            table[column] = table[column].astype(dtype)
    return table, merge_ray_stats(stats)
