"""The `workbench` command.

    workbench info SCENE                       summary of a scene folder
    workbench import FORMAT SRC --out SCENE    convert ScanNet / TUM RGB-D / COLMAP into a scene folder

Bad input ends with one line naming the file, the place and the problem (exit code 2), not a
traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

IMPORT_FORMATS = ("scannet", "tum", "colmap")


def _summary(scene) -> str:
    frames = scene.frames
    n_valid = sum(f.valid for f in frames)
    lines = [
        f"scene      {scene.name}",
        f"source     {scene.source or '-'}",
        f"up axis    {scene.up_axis}",
        f"classes    {', '.join(scene.classes) if scene.classes else '-'}",
        f"frames     {len(frames)} ({n_valid} valid, {len(frames) - n_valid} invalid)",
    ]
    if frames:
        K = frames[0].camera.intrinsics
        lines.append(
            f"camera     {K.width}x{K.height} fx={K.fx:.2f} fy={K.fy:.2f} cx={K.cx:.2f} cy={K.cy:.2f}"
        )
    if scene.mesh is not None:
        mesh = scene.mesh
        n_inst = 0 if mesh.instance_id is None else len(set(mesh.instance_id.tolist()) - {-1})
        lines.append(
            f"mesh       {mesh.n_vertices} vertices, {mesh.n_faces} faces, {n_inst} instances"
        )
    if scene.truth is not None:
        lines.append(f"truth      {len(scene.truth)} boxes")
    return "\n".join(lines)


def cmd_info(args: argparse.Namespace) -> int:
    from workbench.dataio.scene_folder import read_scene

    print(_summary(read_scene(args.scene)))
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from workbench.dataio.scene_folder import write_scene

    src = Path(args.src)
    if args.format == "scannet":
        from workbench.dataio.scannet import read_scannet

        scene = read_scannet(src, frame_step=args.frame_step)
    elif args.format == "tum":
        from workbench.dataio.tum import read_tum_rgbd

        scene = read_tum_rgbd(src, only_existing_images=True)
    else:
        from workbench.dataio.colmap import read_colmap_model

        scene = read_colmap_model(src).to_scene(args.name or src.name, image_root=args.images)
    out = write_scene(scene, args.out)
    print(_summary(scene))
    print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="workbench",
        description="Dataflow workbench for 2D-3D object detection on reconstructions.",
    )
    sub = parser.add_subparsers(dest="command")
    info = sub.add_parser("info", help="summarise a scene folder")
    info.add_argument("scene", type=Path)
    info.set_defaults(func=cmd_info)
    imp = sub.add_parser("import", help="convert a dataset into a scene folder")
    imp.add_argument("format", choices=IMPORT_FORMATS)
    imp.add_argument("src", type=Path, help="scan / sequence / sparse-model folder")
    imp.add_argument("--out", type=Path, required=True, help="scene folder to write")
    imp.add_argument("--frame-step", type=int, default=1, help="ScanNet: keep every N-th frame")
    imp.add_argument("--name", default=None, help="COLMAP: scene name (default: folder name)")
    imp.add_argument(
        "--images", type=Path, default=None, help="COLMAP: folder the image names are relative to"
    )
    imp.set_defaults(func=cmd_import)
    return parser


def main(argv: list[str] | None = None) -> int:
    from workbench.dataio.errors import DataFormatError

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return int(args.func(args))
    except (DataFormatError, FileExistsError) as err:
        print(f"workbench {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
