"""What every model's training run shares, and the run itself: ``fit(task, config, train,
validation, out_dir)`` checks the data split, reads the samples, completes the config from
them, resumes from the model folder's last checkpoint, runs the model's loop and writes a
checkpoint (weights, optimizer, manifest) after each checkpoint epoch. A ``TrainingTask``
says what differs between the detector, the keypoint network, the 3D refinement and
MultiBin: how samples are read, how the config is completed, the manifest's counts and the
loop (``models``); ``pipelines.train`` names the four.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from workbench.config import to_dict
from workbench.dataio.atomic import check_output_dir, output_kind, run_lock
from workbench.dataio.errors import DataFormatError
from workbench.dataio.label_dataset import hash_file, hash_inputs, package_versions
from workbench.dataio.models import WEIGHTS, check_weights, read_model, write_model
from workbench.models.optimisation import EpochReport, Optimisation, optimizer_tensors
from workbench.pipelines.progress import Progress, progress_or_quiet


@dataclass(frozen=True)
class TrainingTask:
    """What one model's training run has of its own.

    Attributes:
        name: the manifest's ``task`` ("detector", "keypoints", "refine3d", "multibin").
        config_type: its config dataclass (an ``Optimisation``).
        samples: ``(config, paths, like, progress) -> samples`` read from data folders;
            ``like`` is the training samples when reading the validation ones (their class
            names and numbering), else None.
        nothing_to_train: why an empty training set cannot train (the error's text).
        fields: ``(config, train_paths, validation_paths, samples, validation) -> dict``:
            the manifest's counts and classes.
        train: ``(config, samples, validation, resume, on_epoch, progress) -> model``: the
            model's loop (``models``), ``resume`` {"model", "optimizer", "epoch"} or None.
        complete: ``(config, samples) -> config``: fields learnt from the training data
            (classes, their mean sizes), before the config is compared with a resumed one.
        summary: ``(validation dict) -> str``: the last validation in one line.
    """

    name: str
    config_type: type
    samples: Callable
    nothing_to_train: str
    fields: Callable
    train: Callable
    complete: Callable = lambda config, samples: config
    summary: Callable[[dict], str] = lambda validation: ""


@dataclass(frozen=True)
class TrainResult:
    """A training run: the model folder, the manifest written, the epochs' reports and the
    trained model (eval mode); ``summary`` is the run in a JSON-ready dict."""

    task: TrainingTask
    out_dir: Path
    manifest: dict
    reports: list[EpochReport]
    model: object

    @property
    def summary(self) -> dict:
        """task, out_dir, epochs_done and the last epoch's validation."""
        history = self.manifest.get("history") or [{}]
        return {
            "task": self.task.name, "out_dir": str(self.out_dir),
            "epochs_done": int(self.manifest.get("epochs_done", 0)),
            "validation": dict(history[-1].get("validation") or {}),
        }  # fmt: skip

    def validation_line(self) -> str:
        """The last validation in one line ("" without a validation split)."""
        validation = self.summary["validation"]
        return self.task.summary(validation) if validation else ""


def fit(
    task: TrainingTask,
    config: Optimisation,
    train_paths: list[Path],
    validation_paths: list[Path],
    out_dir: Path,
    *,
    resume: bool = False,
    on_epoch: Callable[[EpochReport, object], None] | None = None,
    progress: Progress | None = None,
) -> TrainResult:
    """Train ``task``'s model on ``train_paths`` (validated on ``validation_paths``, a split
    by scene) and write its model folder ``out_dir`` after every ``config.checkpoint_every``
    epochs and after the last.

    Args:
        resume: go on from ``out_dir``'s last checkpoint (its config must equal this run's
            but for ``epochs``).
        on_epoch: also called after each epoch with the report and the model (recordings).
        progress: sample reading and epoch lines with bars; None: quiet.
    """
    if not isinstance(config, task.config_type):
        raise TypeError(f"a {task.name} run takes a {task.config_type.__name__}, got {type(config).__name__}")  # fmt: skip
    progress = progress_or_quiet(progress)
    train_paths, validation_paths = [Path(p) for p in train_paths], [Path(p) for p in validation_paths]  # fmt: skip
    inputs = check_split(train_paths, validation_paths, out_dir)
    # The output's run lock for the whole run: a second run on the same folder stops at once
    # instead of interleaving its checkpoints with this one's.
    with run_lock(out_dir):
        hashes = data_hashes(inputs)
        check_distinct_data(train_paths, validation_paths, hashes)
        if resume:
            read_checkpoint(out_dir, task.name)  # a wrong folder is named before samples are read
        say = progress.say if progress.messages else None
        samples = task.samples(config, train_paths, None, say)
        if not len(samples):
            raise DataFormatError(train_paths[0], task.nothing_to_train)
        validation = (
            task.samples(config, validation_paths, samples, say) if validation_paths else None
        )
        config = task.complete(config, samples)
        state, previous = resume_state(out_dir, config, task.name) if resume else (None, None)
        fields = {**task.fields(config, train_paths, validation_paths, samples, validation), "data_hashes": hashes}  # fmt: skip
        if previous is not None and list(previous.get("classes", [])) != list(fields["classes"]):
            raise DataFormatError(Path(out_dir) / "manifest.json", f"trained on the classes {list(previous.get('classes', []))}, "
                                  f"this run's data has {list(fields['classes'])}; resume only on data of the same classes", key="classes")  # fmt: skip
        checkpoint = Checkpointer(out_dir, task.name, config, fields, inputs, previous, on_epoch)
        model = task.train(config, samples, validation, state, checkpoint, progress.bars)
        return TrainResult(
            task, Path(out_dir), dict(checkpoint.manifest), checkpoint.reports, model
        )


def data_hashes(paths: list[Path]) -> dict[str, str]:
    """SHA-256 per input: a scene folder's input hash, a label dataset's coco.json hash."""
    out = {}
    for path in paths:
        path = Path(path)
        if output_kind(path) == "labels":
            out[str(path)] = hash_file(path / "coco.json")
        else:
            out[str(path)] = hash_inputs(path)
    return out


def check_distinct_data(train_paths, validation_paths, hashes: dict[str, str]) -> None:
    """Refuse a validation folder whose data hash equals a training folder's (a copy)."""
    trained = {hashes[str(p)]: p for p in train_paths}
    for path in validation_paths:
        if hashes[str(path)] in trained:
            raise DataFormatError(path, f"holds the same data as the training folder "
                                  f"{trained[hashes[str(path)]]} (equal data hashes); the "
                                  "validation split is by scene")  # fmt: skip


def check_split(train_paths, validation_paths, out_dir: Path) -> list[Path]:
    """Refuse a scene that is both training and validation data and an output folder that is
    not a model folder of ours (or overlaps the inputs). Returns all inputs."""
    inputs = list(train_paths) + list(validation_paths)
    shared = {Path(p).resolve() for p in train_paths} & {
        Path(p).resolve() for p in validation_paths
    }
    if shared:
        raise DataFormatError(sorted(shared)[0], "is both training and validation data; "
                              "the validation split is by scene")  # fmt: skip
    check_output_dir(out_dir, "model", inputs)
    return inputs


def image_fields(config, train_paths, validation_paths, samples, validation) -> dict:
    """What an image-based model's manifest says of its data (detector, keypoints): classes,
    inputs, image counts."""
    return {
        "classes": list(samples.class_names),
        "train": [str(p) for p in train_paths],
        "validation": [str(p) for p in validation_paths],
        "n_train_images": len(samples),
        "n_validation_images": len(validation) if validation is not None else 0,
    }


def sample_fields(config, train_paths, validation_paths, samples, validation) -> dict:
    """What a sample-based model's manifest says of its data (refine3d, multibin): classes,
    inputs, sample counts."""
    return {
        "classes": list(config.classes),
        "train": [str(p) for p in train_paths],
        "validation": [str(p) for p in validation_paths],
        "n_train_samples": len(samples),
        "n_validation_samples": len(validation) if validation is not None else 0,
    }


def read_checkpoint(out_dir: Path, task: str) -> tuple[dict, dict, dict]:
    """(weights, manifest, optimizer tensors) of ``out_dir``'s last checkpoint, which must
    be a ``task`` model."""
    weights, manifest, optimizer = read_model(out_dir, with_optimizer=True)
    if manifest["task"] != task:
        raise DataFormatError(Path(out_dir) / "manifest.json", f"a {manifest['task']} model, not a "
                              f"{task}; resume with the same task", key="task")  # fmt: skip
    return weights, manifest, optimizer


def resume_state(out_dir: Path, config, task: str) -> tuple[dict, dict]:
    """({"model", "optimizer", "epoch"}, the previous manifest) of ``out_dir``'s last
    checkpoint; its task and config must be this run's (``epochs`` may grow)."""
    weights, manifest, optimizer = read_checkpoint(out_dir, task)
    before = {**manifest["config"], "epochs": config.epochs}
    if before != to_dict(config):
        raise DataFormatError(out_dir / "manifest.json", "its config differs from this run's; "
                              "resume only with the same config (epochs may differ)", key="config")  # fmt: skip
    done = int(manifest.get("epochs_done", 0))
    if done >= config.epochs:
        raise DataFormatError(out_dir / "manifest.json", f"already trained for {done} epochs; "
                              "resume with more epochs (--epochs)", key="epochs_done")  # fmt: skip
    return {"model": weights, "optimizer": optimizer, "epoch": done}, manifest


def read_task_model(model_dir: Path, task: str, config_from_dict, what: str):
    """(weights, manifest, config) of a model folder of ``task``; DataFormatError naming the
    folder when it holds another task's model (a ``what``, e.g. "detector", was wanted) or a
    config this version cannot read."""
    weights, manifest, _ = read_model(model_dir)
    if manifest["task"] != task:
        raise DataFormatError(Path(model_dir) / "manifest.json",
                              f"a {manifest['task']} model, not a {what}", key="task")  # fmt: skip
    try:
        config = config_from_dict(manifest["config"])
    except ValueError as err:
        raise DataFormatError(Path(model_dir) / "manifest.json", str(err), key="config") from err
    return weights, manifest, config


def load_weights(model, weights: dict, model_dir: Path):
    """``model`` (a torch module built from ``model_dir``'s manifest) with ``weights`` loaded,
    after ``dataio.models.check_weights`` named any tensor that does not fit."""
    check_weights(model.state_dict(), weights, Path(model_dir) / WEIGHTS)
    model.load_state_dict(weights)
    return model


class Checkpointer:
    """The per-epoch callback of a training loop: appends the epoch to the history, rebuilds
    the manifest (``fields`` plus task, config, history, versions, time) and writes the model
    folder on checkpoint epochs; then calls ``on_epoch(report, model)``."""

    def __init__(
        self,
        out_dir: Path,
        task: str,
        config,
        fields: dict,
        inputs,
        previous: dict | None = None,
        on_epoch: Callable[[EpochReport, object], None] | None = None,
    ):
        self.out_dir, self.task, self.config = Path(out_dir), task, config
        self.fields, self.inputs, self.on_epoch = fields, list(inputs), on_epoch
        self.history: list[dict] = list((previous or {}).get("history", []))
        self.per_class: list[dict] = list((previous or {}).get("per_class", []))
        self.reports: list[EpochReport] = []
        self.manifest: dict = {}
        self.started = time.time()

    def __call__(self, report: EpochReport, model, optimizer) -> None:
        if report.per_class is not None:
            self.per_class = report.per_class.to_dict(orient="records")
        self.history.append(
            {
                "epoch": report.epoch, "losses": report.losses, "validation": report.validation,
                "images_per_second": report.images_per_second, "seconds": report.seconds,
            }
        )  # fmt: skip
        self.manifest = {
            "task": self.task,
            "config": to_dict(self.config),
            **self.fields,
            "epochs_done": report.epoch,
            "history": self.history,
            "per_class": self.per_class,
            "versions": package_versions(),
            "training_seconds": time.time() - self.started,
        }
        if report.checkpoint:
            write_model(
                self.out_dir, model.state_dict(), self.manifest, optimizer_tensors(optimizer),
                self.inputs,
            )  # fmt: skip
        self.reports.append(report)
        if self.on_epoch is not None:
            self.on_epoch(report, model)
