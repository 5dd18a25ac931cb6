"""The scene folder (ARCHITECTURE.md), written atomically and read back exactly.

SCENE/
  scene.json              name, up_axis, classes, source, depth_scale, format_version
  mesh.ply                binary PLY, float64 vertices (exact round trip)
  mesh_labels.npz         per-vertex instance_id, class_id (int32, -1 = none)
  frames/index.parquet    one row per frame: frame_id, timestamp, color_path, depth_path,
                          instance_path, fx, fy, cx, cy, width, height, k1, k2, p1, p2, k3,
                          T_world_from_cam (16 floats, row-major), valid
  frames/color|depth|instance/*.png
  truth/objects.parquet   true boxes of generated scenes (evaluation only)
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.camera import is_rigid_transform
from workbench.dataio import images
from workbench.dataio.atomic import atomic_directory
from workbench.dataio.errors import DataFormatError, read_json
from workbench.dataio.ply import read_ply_mesh, write_ply_mesh
from workbench.structs import Camera, Distortion, Frame, Intrinsics, Mesh, Scene

FORMAT_VERSION = 1
INDEX_COLUMNS = (
    "frame_id", "timestamp", "color_path", "depth_path", "instance_path",
    "fx", "fy", "cx", "cy", "width", "height", "k1", "k2", "p1", "p2", "k3",
    "T_world_from_cam", "valid",
)  # fmt: skip
SCENE_KEYS = ("name", "up_axis", "classes")


def frames_to_table(frames: tuple[Frame, ...] | list[Frame]) -> pd.DataFrame:
    """Frames -> the index table (INDEX_COLUMNS)."""
    rows = []
    for f in frames:
        K, d = f.camera.intrinsics, f.camera.distortion
        rows.append(
            {
                "frame_id": int(f.frame_id),
                "timestamp": float(f.timestamp),
                "color_path": f.color_path,
                "depth_path": f.depth_path,
                "instance_path": f.instance_path,
                "fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy,
                "width": K.width, "height": K.height,
                "k1": d.k1, "k2": d.k2, "p1": d.p1, "p2": d.p2, "k3": d.k3,
                "T_world_from_cam": f.camera.T_world_from_cam.reshape(16).tolist(),
                "valid": bool(f.valid),
            }
        )  # fmt: skip
    table = pd.DataFrame(rows, columns=list(INDEX_COLUMNS))
    return table.astype({"frame_id": "int64", "width": "int64", "height": "int64", "valid": "bool"})


def frames_from_table(
    table: pd.DataFrame, source: str | Path = "frames/index.parquet"
) -> list[Frame]:
    """Index table -> frames; a row marked valid must carry a rigid pose."""
    missing = [c for c in INDEX_COLUMNS if c not in table.columns]
    if missing:
        raise DataFormatError(source, f"missing columns {missing}", key="columns")
    frames = []
    models: dict = {}  # frames with one camera model share its objects (cheap comparisons)
    for i, row in enumerate(table.itertuples(index=False)):
        T = np.asarray(row.T_world_from_cam, dtype=np.float64)
        if T.size != 16:
            raise DataFormatError(
                source, f"row {i}: T_world_from_cam has {T.size} values, expected 16"
            )
        T = T.reshape(4, 4)
        valid = bool(row.valid)
        if valid and not is_rigid_transform(T):
            raise DataFormatError(
                source,
                f"row {i} (frame {row.frame_id}): valid frame whose pose is not a rigid transform",
            )
        try:
            intrinsics = Intrinsics(row.fx, row.fy, row.cx, row.cy, row.width, row.height)
            distortion = Distortion(row.k1, row.k2, row.p1, row.p2, row.k3)
            intrinsics, distortion = models.setdefault(
                (intrinsics, distortion), (intrinsics, distortion)
            )
            camera = Camera(intrinsics, distortion, T)
        except ValueError as err:
            raise DataFormatError(source, f"row {i} (frame {row.frame_id}): {err}") from err
        frames.append(
            Frame(
                frame_id=int(row.frame_id),
                camera=camera,
                timestamp=float(row.timestamp),
                color_path=str(row.color_path or ""),
                depth_path=str(row.depth_path or ""),
                instance_path=str(row.instance_path or ""),
                valid=valid,
            )
        )
    return frames


def write_scene(
    scene: Scene,
    out_dir: str | Path,
    images_by_frame: Mapping[int, Mapping[str, np.ndarray]] | None = None,
    overwrite: bool = True,
) -> Path:
    """Write ``scene`` as a scene folder, atomically.

    Image files already referenced by frames are copied from ``scene.root`` to
    ``frames/<kind>/<frame_id:06d>.<ext>``. Arrays in
    ``images_by_frame[frame_id]`` under "color" (H, W, 3 uint8), "depth" (H, W metres) or
    "instance" (H, W ids, -1 = none) are written as PNGs and the frames' paths set to them.
    """
    out_dir = Path(out_dir)
    images_by_frame = images_by_frame or {}
    with atomic_directory(out_dir, overwrite=overwrite) as tmp:
        frames = []
        for frame in scene.frames:
            paths = {
                "color": frame.color_path,
                "depth": frame.depth_path,
                "instance": frame.instance_path,
            }
            arrays = images_by_frame.get(frame.frame_id, {})
            for kind in ("color", "depth", "instance"):
                rel = f"frames/{kind}/{frame.frame_id:06d}.png"
                if kind in arrays:
                    target = tmp / rel
                    target.parent.mkdir(parents=True, exist_ok=True)
                    if kind == "color":
                        images.write_color(target, arrays[kind])
                    elif kind == "depth":
                        images.write_depth(target, arrays[kind], scene.depth_scale)
                    else:
                        images.write_instance(target, arrays[kind])
                    paths[kind] = rel
                elif paths[kind]:
                    if scene.root is None:
                        raise ValueError(
                            f"write_scene: frame {frame.frame_id} refers to {paths[kind]!r} but the "
                            "scene has no root folder to copy it from"
                        )
                    source = Path(scene.root) / paths[kind]
                    if not source.is_file():
                        raise DataFormatError(source, f"image of frame {frame.frame_id} not found")
                    rel = f"frames/{kind}/{frame.frame_id:06d}{source.suffix.lower()}"
                    target = tmp / rel
                    target.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(source, target)
                    paths[kind] = rel
            frames.append(
                Frame(
                    frame.frame_id, frame.camera, frame.timestamp,
                    paths["color"], paths["depth"], paths["instance"], frame.valid,
                )
            )  # fmt: skip
        write_scene_files(tmp, Scene(**{**scene.__dict__, "frames": tuple(frames)}))
    return out_dir


def write_scene_files(
    folder: str | Path, scene: Scene, extra_labels: Mapping[str, np.ndarray] | None = None
) -> None:
    """Write everything but the images into ``folder`` (scene.json, mesh, labels, frame index,
    truth). The frames' image paths must already point at files inside ``folder``. Callers
    that stream frames to disk use this inside ``atomic_directory``. ``extra_labels`` adds
    arrays to mesh_labels.npz (for example per-face labels)."""
    folder = Path(folder)
    meta = {
        "format_version": FORMAT_VERSION,
        "name": scene.name,
        "up_axis": scene.up_axis,
        "classes": list(scene.classes),
        "source": scene.source,
        "depth_scale": scene.depth_scale,
        "n_frames": len(scene.frames),
    }
    (folder / "scene.json").write_text(json.dumps(meta, indent=2) + "\n")
    if scene.mesh is not None:
        write_ply_mesh(folder / "mesh.ply", scene.mesh)
        n = scene.mesh.n_vertices
        none = np.full(n, -1, np.int32)
        arrays = {
            "instance_id": scene.mesh.instance_id if scene.mesh.instance_id is not None else none,
            "class_id": scene.mesh.class_id if scene.mesh.class_id is not None else none,
        }
        arrays.update(extra_labels or {})
        np.savez(folder / "mesh_labels.npz", **arrays)
    (folder / "frames").mkdir(exist_ok=True)
    frames_to_table(list(scene.frames)).to_parquet(folder / "frames" / "index.parquet", index=False)
    if scene.truth is not None:
        (folder / "truth").mkdir(exist_ok=True)
        pd.DataFrame(scene.truth).to_parquet(folder / "truth" / "objects.parquet", index=False)


def read_scene(scene_dir: str | Path, load_mesh: bool = True) -> Scene:
    """Read a scene folder written by ``write_scene`` (or by a recipe)."""
    scene_dir = Path(scene_dir)
    if not scene_dir.is_dir():
        raise DataFormatError(scene_dir, "scene folder not found")
    meta_path = scene_dir / "scene.json"
    meta = read_json(meta_path)
    if not isinstance(meta, dict):
        raise DataFormatError(meta_path, "expected a JSON object")
    for key in SCENE_KEYS:
        if key not in meta:
            raise DataFormatError(meta_path, "missing key", key=key)
    version = meta.get("format_version", FORMAT_VERSION)
    if version > FORMAT_VERSION:
        raise DataFormatError(
            meta_path, f"format_version {version} is newer than this reader ({FORMAT_VERSION})"
        )
    mesh = None
    mesh_path = scene_dir / "mesh.ply"
    if load_mesh and mesh_path.exists():
        mesh, _ = read_ply_mesh(mesh_path)
        labels_path = scene_dir / "mesh_labels.npz"
        if labels_path.exists():
            with np.load(labels_path) as labels:
                for key in ("instance_id", "class_id"):
                    if key not in labels:
                        raise DataFormatError(labels_path, "missing array", key=key)
                    if labels[key].shape != (mesh.n_vertices,):
                        raise DataFormatError(
                            labels_path,
                            f"{labels[key].shape[0]} labels for {mesh.n_vertices} vertices",
                            key=key,
                        )
                mesh = Mesh(
                    mesh.vertices,
                    mesh.faces,
                    mesh.vertex_colors,
                    labels["instance_id"],
                    labels["class_id"],
                )
    index_path = scene_dir / "frames" / "index.parquet"
    frames: list[Frame] = []
    if index_path.exists():
        try:
            table = pd.read_parquet(index_path)
        except Exception as err:  # pyarrow raises several types for damaged files
            raise DataFormatError(index_path, f"cannot read parquet: {err}") from err
        frames = frames_from_table(table, index_path)
    truth_path = scene_dir / "truth" / "objects.parquet"
    truth = pd.read_parquet(truth_path) if truth_path.exists() else None
    try:
        return Scene(
            name=str(meta["name"]),
            mesh=mesh,
            frames=tuple(frames),
            classes=tuple(meta["classes"]),
            up_axis=str(meta["up_axis"]),
            source=str(meta.get("source", "")),
            depth_scale=float(meta.get("depth_scale", 1000.0)),
            truth=truth,
            root=scene_dir,
        )
    except ValueError as err:
        raise DataFormatError(meta_path, str(err)) from err


def frame_image_path(scene: Scene, frame: Frame, kind: str) -> Path | None:
    """Absolute path of a frame's "color", "depth" or "instance" image, or None."""
    rel = {"color": frame.color_path, "depth": frame.depth_path, "instance": frame.instance_path}[
        kind
    ]
    if not rel:
        return None
    if scene.root is None:
        raise ValueError(f"scene {scene.name!r} has no root folder")
    return Path(scene.root) / rel
