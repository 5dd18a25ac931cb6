"""``workbench info``, ``workbench import`` (ScanNet, TUM RGB-D, COLMAP into a scene
folder), ``workbench recipe`` (a procedural scene) and ``workbench scenes`` (the missing
ones of a list of procedural scenes, under one progress bar)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from tqdm import tqdm

import data_recipes
from workbench.cli.common import (
    COUNT,
    POSITIVE,
    _check_record,
    _media,
    _number,
    _write_recording,
    say,
    step,
)
from workbench.dataio.atomic import check_output_dir, output_kind
from workbench.dataio.colmap import read_colmap_model
from workbench.dataio.scannet import read_scannet
from workbench.dataio.scene_folder import describe, read_scene, write_scene
from workbench.dataio.tum import read_tum_rgbd
from workbench.pipelines.rgbd import mesh_from_depth
from workbench.sfm.tsdf import TsdfConfig

IMPORT_FORMATS = ("scannet", "tum", "colmap", "metashape")


def cmd_info(args: argparse.Namespace) -> int:

    if output_kind(args.scene) == "model":
        from workbench.pipelines.train import describe_model

        print(describe_model(Path(args.scene)))
        return 0
    print(describe(read_scene(args.scene)))
    return 0


def cmd_import(args: argparse.Namespace) -> int:

    src = Path(args.src)
    face_labels = None
    if args.mesh_file is not None and args.format != "metashape":
        raise ValueError(f"--mesh-file is for Metashape projects, not {args.format}")
    if args.face_labels is not None and args.format != "metashape":
        raise ValueError(f"--face-labels is for Metashape projects, not {args.format}")
    if args.mesh != "none" and args.format != "tum":
        raise ValueError(f"--mesh {args.mesh} is for RGB-D sequences (tum), not {args.format}")
    if args.format == "scannet":
        scene = read_scannet(src, frame_step=args.frame_step)
    elif args.format == "tum":
        scene = read_tum_rgbd(src, only_existing_images=True)
        if args.mesh == "tsdf":
            config = TsdfConfig(voxel_length=args.voxel, depth_trunc=args.depth_trunc,
                                frame_step=args.frame_step)  # fmt: skip
            with step(
                f"TSDF fusion of {len(scene.frames)} depth frames ({args.voxel * 100:g} cm voxels)"
            ):
                scene = mesh_from_depth(scene, config, progress=not args.quiet)
    elif args.format == "metashape":
        if args.images is None:
            raise ValueError("import metashape needs --images DIR (the photos the cameras name)")
        from workbench.dataio.metashape import metashape_scene

        scene, skipped, face_class = metashape_scene(
            src, args.images, args.mesh_file, args.name or Path(args.out).name, args.face_labels
        )
        if face_class is not None:
            face_labels = {"face_class_id": face_class}
        for label, reason in skipped:
            say(f"left out {label}: {reason}")
    else:
        scene = read_colmap_model(src).to_scene(args.name or src.name, image_root=args.images)
    inputs = [src] + [p for p in (args.images, args.mesh_file, args.face_labels) if p]
    _check_record(args.record, inputs + [args.out])
    out = write_scene(scene, args.out, inputs=inputs, face_labels=face_labels)
    print(describe(scene))
    say(f"wrote {out}")
    if args.record:
        from workbench.viz import record_scene  # rerun: loaded only when recording

        scene = read_scene(out)
        _write_recording(
            args.record, inputs + [out], lambda path: record_scene(scene, path, _media(scene))
        )
    return 0


def cmd_recipe(args: argparse.Namespace) -> int:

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
        from workbench.viz import record_scene  # rerun: loaded only when recording

        _write_recording(args.record, [out], lambda path: record_scene(scene, path, _media(scene)))
    return 0


def cmd_scenes(args: argparse.Namespace) -> int:
    for folder in args.folders:  # render_scenes checks every name before its first render
        if not (folder / "scene.json").is_file():
            check_output_dir(folder, "scene")
    start = time.perf_counter()
    # Messages above the bars, not through them.
    write = (lambda message: None) if args.quiet else (lambda message: tqdm.write(message, file=sys.stderr))  # fmt: skip
    rendered = data_recipes.render_scenes(args.folders, progress=not args.quiet, say=write)
    print(f"{len(rendered)} of {len(args.folders)} scenes rendered in {time.perf_counter() - start:.0f} s")  # fmt: skip
    return 0


def add_scenes(parser) -> None:
    """``workbench scenes FOLDER...``."""
    parser.add_argument(
        "folders",
        nargs="+",
        type=Path,
        metavar="FOLDER",
        help="scene folders named RECIPE[_PRESET]_sSEED (no preset: default), such as "
        "data/scenes/reef_survey_s0 or data/scenes/harbour_train_s12; those with a scene.json "
        "are left as they are",
    )
    parser.set_defaults(func=cmd_scenes)


def add_info(parser) -> None:
    """``workbench info SCENE`` (or a model folder)."""
    parser.add_argument(
        "scene", type=Path, help="scene folder, or a model folder (workbench train)"
    )
    parser.set_defaults(func=cmd_info)


def add_import(parser) -> None:
    """``workbench import FORMAT SRC --out SCENE``."""
    parser.add_argument("format", choices=IMPORT_FORMATS)
    parser.add_argument(
        "src", type=Path, help="scan / sequence / sparse-model folder, or Metashape's cameras.xml"
    )
    parser.add_argument("--out", type=Path, required=True, help="scene folder to write")
    parser.add_argument(
        "--frame-step",
        type=COUNT,
        default=1,
        help="ScanNet: keep every N-th frame; TUM --mesh tsdf: fuse every N-th frame",
    )
    parser.add_argument(
        "--mesh",
        choices=("none", "tsdf"),
        default="none",
        help="TUM: fuse the depth frames into a mesh (Open3D's scalable TSDF volume)",
    )
    parser.add_argument("--voxel", type=POSITIVE, default=0.01, help="--mesh tsdf: voxel size (m)")
    parser.add_argument(
        "--depth-trunc", type=POSITIVE, default=4.0, help="--mesh tsdf: farthest depth fused (m)"
    )
    parser.add_argument("--name", default=None, help="COLMAP, Metashape: scene name (default: the source folder's name; Metashape: the --out folder's)")  # fmt: skip
    parser.add_argument(
        "--images",
        type=Path,
        default=None,
        help="COLMAP, Metashape: folder the image names are relative to",
    )
    parser.add_argument("--mesh-file", type=Path, default=None,
                        help="Metashape: the model exported as PLY or OBJ in the cameras' coordinate system (default: none)")  # fmt: skip
    parser.add_argument("--face-labels", type=Path, default=None,
                        help="Metashape: the mesh's per-face classes, one class name per line in face order ('-': none; default: none)")  # fmt: skip
    parser.add_argument(
        "--record", type=Path, default=None, help="write a rerun recording (.rrd) of the scene"
    )
    parser.set_defaults(func=cmd_import)


def cmd_export(args: argparse.Namespace) -> int:
    from workbench.dataio.metashape import write_metashape_cameras

    scene = read_scene(args.scene, load_mesh=False)
    write_metashape_cameras(args.out, scene, [args.scene])
    print(f"{len(scene.frames)} cameras -> {args.out}")
    return 0


def add_export(parser) -> None:
    """``workbench export metashape SCENE --out cameras.xml``."""
    parser.add_argument("format", choices=("metashape",))
    parser.add_argument("scene", type=Path, help="scene folder")
    parser.add_argument("--out", type=Path, required=True, help="cameras.xml to write (Metashape: File > Import Cameras)")  # fmt: skip
    parser.set_defaults(func=cmd_export)


def add_recipe(parser) -> None:
    """``workbench recipe NAME --out DIR``."""
    parser.add_argument("name", choices=("indoor_rooms", "reef_survey", "worksite_rgbd", "harbour"))
    parser.add_argument(
        "--preset",
        choices=("tiny", "default", "train", "single"),
        default="default",
        help="scene size (train: training data, many scenes of few frames: the harbour's "
        "MultiBin crops, the indoor rooms' keypoint network; single: the indoor rooms' "
        "single-object setting, the localisation thesis' SIXD-like renders)",
    )
    parser.add_argument("--seed", type=_number(int, minimum=0), default=0, help="random seed")
    parser.add_argument(
        "--out", type=Path, required=True, help="scene folder to write (replaced atomically)"
    )
    parser.add_argument(
        "--record", type=Path, default=None, help="write a rerun recording (.rrd) of the scene"
    )
    parser.set_defaults(func=cmd_recipe)
