"""The `workbench` command.

    workbench info SCENE|MODEL                 summary of a scene or a model folder
    workbench import FORMAT SRC --out SCENE    convert ScanNet / TUM RGB-D / COLMAP into a scene folder
                                               (TUM: --mesh tsdf fuses the depth frames into a mesh)
    workbench recipe NAME --preset tiny|default --seed N --out DIR
    workbench scenes FOLDER...                 render the missing ones of scenes named RECIPE[_PRESET]_sSEED
    workbench labels SCENE_DIR... --out DIR [--config FILE] [--workers N] [--force]
    workbench backproject SCENE (--detections FILE | --model DIR | --oracle PRESET) --method M --merge-iou X --out DIR
    workbench train detector DATA... --out DIR [--val DATA...] [--config FILE] [--epochs N] [--device cpu|cuda]
    workbench pair-crops CROPS --first-stage MODEL  a crop stage validated after its first stage
    workbench detect SCENE --model DIR --out results.json
    workbench evaluate GT.json DETECTIONS.json [--metric coco|voc07|voc] [--iou ...] [--out SUMMARY.json]
    workbench calibrate IMAGES... --board COLSxROWS --square SIZE --out camera.json
    workbench reconstruct IMAGES... --camera camera.json --out SCENE [--backend two_view|pycolmap]

Bad input ends with one line naming the file, the place and the problem (exit code 2), not a
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings
from importlib import metadata

from workbench.cli.common import Parser, add_quiet_everywhere, set_quiet
from workbench.dataio.errors import DataFormatError, OutputError

# Every command by name: (the module that defines it, the function that adds its arguments
# to its parser, its one-line help). A run imports only its own command's module, so each
# command module imports what it needs at its top and ``workbench --help`` stays fast.
COMMANDS = {
    "info": ("scenes", "add_info", "summarise a scene folder or a model folder"),
    "import": ("scenes", "add_import", "convert a dataset into a scene folder"),
    "export": ("scenes", "add_export", "write a scene folder's cameras for another tool (Metashape's cameras.xml)"),
    "recipe": ("scenes", "add_recipe", "generate a procedural scene (the embedded default data)"),
    "scenes": ("scenes", "add_scenes", "render the missing scenes of folders named RECIPE[_PRESET]_sSEED, one bar over all"),
    "labels": ("labels", "add_labels", "label scenes: boxes, 9 control points per frame, filters"),
    "backproject": ("backproject", "add_backproject", "lift 2D detections onto the mesh, merge across views, evaluate"),
    "evaluate": ("evaluate", "add_evaluate", "AP of COCO-format detections against COCO ground truth"),
    "train": ("train", "add_train", "train a model on label datasets or scene folders"),
    "pair-crops": ("train", "add_pair_crops", "validate a trained crop stage after a keypoint model; record the pairing"),
    "localisation": ("localisation", "add_localisation", "camera poses from predicted control points + PnP"),
    "worksite": ("worksite", "add_worksite", "RGB-D lifting, tracking and building-model update"),
    "priors": ("worksite", "add_priors", "class size priors from scenes' truth (for the geometric lifting)"),
    "box-quality": ("worksite", "add_box_quality", "a learned quality score of lifted 3D boxes, fitted on scenes' truth"),
    "mono3d": ("mono3d", "add_mono3d", "monocular 3D boxes, camera only or fused with lidar"),
    "detect": ("models", "add_detect", "run a trained detector on a scene -> COCO results"),
    "calibrate": ("sfm", "add_calibrate", "calibrate a camera from chessboard images"),
    "reconstruct": ("sfm", "add_reconstruct", "reconstruct a scene folder from calibrated images"),
}  # fmt: skip
# Earlier names that still run their command (shown beside it in the help).
ALIASES = {"localize": "localisation"}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser with every command listed; the arguments of ``command`` alone (its module
    imported), or of every command when None (``--help`` of each, the tests)."""
    parser = Parser(
        prog="workbench",
        description="Dataflow workbench for 2D-3D object detection on reconstructions.",
    )
    parser.add_argument(
        "--version", action="version", version=f"workbench {metadata.version('workbench')}"
    )
    sub = parser.add_subparsers(dest="command")
    command = ALIASES.get(command, command)
    for name, (module, add, help_text) in COMMANDS.items():
        child = sub.add_parser(name, help=help_text, aliases=[a for a, n in ALIASES.items() if n == name])  # fmt: skip
        if command is None or name == command:
            getattr(importlib.import_module(f"workbench.cli.{module}"), add)(child)
    add_quiet_everywhere(parser)
    return parser


def _command_of(argv: list[str]) -> str:
    """The command ``argv`` names: its first argument that is not an option ("" when there
    is none: the top-level help or version)."""
    return next((arg for arg in argv if not arg.startswith("-")), "")


def _one_line_warning(prefix: str):
    """A ``warnings.formatwarning`` of one line, ``prefix message (Category)``: a person reads
    what happened, not the library's source line that warned (numpy prints ``x = a / b``
    under an overflow). WORKBENCH_TRACEBACK=1 keeps Python's own format. (The format, not
    ``showwarning``: recording warnings, as tests do, keeps working.)"""
    if os.environ.get("WORKBENCH_TRACEBACK"):
        return warnings.formatwarning

    def format_warning(message, category, filename, lineno, line=None):
        text = " ".join(str(message).split())
        return f"{prefix} {text} ({category.__name__})\n"

    return format_warning


def main(argv: list[str] | None = None) -> int:
    """Run the command; bad input, refused outputs and file-system errors end in one line on
    stderr and exit code 2, never a traceback (set WORKBENCH_TRACEBACK=1 to see one)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_of(argv))
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    prefix = f"workbench {args.command}: error:"
    set_quiet(getattr(args, "quiet", False))
    formatwarning = warnings.formatwarning
    warnings.formatwarning = _one_line_warning(f"workbench {args.command}: warning:")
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
    finally:
        warnings.formatwarning = formatwarning


if __name__ == "__main__":
    sys.exit(main())
