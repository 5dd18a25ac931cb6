"""``workbench worksite``, the worksite paper's workflow: lifting, tracking and
building-model update over an RGB-D sequence (the learned 3D refinement is trained by
``workbench train refine3d``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.cli.common import (
    COUNT,
    UNIT,
    _check_record,
    _write_recording,
    add_config_option,
    add_device_options,
    config_default,
    detection_source,
    progress_of,
    workflow_config,
)
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color
from workbench.dataio.summary_json import measured
from workbench.pipelines import worksite as ws
from workbench.pipelines.worksite import WorksiteConfig, seen_truth

WORKSITE_FLAGS = {
    "lifting": "lifting", "tracking": "tracking", "merging": "merging", "min_score": "min_score",
    "min_box_quality": "min_box_quality",
    "tracker.min_hits": "min_hits", "tracker.max_misses": "max_misses",
    "tracker.min_iou": "min_iou",
}  # fmt: skip


def worksite_config(args: argparse.Namespace):
    """The run's WorksiteConfig: --config's fields with the flags given on top (--refine
    without --lifting means the learned lifting)."""

    args.lifting = args.lifting or ("learned" if args.refine else None)
    args.tracking = False if args.no_tracking else None
    args.merging = False if args.no_merging else None
    return workflow_config(args, WorksiteConfig, WORKSITE_FLAGS)


def cmd_worksite(args: argparse.Namespace) -> int:

    config = worksite_config(args)
    source = detection_source(args, oracle=args.oracle, model=args.model, score=config.min_score)
    inputs = [args.scene, *source.inputs] + [p for p in (args.refine, args.priors, args.box_quality) if p]  # fmt: skip
    _check_record(args.record, inputs + [args.out])
    run = ws.main(
        config, args.scene, args.out, source, refine=args.refine, priors=args.priors, box_quality=args.box_quality,
        load_mesh=bool(args.record), progress=progress_of(args),
    )  # fmt: skip
    s = run.summary
    print(
        f"lifted {s['n_lifted']} of {s['n_detections']} detections, {s['n_tracks']} tracks, "
        f"{s['n_objects']} objects in the model ({measured(s['frames_per_second'], '.1f', ' frames/s')}) -> {args.out}"
    )
    if s["refusals"]:
        print("refused: " + ", ".join(f"{k} {v}" for k, v in s["refusals"].items()))
    if "precision" in s:
        print(
            f"model vs truth (IoU_vol {config.eval_iou}): precision {measured(s['precision'], '.3f')}, "
            f"recall {measured(s['recall'], '.3f')}, F1 {measured(s['f1'], '.3f')} (tp {s['tp']}, fp {s['fp']}, fn {s['fn']}, "
            f"{s['ignored']} on objects seen too little to count)"
        )
    if args.record:
        _record(args, run, config, inputs)
    return 0


def _record(args, run, config, inputs) -> None:
    from workbench.viz.worksite import record_worksite  # rerun: loaded only when recording

    scene, truth_2d = run.scene, run.truth_2d
    by_id = {f.frame_id: f for f in scene.frames}

    def images(frame_id):
        return read_color(frame_image_path(scene, by_id[frame_id], "color"))

    truth = seen_truth(scene, truth_2d, config) if truth_2d is not None else None
    _write_recording(
        args.record, inputs + [args.out],
        lambda path: record_worksite(scene, run.result, path, images, truth, args.record_frame_step),
    )  # fmt: skip


def cmd_priors(args: argparse.Namespace) -> int:
    from workbench.dataio.size_priors_file import write_size_priors

    priors = ws.priors_from_scenes(args.scenes)
    write_size_priors(args.out, priors, args.scenes)
    for name, size in sorted(priors.classes.items()):
        mean, std = size.mean, size.std
        print(f"{name}: length {mean[0]:.3f} +- {std[0]:.3f}, width {mean[1]:.3f} +- {std[1]:.3f}, "
              f"height {mean[2]:.3f} +- {std[2]:.3f} m ({size.count} boxes)")  # fmt: skip
    print(f"-> {args.out}")
    return 0


def cmd_box_quality(args: argparse.Namespace) -> int:
    from workbench.pipelines import box_quality

    config = box_quality.BoxQualityConfig(oracle=args.oracle)
    quality = box_quality.main(args.scenes, args.val, args.priors, args.out, config, progress=progress_of(args) is not None)  # fmt: skip
    v = quality.validation
    print(f"{v['train_boxes']} training boxes ({v['train_hits']} at IoU_vol >= {quality.iou}); validation "
          f"per-frame 3D mAP {v['map_quality']:.3f} ranked by the quality, {v['map_2d_score']:.3f} by the 2D score "
          f"(regularisation {quality.regularisation:g}) -> {args.out}")  # fmt: skip
    return 0


def add_box_quality(parser) -> None:
    """``workbench box-quality SCENE... --val SCENE... --priors FILE --out FILE``."""
    parser.add_argument("scenes", type=Path, nargs="+", help="training scene folders with truth")
    parser.add_argument("--val", type=Path, nargs="+", required=True, help="validation scene folders (choose the regularisation)")  # fmt: skip
    parser.add_argument("--priors", type=Path, required=True, help="class size priors (workbench priors) of the geometric lifting")  # fmt: skip
    parser.add_argument("--oracle", default="default", choices=("perfect", "default", "hard"), help="noisy-oracle preset whose detections are lifted")  # fmt: skip
    parser.add_argument("--out", type=Path, required=True, help="box quality file (.json) to write")
    parser.set_defaults(func=cmd_box_quality)


def add_priors(parser) -> None:
    """``workbench priors SCENE... --out FILE``."""
    parser.add_argument("scenes", type=Path, nargs="+", help="training scene folders with truth")
    parser.add_argument("--out", type=Path, required=True, help="size priors file (.json) to write")
    parser.set_defaults(func=cmd_priors)


def add_worksite(parser) -> None:
    """``workbench worksite SCENE --out DIR``."""
    parser.add_argument("scene", type=Path, help="scene folder (an RGB-D sequence)")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--model", type=Path, default=None, help="trained 2D detector folder")
    source.add_argument("--oracle", default="default", choices=("perfect", "default", "hard"),
                        help="noisy-oracle preset (without --model)")  # fmt: skip
    parser.add_argument("--lifting", choices=ws.LIFTINGS, default=None,
                    help="3D box of a detection: the raw anchor cube, the carved voxels' extent (the "
                    "paper's geometric baseline), the object points' upright box with its yaw and "
                    "the class priors' hidden side, or the learned refinement "
                    "(default: learned with --refine, else geometric)")  # fmt: skip
    parser.add_argument(
        "--refine", type=Path, default=None, help="trained refinement (train refine3d)"
    )
    parser.add_argument("--priors", type=Path, default=None,
                    help="class size priors (workbench priors) that complete the hidden side of "
                    "geometric boxes (default: none, boxes span the points seen)")  # fmt: skip
    parser.add_argument("--box-quality", type=Path, default=None,
                    help="learned box quality (workbench box-quality): each lifted box's score_3d, "
                    "the score per-frame 3D AP ranks by")  # fmt: skip
    parser.add_argument("--no-tracking", action="store_true",
                    help="ablation: every lifted detection goes into the model")  # fmt: skip
    parser.add_argument("--no-merging", action="store_true",
                    help="ablation: no merging of same-class overlapping objects")  # fmt: skip

    def default(field: str) -> str:
        return config_default("workbench.pipelines.worksite", "WorksiteConfig", field)

    parser.add_argument("--min-score", type=UNIT, default=None,
                    help="least detection score" + default("min_score"))  # fmt: skip
    parser.add_argument("--min-box-quality", type=UNIT, default=None,
                    help="with --box-quality, or a refinement that scores its boxes: boxes scored below it are refused" + default("min_box_quality"))  # fmt: skip
    parser.add_argument("--min-hits", type=COUNT, default=None,
                    help="detections that confirm a track" + default("tracker.min_hits"))  # fmt: skip
    parser.add_argument("--max-misses", type=COUNT, default=None,
                    help="missed frames that drop a track" + default("tracker.max_misses"))  # fmt: skip
    parser.add_argument("--min-iou", type=UNIT, default=None,
                    help="least IoU_vol of a track match" + default("tracker.min_iou"))  # fmt: skip
    add_config_option(parser, "WorksiteConfig (lifting, lift, tracker, model, ...)")
    parser.add_argument("--out", type=Path, required=True, help="output folder to write")
    add_device_options(parser)
    parser.add_argument("--record", type=Path, default=None, help="write a rerun recording (.rrd)")
    parser.add_argument(
        "--record-frame-step", type=COUNT, default=1, help="record every k-th frame"
    )
    parser.set_defaults(func=cmd_worksite)
