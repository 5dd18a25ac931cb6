"""``workbench train KIND DATA... --out DIR``: one command for the five models the workbench
learns (``pipelines.train``): the detector, the keypoint network and its crop stage, the 3D
refinement and MultiBin. Every kind takes the same options: ``--config FILE`` (the kind's config, which
extends the shared ``Optimisation``), ``--epochs`` / ``--device`` / ``--threads`` on top,
``--val``, ``--resume`` and ``--record``.

``workbench pair-crops CROPS --first-stage MODEL``: a crop stage trained alone, validated
after a keypoint model (``keypoint_crops.pair_crop_stage``), so that the two can train
side by side."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
from pathlib import Path

import cv2

from workbench.cli.common import COUNT, THREADS_HELP, _check_record, progress_of, say
from workbench.config import to_dict
from workbench.dataio.atomic import check_output_dir, is_recording, owned_file
from workbench.dataio.errors import DataFormatError, read_json
from workbench.models.data import scale_of, to_frame_boxes
from workbench.models.train import predict_samples
from workbench.pipelines import train
from workbench.pipelines.detection import load_samples
from workbench.pipelines.keypoint_crops import crop_validation_summary, pair_crop_stage

# kind -> (its help, what DATA is)
KINDS = {
    "detector": (
        "the 2D box detector (CenterNet-style, models/)",
        "label datasets or scene folders",
    ),  # fmt: skip
    "keypoints": (
        "the 9-keypoint network (localisation thesis)",
        "label datasets (workbench labels)",
    ),  # fmt: skip
    "keypoint-crops": (
        "the keypoint network's crop stage: the 9 points again in each object's crop",
        "label datasets (workbench labels)",
    ),  # fmt: skip
    "refine3d": (
        "the learned 3D box refinement (worksite paper)",
        "generated RGB-D scene folders (with truth)",
    ),  # fmt: skip
    "multibin": (
        "MultiBin orientation and dimensions (ship thesis)",
        "generated scene folders with a level camera (with truth)",
    ),  # fmt: skip
}
N_RECORDED_SAMPLES = 4  # validation frames whose predictions a detector's recording shows


def cmd_train(args: argparse.Namespace) -> int:
    config = train_config(args)
    data, validation = training_split(args)
    inputs = data + validation
    check_output_dir(args.out, "model", inputs)
    _check_record(args.record, inputs + [args.out])
    with training_recording(args, inputs + [args.out], config, validation) as on_epoch:
        result = train.main(
            args.model_kind, config, data, validation, args.out, resume=args.resume,
            on_epoch=on_epoch, progress=progress_of(args),
        )  # fmt: skip
    say(f"wrote {args.out} ({result.summary['epochs_done']} epochs)")
    if result.validation_line():
        print(result.validation_line())
    return 0


def train_config(args: argparse.Namespace):
    """The run's config: --config's JSON object with --epochs, --device, --threads (and the
    keypoints' --no-symmetry) on top; a DataFormatError naming the file otherwise."""
    data = {}
    if args.config:
        data = read_json(args.config)
        if not isinstance(data, dict):
            raise DataFormatError(args.config, "a training config is a JSON object")
    for key, value in (("epochs", args.epochs), ("device", args.device), ("threads", args.threads)):
        if value is not None:
            data[key] = value
    try:
        config = train.config_from_dict(args.model_kind, data)
    except ValueError as err:
        raise DataFormatError(args.config or "--config", str(err)) from err
    if getattr(args, "no_symmetry", False):
        config = dataclasses.replace(config, keypoints=dataclasses.replace(config.keypoints, symmetry_aware=False))  # fmt: skip
    json.dumps(to_dict(config))  # every field JSON-ready before any work
    return config


def training_split(args) -> tuple[list[Path], list[Path]]:
    """(training, validation) data: --val, else the last DATA when there are several."""
    data = list(args.data)
    validation = list(args.val or [])
    if not validation and len(data) >= 2:
        validation = [data.pop()]
        say(f"validation split by scene: {validation[0]} (the last DATA; --val to choose)")
    elif not validation:
        say("one DATA folder and no --val: training without a validation split")
    return data, validation


@contextlib.contextmanager
def training_recording(args, inputs, config, validation):
    """The epoch callback of a run with --record: each epoch's losses and validation logged
    (with a detector, its predictions on a few validation frames too), the recording
    written atomically when the run ends; None without --record."""
    if not args.record:
        yield None
        return
    from workbench.viz.detection import TrainingRecorder  # rerun: loaded only when recording

    detector = args.model_kind == "detector"
    samples = detector_samples(validation, config) if detector else []
    with owned_file(args.record, inputs, is_recording, "--record", "rerun recording") as tmp:
        recorder = TrainingRecorder(tmp, [(s[0], s[1], s[2]) for s in samples], metrics="AP" if detector else args.model_kind)  # fmt: skip

        def on_epoch(report, model) -> None:
            recorder.log_epoch(report.epoch, report.losses, report.validation, detector_predictions(model, samples) if report.validation else [])  # fmt: skip

        try:
            yield on_epoch
        finally:
            recorder.close()
    say(f"recording: {args.record}  (open with: rerun {args.record})")


def detector_samples(validation: list[Path], config) -> list[tuple]:
    """A few frames of the first validation input, for a detector recording's sample views:
    (full-size image, truth boxes, truth labels, network image, frame size, class names)."""
    if not validation:
        return []
    val = load_samples(validation[:1], config.input_scale, config.min_box_pixels)
    step = max(1, len(val) // N_RECORDED_SAMPLES)
    samples = []
    for k in list(range(0, len(val), step))[:N_RECORDED_SAMPLES]:
        size, small = val.frame_sizes[k], val.images[k]
        truth = to_frame_boxes(val.boxes[k], scale_of(small.shape, size))
        labels = [val.class_names[int(c)] for c in val.classes[k]]
        full = cv2.resize(small, size, interpolation=cv2.INTER_LINEAR)
        samples.append((full, truth, labels, small, size, val.class_names))
    return samples


def detector_predictions(model, samples: list[tuple]) -> list[tuple]:
    """The detector's boxes and "class score" labels on the recording's sample frames."""
    if not samples:
        return []
    names = samples[0][5]
    found = predict_samples(model, [s[3] for s in samples], [s[4] for s in samples])
    return [
        (p["boxes"], [f"{names[int(c)]} {v:.2f}" for c, v in zip(p["classes"], p["scores"], strict=True)])
        for p in found
    ]  # fmt: skip


def add_train(parser) -> None:
    """``workbench train KIND ...``: the detector, the keypoint network, the 3D refinement and
    MultiBin, with the same options."""
    kinds = parser.add_subparsers(dest="model_kind", required=True)
    for kind, (help_text, data) in KINDS.items():
        child = kinds.add_parser(kind, help=help_text)
        child.add_argument("data", nargs="+", type=Path, help=data)
        child.add_argument("--out", type=Path, required=True, help="model folder to write")
        child.add_argument("--val", nargs="+", type=Path, default=None,
                           help="validation data (default: the last DATA when there are several)")  # fmt: skip
        child.add_argument("--config", type=Path, default=None,
                           help=f"JSON object of the {train.TASKS[kind].config_type.__name__}'s fields")  # fmt: skip
        child.add_argument("--epochs", type=COUNT, default=None, help="default: the config's")
        child.add_argument("--device", choices=("cpu", "cuda"), default=None, help="default: cpu")
        child.add_argument(
            "--threads",
            type=COUNT,
            default=None,
            help=THREADS_HELP
            + " (default: the config's threads, 2 unless --config says otherwise)",
        )
        child.add_argument("--resume", action="store_true", help="go on from --out's last checkpoint")  # fmt: skip
        child.add_argument("--record", type=Path, default=None, help="write a rerun recording (.rrd)")  # fmt: skip
        if kind == "keypoints":
            child.add_argument("--no-symmetry", action="store_true",
                               help="plain point loss, no minimum over symmetric corner orders")  # fmt: skip
        child.set_defaults(func=cmd_train)


def cmd_pair_crops(args: argparse.Namespace) -> int:
    progress = progress_of(args)
    validation = pair_crop_stage(
        args.crops, args.first_stage, args.device, args.threads,
        progress.say if progress is not None else None,
    )  # fmt: skip
    say(f"wrote {args.crops / 'manifest.json'} (validated after {args.first_stage})")
    print(crop_validation_summary(validation))
    return 0


def add_pair_crops(parser) -> None:
    """``workbench pair-crops CROPS --first-stage MODEL``."""
    parser.add_argument("crops", type=Path, help="a crop stage's model folder (workbench train keypoint-crops)")  # fmt: skip
    parser.add_argument("--first-stage", type=Path, required=True,
                        help="the keypoint model folder it refines (workbench train keypoints)")  # fmt: skip
    parser.add_argument("--device", choices=("cpu", "cuda"), default=None, help="default: the crop stage's")  # fmt: skip
    parser.add_argument("--threads", type=COUNT, default=None, help=THREADS_HELP + " (default: the crop stage's)")  # fmt: skip
    parser.set_defaults(func=cmd_pair_crops)
