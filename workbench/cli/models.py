"""``workbench detect SCENE --model DIR --out results.json``: a trained detector on a scene."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.cli.common import (
    COUNT,
    UNIT,
    _check_record,
    _media,
    _write_recording,
    add_device_options,
    add_executor_options,
    detection_source,
    executor_of,
    progress_of,
    step,
    table_text,
)
from workbench.dataio.atomic import check_output_file
from workbench.dataio.coco import is_coco_results, write_coco_results
from workbench.dataio.scene_folder import read_scene
from workbench.evaluate.boxes2d import coco_results
from workbench.pipelines.detection import (
    evaluate_scene,
)
from workbench.pipelines.sources import detections_for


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
            f"AP {stats['AP']:.4f}  AP50 {stats['AP50']:.4f}  AP75 {stats['AP75']:.4f} (truth: the tight boxes of the "
            f"instance masks, {len(evaluation.truth)} object-frames of 50 pixels or more; a label dataset's coco.json "
            "holds only the labels its filters kept, so workbench evaluate on it scores another truth)"
        )  # fmt: skip
        print(table_text(evaluation.result.per_class()))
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


def add_detect(parser) -> None:
    """``workbench detect SCENE --model DIR --out results.json``."""
    parser.add_argument("scene", type=Path, help="scene folder")
    parser.add_argument("--model", type=Path, required=True, help="model folder (workbench train)")
    parser.add_argument("--out", type=Path, required=True, help="COCO result file to write")
    parser.add_argument(
        "--score-threshold",
        type=UNIT,
        default=None,
        help="least score of a detection kept (default: the score_threshold the model was trained with, in its manifest)",
    )
    add_device_options(parser)
    add_executor_options(parser, "detection tasks in parallel (1: in this process)")
    parser.add_argument(
        "--frames-per-task", type=COUNT, default=64, help="frames per detection task"
    )
    parser.add_argument("--record", type=Path, default=None, help="write a rerun recording (.rrd)")
    parser.set_defaults(func=cmd_detect, workers=1)
