"""The worksite commands: ``workbench train refine3d`` (the learned 3D refinement on generated
RGB-D scenes) and ``workbench worksite`` (lifting, tracking and building-model update over an
RGB-D sequence)."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.cli.common import (
    UNIT,
    _check_record,
    _train_config,
    _write_recording,
    add_device_options,
    add_training_options,
    say,
    step,
    training_recording,
    training_split,
)


def cmd_train_refine3d(args: argparse.Namespace) -> int:
    from workbench.dataio.atomic import check_output_dir
    from workbench.pipelines.refine3d import refine_config_from_dict, train_refiner

    config = _train_config(args, refine_config_from_dict)
    data, validation = training_split(args)
    inputs = data + validation
    check_output_dir(args.out, "model", inputs)
    _check_record(args.record, inputs + [args.out])
    with training_recording(args.record, inputs + [args.out], "refine3d") as on_epoch:
        result = train_refiner(
            data, validation, args.out, config, resume=args.resume, progress=not args.quiet,
            on_epoch=on_epoch,
        )  # fmt: skip
    say(f"wrote {args.out} ({result.manifest.get('epochs_done', 0)} epochs)")
    last = result.manifest.get("history", [{}])[-1]
    if last.get("validation"):
        v = last["validation"]
        print(f"validation: mean IoU_vol {v['mean_iou']:.4f}, share above 0.5 {v['iou50']:.4f}")
    return 0


def worksite_config(args: argparse.Namespace):
    """The run's WorksiteConfig from the command line."""
    from dataclasses import replace

    from workbench.pipelines.worksite import WorksiteConfig

    lifting = args.lifting or ("learned" if args.refine else "geometric")
    config = WorksiteConfig(
        lifting=lifting, tracking=not args.no_tracking, merging=not args.no_merging,
        min_score=args.min_score,
    )  # fmt: skip
    tracker = replace(config.tracker, min_hits=args.min_hits, max_misses=args.max_misses, min_iou=args.min_iou)  # fmt: skip
    return replace(config, tracker=tracker)


def cmd_worksite(args: argparse.Namespace) -> int:
    from workbench.dataio.atomic import check_output_dir
    from workbench.dataio.scene_folder import read_scene
    from workbench.pipelines import worksite as ws

    config = worksite_config(args)
    if config.lifting == "learned" and not args.refine:
        raise ValueError("--lifting learned needs a trained refinement (--refine DIR)")
    inputs = [args.scene] + [p for p in (args.model, args.refine) if p]
    check_output_dir(args.out, "worksite", inputs)
    _check_record(args.record, inputs + [args.out])
    with step(f"reading {args.scene}"):
        scene = read_scene(args.scene, load_mesh=bool(args.record))
    truth_2d = None
    if scene.truth is not None and any(f.instance_path for f in scene.frames):
        with step(f"truth boxes from {len(scene.frames)} instance masks"):
            truth_2d = ws.measurable_truth_2d(scene, progress=not args.quiet)
    if args.model:
        from workbench.pipelines.detection import detect_scene, load_detector

        detector = load_detector(args.model, args.device, args.threads, args.min_score)
        with step(f"detecting with {args.model}"):
            detections = detect_scene(scene, detector, progress=not args.quiet)
    else:
        if truth_2d is None:
            raise ValueError(f"{args.scene}: the oracle needs truth boxes and instance masks")
        detections = ws.oracle_detections(scene, args.oracle, truth_2d)
    refiner = None
    if args.refine:
        from workbench.pipelines.refine3d import load_refiner

        refiner = load_refiner(args.refine, args.device, args.threads)
    what = f"{config.lifting} lifting" + ("" if config.tracking else ", no tracking") + ("" if config.merging else ", no merging")  # fmt: skip
    with step(f"{len(detections)} detections on {len(scene.frames)} frames ({what})"):
        result = ws.run_worksite(scene, detections, config, refiner, truth_2d, progress=not args.quiet)  # fmt: skip
    extra = {"scene": scene.name, "detector": str(args.model) if args.model else f"oracle:{args.oracle}"}  # fmt: skip
    ws.write_worksite(args.out, result, inputs, extra)
    s = result.summary
    print(
        f"lifted {s['n_lifted']} of {s['n_detections']} detections, {s['n_tracks']} tracks, "
        f"{s['n_objects']} objects in the model ({s['frames_per_second']:.1f} frames/s) -> {args.out}"
    )
    if s["refusals"]:
        print("refused: " + ", ".join(f"{k} {v}" for k, v in s["refusals"].items()))
    if "precision" in s:
        print(
            f"model vs truth (IoU_vol {config.eval_iou}): precision {s['precision']:.3f}, "
            f"recall {s['recall']:.3f}, F1 {s['f1']:.3f} (tp {s['tp']}, fp {s['fp']}, fn {s['fn']})"
        )
    if args.record:
        from workbench.viz.worksite import record_worksite

        by_id = {f.frame_id: f for f in scene.frames}

        def images(frame_id):
            from workbench.dataio.frame_images import frame_image_path
            from workbench.dataio.images import read_color

            return read_color(frame_image_path(scene, by_id[frame_id], "color"))

        truth = ws.seen_truth(scene, truth_2d, config) if truth_2d is not None else None
        _write_recording(
            args.record, inputs + [args.out],
            lambda path: record_worksite(scene, result, path, images, truth, args.record_frame_step),
        )  # fmt: skip
    return 0


def add_commands(sub, train_kinds) -> None:
    """``train refine3d`` under ``train_kinds`` and ``worksite`` under ``sub``."""
    from workbench.cli.common import COUNT

    rf = train_kinds.add_parser("refine3d", help="the learned 3D box refinement (worksite paper)")
    add_training_options(rf, "generated RGB-D scene folders (with truth)")
    rf.set_defaults(func=cmd_train_refine3d)

    ws = sub.add_parser("worksite", help="RGB-D lifting, tracking and building-model update")
    ws.add_argument("scene", type=Path, help="scene folder (an RGB-D sequence)")
    source = ws.add_mutually_exclusive_group()
    source.add_argument("--model", type=Path, default=None, help="trained 2D detector folder")
    source.add_argument("--oracle", default="default", choices=("perfect", "default", "hard"),
                        help="noisy-oracle preset (without --model)")  # fmt: skip
    ws.add_argument("--lifting", choices=("anchor", "geometric", "learned"), default=None,
                    help="3D box from the anchor: the raw cube, the carved voxels' extent, or "
                    "the learned refinement (default: learned with --refine, else geometric)")  # fmt: skip
    ws.add_argument("--refine", type=Path, default=None, help="trained refinement (train refine3d)")
    ws.add_argument("--no-tracking", action="store_true",
                    help="ablation: every lifted detection goes into the model")  # fmt: skip
    ws.add_argument("--no-merging", action="store_true",
                    help="ablation: no merging of same-class overlapping objects")  # fmt: skip
    ws.add_argument("--min-score", type=UNIT, default=0.3, help="least detection score")
    ws.add_argument("--min-hits", type=COUNT, default=3, help="detections that confirm a track")
    ws.add_argument("--max-misses", type=COUNT, default=3, help="missed frames that drop a track")
    ws.add_argument("--min-iou", type=UNIT, default=0.01, help="least IoU_vol of a track match")
    ws.add_argument("--out", type=Path, required=True, help="output folder to write")
    add_device_options(ws)
    ws.add_argument("--record", type=Path, default=None, help="write a rerun recording (.rrd)")
    ws.add_argument("--record-frame-step", type=COUNT, default=1, help="record every k-th frame")
    ws.set_defaults(func=cmd_worksite)
