"""``workbench evaluate``: AP of COCO-format detections against COCO ground truth (COCO
AP@[.5:.95], VOC 11-point or all-point AP at given IoUs), or against a scene folder's
instance masks (the truth ``workbench detect`` scores against)."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.cli.common import UNIT, say, table_text
from workbench.dataio.atomic import check_output_file, is_workbench_json, owned_file
from workbench.dataio.coco import coco_to_voc_tables, read_coco, read_coco_results
from workbench.dataio.summary_json import summary_text
from workbench.evaluate.coco import CocoEvalConfig, evaluate_coco
from workbench.evaluate.voc import mean_ap_over_thresholds


def cmd_evaluate(args: argparse.Namespace) -> int:

    inputs = [args.gt, args.detections]
    if args.out:
        check_output_file(args.out, inputs, is_workbench_json, "--out", "summary JSON")
    if args.gt.is_dir():
        return _evaluate_on_scene(args, inputs)
    gt = read_coco(args.gt)
    results = read_coco_results(args.detections, gt)
    print(f"truth: {args.gt}'s {len(gt.annotations)} annotations on {len(gt.images)} images "
          "(a label dataset's coco.json holds only the labels its filters kept)")  # fmt: skip
    if args.metric == "coco":
        config = CocoEvalConfig(iou_thresholds=tuple(args.iou)) if args.iou else CocoEvalConfig()
        result = evaluate_coco(gt, results, config)
        for name, value in result.stats.items():
            print(f"{name:<6} {value:8.4f}")
        per_class = result.per_class()
        print(table_text(per_class))
        summary = {
            "written_by": "workbench evaluate",
            "metric": "coco",
            **result.stats,
            "per_class": dict(zip(per_class["class"], per_class["AP"], strict=True)),
        }
    else:
        thresholds = tuple(args.iou) if args.iou else (0.5,)
        gt_table, det_table = coco_to_voc_tables(gt, results)
        table = mean_ap_over_thresholds(gt_table, det_table, thresholds, args.metric)
        print(table_text(table))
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
            tmp.write_text(summary_text(summary))
        say(f"wrote {args.out}")
    return 0


def _evaluate_on_scene(args: argparse.Namespace, inputs) -> int:
    """COCO AP against a scene folder's instance masks (``pipelines.detection.evaluate_scene``):
    the results' category k is the scene's class k - 1, as ``workbench detect`` writes them."""
    from workbench.dataio.coco import detections_from_results
    from workbench.dataio.scene_folder import read_scene
    from workbench.pipelines.detection import evaluate_scene

    if args.metric != "coco" or args.iou:
        raise ValueError("against a scene folder, evaluate scores COCO AP at its thresholds (no --metric voc, no --iou)")  # fmt: skip
    scene = read_scene(args.gt, load_mesh=False)
    detections = detections_from_results(read_coco_results(args.detections), scene.classes, args.detections)  # fmt: skip
    evaluation = evaluate_scene(scene, detections)
    if evaluation is None:
        raise ValueError(f"{args.gt}: the scene has no truth with instance masks to score against")
    result = evaluation.result
    print(f"truth: the tight boxes of {args.gt}'s instance masks, {len(evaluation.truth)} object-frames of 50 pixels or more")  # fmt: skip
    for name, value in result.stats.items():
        print(f"{name:<6} {value:8.4f}")
    per_class = result.per_class()
    print(table_text(per_class))
    if args.out:
        summary = {"written_by": "workbench evaluate", "metric": "coco", "truth": "instance masks", **result.stats,
                   "per_class": dict(zip(per_class["class"], per_class["AP"], strict=True))}  # fmt: skip
        with owned_file(args.out, inputs, is_workbench_json, "--out", "summary JSON") as tmp:
            tmp.write_text(summary_text(summary))
        say(f"wrote {args.out}")
    return 0


def add_evaluate(parser) -> None:
    """``workbench evaluate GT.json|SCENE DETECTIONS.json``."""
    parser.add_argument(
        "gt", type=Path, help="COCO ground-truth JSON, or a scene folder (its instance masks)"
    )
    parser.add_argument("detections", type=Path, help="COCO result JSON (list of detections)")
    parser.add_argument(
        "--metric", choices=("coco", "voc07", "voc"), default="coco", help="AP definition"
    )
    parser.add_argument(
        "--iou",
        type=UNIT,
        nargs="+",
        default=None,
        help="IoU thresholds (coco: replaces .50:.05:.95)",
    )
    parser.add_argument("--out", type=Path, default=None, help="write the summary numbers as JSON")
    parser.set_defaults(func=cmd_evaluate)
