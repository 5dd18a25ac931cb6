"""``workbench mono3d``, the ship thesis' workflow: 2D detections -> MultiBin -> translation
-> world boxes, camera only or fused with the lidar (MultiBin is trained by ``workbench
train multibin``)."""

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
    table_text,
    workflow_config,
)
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color
from workbench.dataio.lidar import read_scan, read_scan_index
from workbench.dataio.truth import read_truth_tracks
from workbench.pipelines import mono3d
from workbench.pipelines.mono3d import Mono3DConfig

MONO3D_FLAGS = {
    "use_lidar": "use_lidar", "min_score": "min_score",
    "monocular.configurations": "configurations",
}  # fmt: skip


def mono3d_config(args: argparse.Namespace):
    """The run's Mono3DConfig: --config's fields with the flags given on top."""

    args.use_lidar = True if args.lidar else None
    return workflow_config(args, Mono3DConfig, MONO3D_FLAGS)


def cmd_mono3d(args: argparse.Namespace) -> int:

    config = mono3d_config(args)
    source = detection_source(args, oracle=args.oracle, model=args.detector, score=config.min_score)
    inputs = [args.scene, args.multibin, *source.inputs]
    _check_record(args.record, inputs + [args.out])
    run = mono3d.main(
        config, args.scene, args.out, source, multibin=args.multibin, progress=progress_of(args)
    )
    summary, evaluation = run.summary, run.evaluation
    print(f"lifted {summary['n_lifted']} of {summary['n_detections']} detections, {summary['n_tracks']} tracks -> {args.out}")  # fmt: skip
    if summary["refusals"]:
        print("refused: " + ", ".join(f"{k} {v}" for k, v in summary["refusals"].items()))
    if evaluation is not None and len(evaluation):
        print(table_text(evaluation, 3))
    if args.record:
        _record(args, run.scene, run.result, inputs, config.use_lidar)
    return 0


def _record(args, scene, result, inputs, use_lidar: bool) -> None:
    """The run's recording: images, lidar scans and the truth read here (viz reads no files)."""
    from workbench.viz.mono3d import record_mono3d

    by_id = {f.frame_id: f for f in scene.frames}
    index = read_scan_index(scene.root) if use_lidar else None
    rows = {int(r["frame_id"]): r for _, r in index.iterrows()} if index is not None else {}

    def images(frame_id):
        return read_color(frame_image_path(scene, by_id[frame_id], "color"))

    def scans(frame_id):
        row = rows.get(int(frame_id))
        return read_scan(scene.root, row).points_world() if row is not None else None

    truth = read_truth_tracks(scene.root) if scene.root is not None else None
    _write_recording(
        args.record, inputs + [args.out],
        lambda path: record_mono3d(scene, result, path, args.record_frame_step, images,
                                   scans if use_lidar else None, truth),
    )  # fmt: skip


def add_mono3d(parser) -> None:
    """``workbench mono3d SCENE --multibin DIR --out DIR``."""
    parser.add_argument("scene", type=Path, help="scene folder (a camera sequence, lidar optional)")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--detector", type=Path, default=None, help="trained 2D detector folder")
    source.add_argument("--oracle", default="default", choices=("perfect", "default", "hard"),
                        help="noisy-oracle preset (without --detector)")  # fmt: skip
    parser.add_argument("--multibin", type=Path, required=True, help="trained MultiBin (train multibin)")  # fmt: skip
    parser.add_argument("--lidar", action="store_true", help="fuse the scene's lidar scans")

    def default(field: str) -> str:
        return config_default("workbench.pipelines.mono3d", "Mono3DConfig", field)

    parser.add_argument("--configurations", type=int, choices=(256, 1024, 4096), default=None,
                    help="correspondence-constraint configurations (Eq. 3.19-3.25)"
                    + default("monocular.configurations"))  # fmt: skip
    parser.add_argument("--min-score", type=UNIT, default=None,
                    help="least detection score" + default("min_score"))  # fmt: skip
    add_config_option(parser, "Mono3DConfig (monocular, lidar, use_lidar, fusion, tracking, ...)")
    parser.add_argument("--out", type=Path, required=True, help="output folder to write")
    add_device_options(parser)
    parser.add_argument("--record", type=Path, default=None, help="write a rerun recording (.rrd)")
    parser.add_argument(
        "--record-frame-step", type=COUNT, default=1, help="record every k-th frame"
    )
    parser.set_defaults(func=cmd_mono3d)
