"""The model commands: ``workbench train detector``, ``workbench detect``, and the
``--model`` source of ``workbench backproject``."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.cli.common import (
    COUNT,
    UNIT,
    _check_record,
    _media,
    _train_config,
    _write_recording,
    add_device_options,
    add_training_options,
    say,
    step,
    training_split,
)
from workbench.cli.labels import add_executor_options
from workbench.cli.localisation import add_commands as add_localisation_commands
from workbench.cli.mono3d import add_commands as add_mono3d_commands
from workbench.cli.worksite import add_commands as add_worksite_commands

N_RECORDED_SAMPLES = 4


def cmd_train(args: argparse.Namespace) -> int:
    from workbench.dataio.atomic import check_output_dir
    from workbench.pipelines.detection import train

    config = _train_config(args)
    data, validation = training_split(args)
    inputs = data + validation
    check_output_dir(args.out, "model", inputs)
    _check_record(args.record, inputs + [args.out])
    recorder = _training_recorder(args.record, validation, config) if args.record else None
    try:
        result = train(
            config, data, validation, args.out, resume=args.resume,
            on_epoch=recorder.on_epoch if recorder else None, progress=not args.quiet,
        )  # fmt: skip
    finally:
        if recorder:
            recorder.close()
    last = result.manifest.get("history", [{}])[-1]
    say(f"wrote {args.out} ({result.manifest.get('epochs_done', 0)} epochs)")
    if last.get("validation"):
        v = last["validation"]
        print(f"validation AP {v['AP']:.4f}  AP50 {v['AP50']:.4f}  AP75 {v['AP75']:.4f}")
    return 0


class _Recorder:
    """Training recording written to a temporary file, committed when the run ends."""

    def __init__(self, record: Path, samples, inputs):
        from workbench.dataio.atomic import is_recording, owned_file
        from workbench.viz.detection import TrainingRecorder

        self._context = owned_file(record, inputs, is_recording, "--record", "rerun recording")
        tmp = self._context.__enter__()
        self.samples = samples
        self.recorder = TrainingRecorder(tmp, [(s[0], s[1], s[2]) for s in samples])
        self.record = record

    def on_epoch(self, report, model) -> None:
        """Curves every epoch; the sample frames' predictions on the validated epochs."""
        from workbench.models.train import predict_samples

        predictions = []
        if report.validation and self.samples:
            names = self.samples[0][5]
            found = predict_samples(
                model, [s[3] for s in self.samples], [s[4] for s in self.samples]
            )
            predictions = [
                (p["boxes"], [f"{names[int(c)]} {v:.2f}" for c, v in zip(p["classes"], p["scores"], strict=True)])
                for p in found
            ]  # fmt: skip
        self.recorder.log_epoch(report.epoch, report.losses, report.validation, predictions)

    def close(self) -> None:
        import sys

        self.recorder.close()
        self._context.__exit__(*sys.exc_info())
        say(f"recording: {self.record}  (open with: rerun {self.record})")


def _training_recorder(record: Path, validation, config) -> _Recorder:
    """A few frames of the first validation input for the recording's sample views."""
    from workbench.models.data import scale_of, to_frame_boxes
    from workbench.pipelines.detection import load_samples

    samples = []
    if validation:
        val = load_samples(validation[:1], config.input_scale, config.min_box_pixels)
        step = max(1, len(val) // N_RECORDED_SAMPLES)
        for k in list(range(0, len(val), step))[:N_RECORDED_SAMPLES]:
            size, small = val.frame_sizes[k], val.images[k]
            truth = to_frame_boxes(val.boxes[k], scale_of(small.shape, size))
            labels = [val.class_names[int(c)] for c in val.classes[k]]
            samples.append((_upscaled(small, size), truth, labels, small, size, val.class_names))
    return _Recorder(record, samples, list(validation))


def _upscaled(small, size):
    import cv2

    return cv2.resize(small, size, interpolation=cv2.INTER_LINEAR)


def cmd_detect(args: argparse.Namespace) -> int:
    from workbench.dataio.atomic import check_output_file
    from workbench.dataio.coco import is_coco_results, write_coco_results
    from workbench.dataio.scene_folder import read_scene
    from workbench.evaluate.boxes2d import coco_results
    from workbench.pipelines.detection import evaluate_scene

    inputs = [args.scene, args.model]
    check_output_file(args.out, inputs, is_coco_results, "--out", "COCO result file")
    _check_record(args.record, inputs + [args.out])
    scene = read_scene(args.scene)
    with step(f"detecting on {len(scene.frames)} frames of {scene.name}"):
        detections = model_detections(args, scene)
    write_coco_results(args.out, coco_results(detections, scene.classes))
    print(f"{len(detections)} detections on {len({*detections['frame_id']})} frames -> {args.out}")
    evaluation = evaluate_scene(scene, detections)
    if evaluation is not None:
        stats = evaluation.result.stats
        print(
            f"AP {stats['AP']:.4f}  AP50 {stats['AP50']:.4f}  AP75 {stats['AP75']:.4f} (truth: instance masks)"
        )
        print(evaluation.result.per_class().round(4).to_string(index=False))
    if args.record:
        from workbench.viz.detection import record_detections

        dets = evaluation.detections if evaluation else detections
        truth = evaluation.truth if evaluation else None
        per_class = evaluation.result.per_class() if evaluation else None
        _write_recording(
            args.record, inputs + [args.out],
            lambda path: record_detections(scene, dets, truth, path, _media(scene, ("color",)), per_class),
        )  # fmt: skip
    return 0


def model_detections(args: argparse.Namespace, scene):
    """The trained detector's detections on the scene (``detect``, ``backproject --model``):
    in this process, or in batches of frames on --executor with --workers."""
    from workbench.executors import make_executor
    from workbench.pipelines.detection import detect_in_batches, detect_scene, load_detector

    detector = load_detector(args.model, args.device, args.threads, args.score_threshold)
    if args.executor == "local" and args.workers == 1:
        return detect_scene(scene, detector, progress=not args.quiet)
    executor = make_executor(args.executor, args.workers, args.ray_address)
    with step(f"detecting in tasks of {args.frames_per_task} frames ({args.executor})"):
        return detect_in_batches(
            scene, args.model, executor, args.frames_per_task, args.device, args.threads,
            args.score_threshold, progress=not args.quiet,
        )  # fmt: skip


def add_commands(sub) -> None:
    tr = sub.add_parser("train", help="train a model on label datasets or scene folders")
    kinds = tr.add_subparsers(dest="model_kind", required=True)
    det = kinds.add_parser("detector", help="the 2D box detector (CenterNet-style, models/)")
    add_training_options(det, "label datasets or scene folders")
    det.set_defaults(func=cmd_train)
    add_localisation_commands(sub, kinds)
    add_worksite_commands(sub, kinds)
    add_mono3d_commands(sub, kinds)

    dt = sub.add_parser("detect", help="run a trained detector on a scene -> COCO results")
    dt.add_argument("scene", type=Path, help="scene folder")
    dt.add_argument("--model", type=Path, required=True, help="model folder (workbench train)")
    dt.add_argument("--out", type=Path, required=True, help="COCO result file to write")
    dt.add_argument("--score-threshold", type=UNIT, default=None, help="default: the model's")
    add_device_options(dt)
    add_executor_options(dt, "detection tasks in parallel (1: in this process)")
    dt.add_argument("--frames-per-task", type=COUNT, default=64, help="frames per detection task")
    dt.set_defaults(workers=1)
    dt.add_argument("--record", type=Path, default=None, help="write a rerun recording (.rrd)")
    dt.set_defaults(func=cmd_detect)
