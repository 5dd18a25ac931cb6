"""What every model's training run shares: checking the data split, resuming from a model
folder's last checkpoint, and writing a checkpoint (weights, optimizer, manifest) after each
epoch. The detector (``pipelines.detection``) and the keypoint network
(``pipelines.keypoints``) differ only in their samples and loop.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from workbench.config import to_dict
from workbench.dataio.atomic import check_output_dir
from workbench.dataio.errors import DataFormatError
from workbench.dataio.label_dataset import package_versions
from workbench.dataio.models import read_model, write_model
from workbench.models.train import EpochReport, optimizer_tensors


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


def manifest_fields(samples, validation, train_paths, validation_paths, hashes: dict) -> dict:
    """What a model's manifest says of its data: classes, inputs, image counts, hashes."""
    return {
        "classes": list(samples.class_names),
        "train": [str(p) for p in train_paths],
        "validation": [str(p) for p in validation_paths],
        "n_train_images": len(samples),
        "n_validation_images": len(validation) if validation is not None else 0,
        "data_hashes": hashes,
    }


def sample_fields(config, train_paths, validation_paths, n_train: int, n_validation: int, hashes: dict) -> dict:  # fmt: skip
    """What a sample-based model's manifest says of its data (refine3d, multibin): classes,
    inputs, sample counts, data hashes."""
    return {
        "classes": list(config.classes),
        "train": [str(p) for p in train_paths],
        "validation": [str(p) for p in validation_paths],
        "n_train_samples": n_train,
        "n_validation_samples": n_validation,
        "data_hashes": hashes,
    }


def resume_state(out_dir: Path, config, task: str) -> tuple[dict, dict]:
    """({"model", "optimizer", "epoch"}, the previous manifest) of ``out_dir``'s last
    checkpoint; its task and config must be this run's (``epochs`` may grow)."""
    weights, manifest, optimizer = read_model(out_dir, with_optimizer=True)
    if manifest["task"] != task:
        raise DataFormatError(out_dir / "manifest.json", f"a {manifest['task']} model, not a "
                              f"{task}; resume with the same task", key="task")  # fmt: skip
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
