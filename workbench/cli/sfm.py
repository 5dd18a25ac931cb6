"""The reconstruction commands: ``workbench calibrate`` (a chessboard -> camera.json and
OpenCV's YAML) and ``workbench reconstruct`` (images -> a scene folder)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from workbench.cli.common import (
    COUNT,
    POSITIVE,
    _check_record,
    _number,
    _write_recording,
    add_config_option,
    config_default,
    progress_of,
    say,
    table_text,
    workflow_config,
)
from workbench.pipelines import calibration
from workbench.pipelines.reconstruct import ReconstructConfig, main
from workbench.sfm.calibrate import ChessboardConfig
from workbench.sfm.two_view import TwoViewConfig


def _board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected COLSxROWS inner corners (9x6), got {text!r}"
        ) from None
    if cols < 2 or rows < 2:
        raise argparse.ArgumentTypeError(f"a board needs at least 2x2 inner corners, got {text}")
    return cols, rows


def cmd_calibrate(args: argparse.Namespace) -> int:
    config = ChessboardConfig(
        *args.board, args.square, fix_aspect_ratio=args.fix_aspect_ratio,
        zero_tangential=args.zero_tangential, fix_k3=args.fix_k3,
        subpix_half_window=args.subpix_window,
    )  # fmt: skip
    yaml_path = calibration.yaml_path_for(args.out, args.yaml)
    result = calibration.main(config, list(args.images), args.out, yaml_path, progress=progress_of(args))  # fmt: skip
    K, d = result.camera.intrinsics, result.camera.distortion
    print(f"fx {K.fx:.4f}  fy {K.fy:.4f}  cx {K.cx:.4f}  cy {K.cy:.4f}  ({K.width}x{K.height})")
    print(f"k1 {d.k1:.6f}  k2 {d.k2:.6f}  p1 {d.p1:.6f}  p2 {d.p2:.6f}  k3 {d.k3:.6f}")
    print(f"RMS reprojection error {result.rms:.4f} px over {len(result.used)} images")
    table = result.per_image[["name", "found", "error_px", "reason"]]
    print(table_text(table))
    say(f"wrote {args.out} and {yaml_path}")
    return 0


RECONSTRUCT_FLAGS = {
    "backend": "backend", "baseline": "baseline", "known_length": "known_length",
    "two_view.median_kernel": "median", "two_view.gaussian_kernel": "gaussian",
    "two_view.detector": "detector", "two_view.descriptor": "descriptor",
    "two_view.fast_threshold": "fast_threshold", "two_view.essential": "essential",
    "two_view.ratio": "ratio", "two_view.ransac_px": "ransac_px",
}  # fmt: skip


def reconstruct_config(args: argparse.Namespace):
    """The run's ReconstructConfig: --config's fields, --preset paper's two-view settings,
    then the flags given."""
    if args.known_length:
        args.known_length = tuple(args.known_length)

    def preset(config):
        if args.preset == "paper":
            return dataclasses.replace(config, two_view=TwoViewConfig.paper())
        return config

    return workflow_config(args, ReconstructConfig, RECONSTRUCT_FLAGS, base=preset)


def cmd_reconstruct(args: argparse.Namespace) -> int:

    config = reconstruct_config(args)
    inputs = list(args.images) + [args.camera]
    _check_record(args.record, inputs + [args.out])
    result, images = main(
        config, args.images, args.out, args.camera, name=args.name, classes=tuple(args.classes),
        progress=progress_of(args),
    )  # fmt: skip
    out = args.out
    counts = result.report["counts"]
    print(
        " ".join(f"{k} {v:.1f}" if isinstance(v, float) else f"{k} {v}" for k, v in counts.items())
    )
    print(f"frames {len(result.scene.frames)}  mesh {result.scene.mesh.n_vertices} vertices, "
          f"{result.scene.mesh.n_faces} faces  scale {result.report['scale']}")  # fmt: skip
    for row in result.report.get("unregistered", []):
        print(f"not registered: {row['name']}: {row['reason']}")
    say(f"wrote {out}")
    if args.record:
        from workbench.viz.sfm import record_reconstruction  # rerun: loaded only when recording

        _write_recording(
            args.record, inputs + [out], lambda path: record_reconstruction(result, images, path)
        )
    return 0


def add_calibrate(parser) -> None:
    """``workbench calibrate IMAGES... --out camera.json``."""
    parser.add_argument("images", nargs="+", type=Path, help="chessboard images")
    parser.add_argument("--board", type=_board, default="9x6", help="inner corners COLSxROWS")
    parser.add_argument("--square", type=POSITIVE, default=0.025, help="square side (metres)")
    parser.add_argument("--out", type=Path, required=True, help="camera.json to write")
    parser.add_argument("--yaml", type=Path, default=None,
                     help="OpenCV calibration YAML to write (default: --out with .yml)")  # fmt: skip
    parser.add_argument("--fix-aspect-ratio", action="store_true", help="fx = fy")
    parser.add_argument("--zero-tangential", action="store_true", help="p1 = p2 = 0")
    parser.add_argument("--fix-k3", action="store_true", help="k3 = 0")
    parser.add_argument("--subpix-window", type=COUNT, default=11,
                     help="half side of cornerSubPix's search window (px)")  # fmt: skip
    parser.set_defaults(func=cmd_calibrate)


def add_reconstruct(parser) -> None:
    """``workbench reconstruct IMAGES... --camera camera.json --out SCENE``."""
    parser.add_argument("images", nargs="+", type=Path, help="images (two_view: exactly two)")
    parser.add_argument("--camera", type=Path, required=True, help="camera.json or OpenCV YAML")
    parser.add_argument("--out", type=Path, required=True, help="scene folder to write")
    parser.add_argument("--backend", choices=("two_view", "pycolmap"), default=None,
                    help="the SfM paper's two-view pipeline or COLMAP's incremental mapping"
                    + config_default("workbench.pipelines.reconstruct", "ReconstructConfig", "backend"))  # fmt: skip
    parser.add_argument("--baseline", type=POSITIVE, default=None,
                    help="metres between the first two cameras (default: arbitrary scale)")  # fmt: skip
    parser.add_argument("--known-length", type=float, nargs=5, default=None,
                    metavar=("U1", "V1", "U2", "V2", "METRES"),
                    help="the surface points under two pixels of the first image are METRES apart")  # fmt: skip
    parser.add_argument(
        "--name", default=None, help="scene name (default: the --out folder's name)"
    )
    parser.add_argument("--classes", nargs="+", default=(), metavar="NAME",
                    help="the scene's classes, in the order of the detector's category ids")  # fmt: skip
    parser.add_argument("--preset", choices=("default", "paper"), default="default",
                    help="two_view settings: measured best (or --config's), or the paper's pipeline")  # fmt: skip
    add_config_option(
        parser, "ReconstructConfig (backend, two_view, colmap, baseline, known_length)"
    )
    odd = _number(int, minimum=0)
    parser.add_argument("--median", type=odd, default=None, help="median filter size (0: off)")
    parser.add_argument("--gaussian", type=odd, default=None, help="Gaussian filter size (0: off)")
    parser.add_argument("--detector", choices=("fast", "orb", "sift"), default=None)
    parser.add_argument("--descriptor", choices=("orb", "sift"), default=None)
    parser.add_argument("--fast-threshold", type=COUNT, default=None)
    parser.add_argument("--essential", choices=("fundamental", "direct"), default=None,
                    help="E = K^T F K from RANSAC's F, or the five-point method")  # fmt: skip
    parser.add_argument("--ratio", type=_number(float, above=0.0, maximum=1.0), default=None,
                    help="Lowe's ratio test")  # fmt: skip
    parser.add_argument("--ransac-px", type=POSITIVE, default=None, help="RANSAC threshold (px)")
    parser.add_argument("--record", type=Path, default=None, help="write a rerun recording (.rrd)")
    parser.set_defaults(func=cmd_reconstruct)
