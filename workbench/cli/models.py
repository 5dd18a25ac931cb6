"""The model commands: ``workbench train detector``, ``workbench detect``, and the
``--model`` source of ``workbench backproject``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2

from workbench.cli.common import (
    COUNT,
    UNIT,
    _check_record,
    _media,
    _train_config,
    _write_recording,
    add_device_options,
    add_executor_options,
    add_training_options,
    detection_source,
    executor_of,
    progress_of,
    say,
    step,
    training_split,
)
from workbench.cli.localisation import add_train_keypoints
from workbench.cli.mono3d import add_train_multibin
from workbench.cli.worksite import add_train_refine3d
from workbench.dataio.atomic import check_output_dir, check_output_file, is_recording, owned_file
from workbench.dataio.coco import is_coco_results, write_coco_results
from workbench.dataio.scene_folder import read_scene
from workbench.evaluate.boxes2d import coco_results
from workbench.models.data import scale_of, to_frame_boxes
from workbench.models.train import predict_samples
from workbench.pipelines.detection import (
    evaluate_scene,
    load_samples,
    train,
)
from workbench.pipelines.sources import detections_for

N_RECORDED_SAMPLES = 4


def cmd_train(args: argparse.Namespace) -> int:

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
        from workbench.viz.detection import TrainingRecorder  # rerun: loaded only when recording

        self._context = owned_file(record, inputs, is_recording, "--record", "rerun recording")
        tmp = self._context.__enter__()
        self.samples = samples
        self.recorder = TrainingRecorder(tmp, [(s[0], s[1], s[2]) for s in samples])
        self.record = record

    def on_epoch(self, report, model) -> None:
        """Curves every epoch; the sample frames' predictions on the validated epochs."""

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

        self.recorder.close()
        self._context.__exit__(*sys.exc_info())
        say(f"recording: {self.record}  (open with: rerun {self.record})")


def _training_recorder(record: Path, validation, config) -> _Recorder:
    """A few frames of the first validation input for the recording's sample views."""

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

    return cv2.resize(small, size, interpolation=cv2.INTER_LINEAR)


def cmd_detect(args: argparse.Namespace) -> int:
    inputs = [args.scene, args.model]
    check_output_file(args.out, inputs, is_coco_results, "--out", "COCO result file")
    _check_record(args.record, inputs + [args.out])
    scene = read_scene(args.scene)
    with step(f"detecting on {len(scene.frames)} frames of {scene.name}"):
        source = detection_source(args, model=args.model)
        detections = detections_for(
            scene, source, executor=executor_of(args), frames_per_task=args.frames_per_task,
            progress=progress_of(args),
        )  # fmt: skip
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
        from workbench.viz.detection import record_detections  # rerun: loaded only when recording

        dets = evaluation.detections if evaluation else detections
        truth = evaluation.truth if evaluation else None
        per_class = evaluation.result.per_class() if evaluation else None
        _write_recording(
            args.record, inputs + [args.out],
            lambda path: record_detections(scene, dets, truth, path, _media(scene, ("color",)), per_class),
        )  # fmt: skip
    return 0


def add_train(parser) -> None:
    """``workbench train KIND ...``: the detector, the keypoint network, the 3D refinement and
    MultiBin."""
    kinds = parser.add_subparsers(dest="model_kind", required=True)
    det = kinds.add_parser("detector", help="the 2D box detector (CenterNet-style, models/)")
    add_training_options(det, "label datasets or scene folders")
    det.set_defaults(func=cmd_train)
    add_train_keypoints(kinds.add_parser("keypoints", help="the 9-keypoint network (localisation thesis)"))  # fmt: skip
    add_train_refine3d(kinds.add_parser("refine3d", help="the learned 3D box refinement (worksite paper)"))  # fmt: skip
    add_train_multibin(kinds.add_parser("multibin", help="MultiBin orientation and dimensions (ship thesis)"))  # fmt: skip


def add_detect(parser) -> None:
    """``workbench detect SCENE --model DIR --out results.json``."""
    parser.add_argument("scene", type=Path, help="scene folder")
    parser.add_argument("--model", type=Path, required=True, help="model folder (workbench train)")
    parser.add_argument("--out", type=Path, required=True, help="COCO result file to write")
    parser.add_argument("--score-threshold", type=UNIT, default=None, help="default: the model's")
    add_device_options(parser)
    add_executor_options(parser, "detection tasks in parallel (1: in this process)")
    parser.add_argument(
        "--frames-per-task", type=COUNT, default=64, help="frames per detection task"
    )
    parser.add_argument("--record", type=Path, default=None, help="write a rerun recording (.rrd)")
    parser.set_defaults(func=cmd_detect, workers=1)
