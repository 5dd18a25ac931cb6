"""The `workbench` command.

    workbench info SCENE                       summary of a scene folder
    workbench import FORMAT SRC --out SCENE    convert ScanNet / TUM RGB-D / COLMAP into a scene folder
                                               (TUM: --mesh tsdf fuses the depth frames into a mesh)
    workbench recipe NAME --preset tiny|default --seed N --out DIR
    workbench labels SCENE_DIR... --out DIR [--config FILE] [--workers N] [--force]
    workbench backproject SCENE (--detections FILE | --model DIR | --oracle PRESET) --method M --merge-iou X --out DIR
    workbench train detector DATA... --out DIR [--val DATA...] [--config FILE] [--epochs N] [--device cpu|cuda]
    workbench detect SCENE --model DIR --out results.json
    workbench evaluate GT.json DETECTIONS.json [--metric coco|voc07|voc] [--iou ...] [--out SUMMARY.json]
    workbench calibrate IMAGES... --board COLSxROWS --square SIZE --out camera.json
    workbench reconstruct IMAGES... --camera camera.json --out SCENE [--backend two_view|pycolmap]

Bad input ends with one line naming the file, the place and the problem (exit code 2), not a
traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from workbench.cli import labels as labels_commands
from workbench.cli import models
from workbench.cli import sfm as sfm_commands
from workbench.cli.common import (
    COUNT,
    POSITIVE,
    UNIT,
    Parser,
    _check_record,
    _media,
    _number,
    _write_recording,
    add_config_option,
    add_quiet_everywhere,
    config_default,
    detection_source,
    executor_of,
    progress_of,
    say,
    set_quiet,
    step,
    workflow_config,
)

IMPORT_FORMATS = ("scannet", "tum", "colmap")
# Stage recordings log the colour image (as JPEG); depth and instance images stay in the
# scene folder (``recipe`` / ``import --record`` record them), which keeps review
# recordings of hundreds of frames to tens of MB.
from workbench.cli.labels import RECORDED_IMAGES  # noqa: E402


def cmd_info(args: argparse.Namespace) -> int:
    from workbench.dataio.scene_folder import describe, read_scene

    print(describe(read_scene(args.scene)))
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from workbench.dataio.scene_folder import describe, read_scene, write_scene

    src = Path(args.src)
    if args.mesh != "none" and args.format != "tum":
        raise ValueError(f"--mesh {args.mesh} is for RGB-D sequences (tum), not {args.format}")
    if args.format == "scannet":
        from workbench.dataio.scannet import read_scannet

        scene = read_scannet(src, frame_step=args.frame_step)
    elif args.format == "tum":
        from workbench.dataio.tum import read_tum_rgbd

        scene = read_tum_rgbd(src, only_existing_images=True)
        if args.mesh == "tsdf":
            from workbench.pipelines.rgbd import mesh_from_depth
            from workbench.sfm.tsdf import TsdfConfig

            config = TsdfConfig(voxel_length=args.voxel, depth_trunc=args.depth_trunc,
                                frame_step=args.frame_step)  # fmt: skip
            with step(
                f"TSDF fusion of {len(scene.frames)} depth frames ({args.voxel * 100:g} cm voxels)"
            ):
                scene = mesh_from_depth(scene, config, progress=not args.quiet)
    else:
        from workbench.dataio.colmap import read_colmap_model

        scene = read_colmap_model(src).to_scene(args.name or src.name, image_root=args.images)
    inputs = [src] + ([args.images] if getattr(args, "images", None) else [])
    _check_record(args.record, inputs + [args.out])
    out = write_scene(scene, args.out, inputs=inputs)
    print(describe(scene))
    say(f"wrote {out}")
    if args.record:
        from workbench.viz import record_scene

        scene = read_scene(out)
        _write_recording(
            args.record, inputs + [out], lambda path: record_scene(scene, path, _media(scene))
        )
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    import json

    from workbench.dataio.atomic import check_output_file, is_workbench_json, owned_file
    from workbench.dataio.coco import coco_to_voc_tables, read_coco, read_coco_results

    inputs = [args.gt, args.detections]
    if args.out:
        check_output_file(args.out, inputs, is_workbench_json, "--out", "summary JSON")
    gt = read_coco(args.gt)
    results = read_coco_results(args.detections, gt)
    if args.metric == "coco":
        from workbench.evaluate.coco import CocoEvalConfig, evaluate_coco

        config = CocoEvalConfig(iou_thresholds=tuple(args.iou)) if args.iou else CocoEvalConfig()
        result = evaluate_coco(gt, results, config)
        for name, value in result.stats.items():
            print(f"{name:<6} {value:8.4f}")
        per_class = result.per_class()
        print(per_class.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
        summary = {
            "written_by": "workbench evaluate",
            "metric": "coco",
            **result.stats,
            "per_class": dict(zip(per_class["class"], per_class["AP"], strict=True)),
        }
    else:
        from workbench.evaluate.voc import mean_ap_over_thresholds

        thresholds = tuple(args.iou) if args.iou else (0.5,)
        gt_table, det_table = coco_to_voc_tables(gt, results)
        table = mean_ap_over_thresholds(gt_table, det_table, thresholds, args.metric)
        print(table.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
        overall = table[table["class"] == "mAP"].iloc[0]
        per_class = table[table["class"] != "mAP"].set_index("class")
        summary = {
            "written_by": "workbench evaluate",
            "metric": args.metric,
            "iou_thresholds": list(thresholds),
            "mAP": float(overall["mean"]),
            "per_class": {
                str(k): {c: float(v) for c, v in row.items()} for k, row in per_class.iterrows()
            },
        }
    if args.out:
        with owned_file(args.out, inputs, is_workbench_json, "--out", "summary JSON") as tmp:
            tmp.write_text(json.dumps(summary, indent=2, allow_nan=True) + "\n")
        say(f"wrote {args.out}")
    return 0


def cmd_recipe(args: argparse.Namespace) -> int:
    import time

    import data_recipes
    from workbench.dataio.atomic import check_output_dir
    from workbench.dataio.scene_folder import describe, read_scene

    check_output_dir(args.out, "scene")
    _check_record(args.record, [args.out])
    start = time.perf_counter()
    out = data_recipes.run(
        args.name, args.out, preset=args.preset, seed=args.seed, progress=not args.quiet
    )
    scene = read_scene(out)
    print(describe(scene))
    say(f"wrote {out} in {time.perf_counter() - start:.1f} s")
    if args.record:
        from workbench.viz import record_scene

        _write_recording(args.record, [out], lambda path: record_scene(scene, path, _media(scene)))
    return 0


BACKPROJECT_FLAGS = {
    "lift.method": "method", "merge_iou": "merge_iou", "lift.dense_step_px": "dense_step",
    "lift.component_gap": "component_gap",
}  # fmt: skip


def cmd_backproject(args: argparse.Namespace) -> int:
    from workbench.pipelines import backprojection as bp

    config = workflow_config(args, bp.BackprojectConfig, BACKPROJECT_FLAGS)
    source = detection_source(args, oracle=args.oracle, results=args.detections, model=args.model)
    inputs = [args.scene, *source.inputs]
    _check_record(args.record, inputs + [args.out])
    run = bp.main(
        config, args.scene, args.out, source, executor=executor_of(args),
        frames_per_task=args.frames_per_task, progress=progress_of(args),
    )  # fmt: skip
    print_summary(run.result.summary(), BACKPROJECT_SUMMARY)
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
            print(f"{key:<16} {value:.4f}" if isinstance(value, float) else f"{key:<16} {value}")
    print(f"rays             {summary['rays']}")
    if "counts" in summary:
        print(f"objects          {summary['counts']}")


def _record_backprojection(args, run, inputs) -> None:
    from workbench.pipelines import backprojection as bp
    from workbench.viz import record_backprojection
    from workbench.viz.common import describe_frames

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


def build_parser() -> argparse.ArgumentParser:
    from importlib import metadata

    parser = Parser(
        prog="workbench",
        description="Dataflow workbench for 2D-3D object detection on reconstructions.",
    )
    parser.add_argument(
        "--version", action="version", version=f"workbench {metadata.version('workbench')}"
    )
    sub = parser.add_subparsers(dest="command")
    info = sub.add_parser("info", help="summarise a scene folder")
    info.add_argument("scene", type=Path, help="scene folder")
    info.set_defaults(func=cmd_info)
    imp = sub.add_parser("import", help="convert a dataset into a scene folder")
    imp.add_argument("format", choices=IMPORT_FORMATS)
    imp.add_argument("src", type=Path, help="scan / sequence / sparse-model folder")
    imp.add_argument("--out", type=Path, required=True, help="scene folder to write")
    imp.add_argument(
        "--frame-step",
        type=COUNT,
        default=1,
        help="ScanNet: keep every N-th frame; TUM --mesh tsdf: fuse every N-th frame",
    )
    imp.add_argument(
        "--mesh",
        choices=("none", "tsdf"),
        default="none",
        help="TUM: fuse the depth frames into a mesh (Open3D's scalable TSDF volume)",
    )
    imp.add_argument("--voxel", type=POSITIVE, default=0.01, help="--mesh tsdf: voxel size (m)")
    imp.add_argument(
        "--depth-trunc", type=POSITIVE, default=4.0, help="--mesh tsdf: farthest depth fused (m)"
    )
    imp.add_argument("--name", default=None, help="COLMAP: scene name (default: folder name)")
    imp.add_argument(
        "--images", type=Path, default=None, help="COLMAP: folder the image names are relative to"
    )
    imp.add_argument(
        "--record", type=Path, default=None, help="write a rerun recording (.rrd) of the scene"
    )
    imp.set_defaults(func=cmd_import)
    rec = sub.add_parser("recipe", help="generate a procedural scene (the embedded default data)")
    rec.add_argument("name", choices=("indoor_rooms", "reef_survey", "worksite_rgbd", "harbour"))
    rec.add_argument(
        "--preset",
        choices=("tiny", "default", "train"),
        default="default",
        help="scene size (train: the harbour's MultiBin training data)",
    )
    rec.add_argument("--seed", type=_number(int, minimum=0), default=0, help="random seed")
    rec.add_argument(
        "--out", type=Path, required=True, help="scene folder to write (replaced atomically)"
    )
    rec.add_argument(
        "--record", type=Path, default=None, help="write a rerun recording (.rrd) of the scene"
    )
    rec.set_defaults(func=cmd_recipe)
    labels_commands.add_commands(sub)
    bp = sub.add_parser(
        "backproject", help="lift 2D detections onto the mesh, merge across views, evaluate"
    )
    bp.add_argument("scene", type=Path, help="scene folder")
    src = bp.add_mutually_exclusive_group(required=True)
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

    bp.add_argument(
        "--method",
        choices=("core", "dense", "faces", "faces_cc"),
        default=None,
        help="how a detection becomes a 3D box (docs/workflows/backprojection.md)"
        + default("lift.method"),
    )
    bp.add_argument("--merge-iou", type=UNIT, default=None,
                    help="3D IoU to merge views, in [0, 1]" + default("merge_iou"))  # fmt: skip
    bp.add_argument("--dense-step", type=POSITIVE, default=None,
                    help="pixels between dense rays" + default("lift.dense_step_px"))  # fmt: skip
    bp.add_argument(
        "--component-gap",
        type=_number(float, minimum=0.0),
        default=None,
        help="faces_cc: join same-class parts closer than this (scene units; 0: shared "
        "vertices)" + default("lift.component_gap"),
    )
    add_config_option(bp, "BackprojectConfig (lift, merge_iou, box_fit)")
    bp.add_argument("--out", type=Path, required=True, help="result folder to write")
    bp.add_argument(
        "--score-threshold", type=UNIT, default=None, help="--model: default the model's"
    )
    models.add_device_options(bp)
    bp.add_argument("--record", type=Path, default=None, help="write a rerun recording (.rrd)")
    bp.add_argument("--record-frame-step", type=COUNT, default=1, help="record every N-th frame")
    labels_commands.add_executor_options(
        bp, "casting tasks in parallel (1: in this process; processes or Ray CPUs)"
    )
    bp.add_argument("--frames-per-task", type=COUNT, default=32, help="frames per casting task")
    bp.set_defaults(func=cmd_backproject, workers=1)
    ev = sub.add_parser("evaluate", help="AP of COCO-format detections against COCO ground truth")
    ev.add_argument("gt", type=Path, help="COCO ground-truth JSON")
    ev.add_argument("detections", type=Path, help="COCO result JSON (list of detections)")
    ev.add_argument(
        "--metric", choices=("coco", "voc07", "voc"), default="coco", help="AP definition"
    )
    ev.add_argument(
        "--iou",
        type=UNIT,
        nargs="+",
        default=None,
        help="IoU thresholds (coco: replaces .50:.05:.95)",
    )
    ev.add_argument("--out", type=Path, default=None, help="write the summary numbers as JSON")
    ev.set_defaults(func=cmd_evaluate)
    models.add_commands(sub)
    sfm_commands.add_commands(sub)
    add_quiet_everywhere(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command; bad input, refused outputs and file-system errors end in one line on
    stderr and exit code 2, never a traceback (set WORKBENCH_TRACEBACK=1 to see one)."""
    from workbench.dataio.errors import DataFormatError, OutputError

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    prefix = f"workbench {args.command}: error:"
    set_quiet(getattr(args, "quiet", False))
    try:
        code = int(args.func(args))
        sys.stdout.flush()  # inside the try: a closed pipe is found here, not at exit
        return code
    except BrokenPipeError:
        # The reader went away (``workbench evaluate ... | head``): stop quietly. Python
        # would report the failed flush of stdout at exit, so point it at /dev/null.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        print(
            f"workbench {args.command}: interrupted (outputs are old or new, never partial)",
            file=sys.stderr,
        )
        return 130
    except (DataFormatError, OutputError, FileExistsError, ValueError) as err:
        if os.environ.get("WORKBENCH_TRACEBACK"):
            raise
        print(f"{prefix} {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if os.environ.get("WORKBENCH_TRACEBACK"):
            raise
        where = f"{err.filename}: " if err.filename else ""
        print(f"{prefix} {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except Exception as err:  # a bug of ours: still one line, with the way to the traceback
        if os.environ.get("WORKBENCH_TRACEBACK"):
            raise
        print(
            f"workbench {args.command}: internal error: {type(err).__name__}: {err} "
            "(run again with WORKBENCH_TRACEBACK=1 for the traceback, and report it)",
            file=sys.stderr,
        )
        return 3


if __name__ == "__main__":
    sys.exit(main())
