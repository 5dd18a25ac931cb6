"""The one training driver: ``main(kind, config, train_paths, validation_paths, out_dir)``
trains one of the five models the workbench learns and writes its model folder.

    config = config_from_dict("refine3d", {"epochs": 30})
    result = main("refine3d", config, [Path("scenes/worksite_rgbd_s1")],
                  [Path("scenes/worksite_rgbd_s2")], Path("models/worksite_refine3d"),
                  progress=Progress())
    print(result.summary, result.validation_line())

| kind | model | data | task |
|---|---|---|---|
| detector | the 2D box detector (CenterNet-style) | label datasets or scene folders | ``detection.DETECTOR`` |
| keypoints | the 9-keypoint network (localisation) | label datasets | ``keypoints.KEYPOINTS`` |
| keypoint-crops | its crop stage: the 9 points again in each object's crop | label datasets | ``keypoint_crops.KEYPOINT_CROPS`` |
| refine3d | the learned 3D box refinement (worksite) | generated RGB-D scenes | ``refine3d.REFINE3D`` |
| multibin | MultiBin orientation and size (mono3d) | generated level-camera scenes | ``multibin.MULTIBIN`` |

Every config extends ``models.optimisation.Optimisation`` (epochs, batch, AdamW, warm-up,
seed, threads, device, validation and checkpoint intervals); the run is
``pipelines.training.fit``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from workbench.config import from_dict
from workbench.dataio.models import read_model_manifest
from workbench.models.optimisation import EpochReport, Optimisation
from workbench.pipelines.detection import DETECTOR
from workbench.pipelines.keypoint_crops import KEYPOINT_CROPS
from workbench.pipelines.keypoints import KEYPOINTS
from workbench.pipelines.multibin import MULTIBIN
from workbench.pipelines.progress import Progress
from workbench.pipelines.refine3d import REFINE3D
from workbench.pipelines.training import TrainingTask, TrainResult, fit

TASKS: dict[str, TrainingTask] = {task.name: task for task in (DETECTOR, KEYPOINTS, KEYPOINT_CROPS, REFINE3D, MULTIBIN)}  # fmt: skip


def task_of(kind: str) -> TrainingTask:
    """The training task named ``kind`` (ValueError naming the known ones otherwise)."""
    if kind not in TASKS:
        raise ValueError(f"no model kind {kind!r}; known: {', '.join(TASKS)}")
    return TASKS[kind]


def config_from_dict(kind: str, data: dict) -> Optimisation:
    """``kind``'s config from a JSON object (nested configs as objects; unknown keys and
    invalid values are ValueErrors)."""
    return from_dict(task_of(kind).config_type, data)


def duration(seconds: float) -> str:
    """A run's length as a person reads it: seconds under two minutes, else minutes."""
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def describe_model(folder: Path) -> str:
    """A model folder in a few lines, as ``workbench info`` prints it: its kind, classes,
    training data and time, and its last validation (the task's own summary)."""
    manifest = read_model_manifest(folder)
    task = task_of(str(manifest["task"]))
    validated = [e for e in manifest.get("history", []) if e.get("validation")]
    counts = ", ".join(
        f"{v} {k[2:].replace('_', ' ')}" for k, v in manifest.items() if k.startswith("n_")
    )
    lines = [
        f"model      {task.name} ({Path(folder).name})",
        f"classes    {', '.join(manifest['classes'])}",
        f"trained on {', '.join(Path(p).name for p in manifest.get('train', []))}",
        f"validation {', '.join(Path(p).name for p in manifest.get('validation', [])) or 'none'}",
        f"samples    {counts}",
        f"epochs     {manifest.get('epochs_done', 0)} in {duration(manifest.get('training_seconds', 0))}",
    ]
    if validated:
        last = validated[-1]
        summary = task.summary(last["validation"]).removeprefix("validation").lstrip(": ")
        lines.append(f"validated  at epoch {last['epoch']}: {summary}")
    # A crop stage's pairing: the first stage it was validated after, the backbone it started from.
    for key, label in (("first_stage", "paired     after"), ("init_backbone", "started    from")):
        if isinstance(manifest.get(key), dict):
            lines.append(f"{label} {manifest[key].get('model')}")
    return "\n".join(lines)


def main(
    kind: str,
    config: Optimisation | None,
    train_paths: list[Path],
    validation_paths: list[Path],
    out_dir: Path,
    *,
    resume: bool = False,
    on_epoch: Callable[[EpochReport, object], None] | None = None,
    progress: Progress | None = None,
) -> TrainResult:
    """Train a ``kind`` model (``TASKS``) with ``config`` (None: its defaults) and write its
    model folder ``out_dir`` (see ``pipelines.training.fit``)."""
    task = task_of(kind)
    config = task.config_type() if config is None else config
    return fit(task, config, train_paths, validation_paths, out_dir, resume=resume,
               on_epoch=on_epoch, progress=progress)  # fmt: skip
