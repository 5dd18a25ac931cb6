"""``workbench backproject``: the coral paper's workflow (``pipelines.backprojection.main``)
and its review recording."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.cli.common import (
    COUNT,
    POSITIVE,
    RECORDED_IMAGES,
    UNIT,
    _check_record,
    _media,
    _number,
    _write_recording,
    add_config_option,
    add_device_options,
    add_executor_options,
    config_default,
    detection_source,
    executor_of,
    progress_of,
    say,
    step,
    workflow_config,
)
from workbench.dataio.summary_json import measured
from workbench.lift.config import METHOD_NAMES
from workbench.pipelines import backprojection as bp

BACKPROJECT_FLAGS = {
    "lift.method": "method", "merge_iou": "merge_iou", "lift.dense_step_px": "dense_step",
    "lift.component_gap": "component_gap",
}  # fmt: skip


def cmd_backproject(args: argparse.Namespace) -> int:

    config = workflow_config(args, bp.BackprojectConfig, BACKPROJECT_FLAGS)
    source = detection_source(args, oracle=args.oracle, results=args.detections, model=args.model)
    inputs = [args.scene, *source.inputs]
    _check_record(args.record, inputs + [args.out])
    run = bp.main(
        config, args.scene, args.out, source, executor=executor_of(args),
        frames_per_task=args.frames_per_task, progress=progress_of(args),
    )  # fmt: skip
    print_summary(run.summary, BACKPROJECT_SUMMARY)
    say(f"wrote {args.out}")
    if args.record:
        _record_backprojection(args, run, inputs)
    return 0


BACKPROJECT_SUMMARY = (
    "n_view_boxes", "n_objects", "map_2d", "map_reprojected", "map_reprojected_visible",
    "ap3d_25", "ap3d_50",
)  # fmt: skip


def print_summary(summary: dict, keys) -> None:
    """The summary's numbers, one per line, then its rays and object counts."""
    for key in keys:
        if key in summary:
            value = summary[key]
            print(
                f"{key:<16} {measured(value, '.4f')}"
                if isinstance(value, float)
                else f"{key:<16} {value}"
            )
    print(f"rays             {summary['rays']}")
    if "counts" in summary:
        print(f"objects          {summary['counts']}")


def _record_backprojection(args, run, inputs) -> None:
    from workbench.viz import record_backprojection  # rerun: loaded only when recording
    from workbench.viz.common import describe_frames  # rerun: loaded only when recording

    scene, detections, result = run.inputs.scene, run.inputs.detections, run.result
    step_ = args.record_frame_step
    recorded = scene.frames[::step_]
    ids = {f.frame_id for f in recorded}
    with step("rays and reprojected boxes for the recording"):
        review = bp.review_data(
            scene, detections[detections["frame_id"].isin(ids)], result.objects, run.inputs.mesh
        )
    frames = describe_frames(len(recorded), len(scene.frames), step_)
    with step(f"recording {frames}"):
        _write_recording(
            args.record,
            inputs + [args.out],
            lambda path: record_backprojection(
                scene, detections, result.view_boxes, result.objects, path, review,
                _media(scene, RECORDED_IMAGES), frame_step=step_,
            ),
        )  # fmt: skip


def add_backproject(parser) -> None:
    """``workbench backproject SCENE (--oracle P | --detections F | --model M) --out DIR``."""
    parser.add_argument("scene", type=Path, help="scene folder")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--detections", type=Path, help="COCO result file (category ids 1..K = the scene's classes)"
    )
    src.add_argument("--model", type=Path, help="a trained detector's folder (workbench train)")
    src.add_argument(
        "--oracle",
        choices=("perfect", "default", "hard"),
        help="noisy-oracle detections from the truth",
    )

    def default(field: str) -> str:
        return config_default("workbench.pipelines.backprojection", "BackprojectConfig", field)

    parser.add_argument(
        "--method",
        choices=METHOD_NAMES,
        default=None,
        help="how a detection becomes a 3D box (docs/workflows/backprojection.md)"
        + default("lift.method"),
    )
    parser.add_argument("--merge-iou", type=UNIT, default=None,
                    help="3D IoU to merge views, in [0, 1]" + default("merge_iou"))  # fmt: skip
    parser.add_argument("--dense-step", type=POSITIVE, default=None,
                    help="pixels between dense rays" + default("lift.dense_step_px"))  # fmt: skip
    parser.add_argument(
        "--component-gap",
        type=_number(float, minimum=0.0),
        default=None,
        help="the class methods: join same-class parts closer than this (scene units; 0: shared "
        "vertices)" + default("lift.component_gap"),
    )
    add_config_option(parser, "BackprojectConfig (lift, merge_iou, box_fit)")
    parser.add_argument("--out", type=Path, required=True, help="result folder to write")
    parser.add_argument(
        "--score-threshold", type=UNIT, default=None, help="--model: default the model's"
    )
    add_device_options(parser)
    parser.add_argument("--record", type=Path, default=None, help="write a rerun recording (.rrd)")
    parser.add_argument(
        "--record-frame-step", type=COUNT, default=1, help="record every N-th frame"
    )
    add_executor_options(
        parser, "casting tasks in parallel (1: in this process; processes or Ray CPUs)"
    )
    parser.add_argument("--frames-per-task", type=COUNT, default=32, help="frames per casting task")
    parser.set_defaults(func=cmd_backproject, workers=1)
