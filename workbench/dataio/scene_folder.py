"""The scene folder (docs/architecture.md), written atomically and read back exactly.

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

from workbench.dataio import images
from workbench.dataio.atomic import atomic_directory
from workbench.dataio.checks import as_float, as_int, as_list, as_str, confined_path
from workbench.dataio.errors import DataFormatError, read_json
from workbench.dataio.frame_images import check_frame_images
from workbench.dataio.ply import read_ply_mesh, write_ply_mesh
from workbench.structs import Camera, Distortion, Frame, Intrinsics, Mesh, Scene
from workbench.transforms import is_rigid_transform

FORMAT_VERSION = 1
INDEX_COLUMNS = (
    "frame_id", "timestamp", "color_path", "depth_path", "instance_path",
    "fx", "fy", "cx", "cy", "width", "height", "k1", "k2", "p1", "p2", "k3",
    "T_world_from_cam", "valid",
)  # fmt: skip
SCENE_KEYS = ("name", "up_axis", "classes")
FACE_LABEL_KEYS = ("face_class_id", "face_class_id_true")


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


def _column_check(table: pd.DataFrame, source, name: str, kind: str) -> None:
    """Whole-column dtype checks: a column of strings where numbers belong is an error."""
    dtype = table[name].dtype
    ok = {
        "int": pd.api.types.is_integer_dtype(dtype),
        "float": pd.api.types.is_numeric_dtype(dtype) and not pd.api.types.is_bool_dtype(dtype),
        "bool": pd.api.types.is_bool_dtype(dtype),
    }[kind]
    if kind == "int" and not ok and pd.api.types.is_float_dtype(dtype):
        values = table[name].to_numpy()
        ok = bool(np.all(np.isfinite(values)) and np.all(values == np.round(values)))
    if not ok:
        wanted = {"int": "integers", "float": "numbers", "bool": "booleans (true / false)"}[kind]
        raise DataFormatError(source, f"column must hold {wanted}, got dtype {dtype}", key=name)


def frames_from_table(
    table: pd.DataFrame, source: str | Path = "frames/index.parquet"
) -> list[Frame]:
    """Index table -> frames, checked: column types, unique integral frame ids, finite
    intrinsics and distortion, integral image sizes, 16 finite pose values forming a rigid
    transform for every frame marked valid, image paths as strings."""
    missing = [c for c in INDEX_COLUMNS if c not in table.columns]
    if missing:
        raise DataFormatError(source, f"missing columns {missing}", key="columns")
    _column_check(table, source, "frame_id", "int")
    _column_check(table, source, "width", "int")
    _column_check(table, source, "height", "int")
    _column_check(table, source, "valid", "bool")
    for name in ("timestamp", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"):
        _column_check(table, source, name, "float")
    ids = table["frame_id"].to_numpy()
    if len(ids) and (np.abs(ids.astype(np.float64)) > 2**53).any():
        raise DataFormatError(source, "frame ids beyond 2^53", key="frame_id")
    duplicated = table["frame_id"].duplicated()
    if duplicated.any():
        first = int(np.flatnonzero(duplicated.to_numpy())[0])
        raise DataFormatError(
            source, f"row {first}: frame id {int(ids[first])} appears twice", key="frame_id"
        )
    frames = []
    models: dict = {}  # frames with one camera model share its objects (cheap comparisons)
    for i, row in enumerate(table.itertuples(index=False)):
        where = f"row {i} (frame {int(row.frame_id)})"
        try:
            T = np.asarray(row.T_world_from_cam, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise DataFormatError(
                source, f"{where}: T_world_from_cam is not 16 numbers", key="T_world_from_cam"
            ) from err
        if T.size != 16:
            raise DataFormatError(
                source,
                f"{where}: T_world_from_cam has {T.size} values, expected 16",
                key="T_world_from_cam",
            )
        T = T.reshape(4, 4)
        valid = bool(row.valid)
        if valid and not np.all(np.isfinite(T)):
            raise DataFormatError(
                source,
                f"{where}: valid frame whose pose has NaN or infinite values (mark it valid=false)",
                key="T_world_from_cam",
            )
        if valid and not is_rigid_transform(T):
            raise DataFormatError(
                source,
                f"{where}: valid frame whose pose is not a rigid transform",
                key="T_world_from_cam",
            )
        if not np.isfinite(row.timestamp):
            raise DataFormatError(source, f"{where}: timestamp is not finite", key="timestamp")
        paths = {}
        for name in ("color_path", "depth_path", "instance_path"):
            value = getattr(row, name)
            if value is None or (isinstance(value, float) and np.isnan(value)):
                value = ""
            if not isinstance(value, str):
                raise DataFormatError(
                    source, f"{where}: expected a path string, got {value!r}", key=name
                )
            paths[name] = value
        try:
            intrinsics = Intrinsics(row.fx, row.fy, row.cx, row.cy, row.width, row.height)
            distortion = Distortion(row.k1, row.k2, row.p1, row.p2, row.k3)
            intrinsics, distortion = models.setdefault(
                (intrinsics, distortion), (intrinsics, distortion)
            )
            camera = Camera(intrinsics, distortion, T)
        except ValueError as err:
            raise DataFormatError(source, f"{where}: {err}") from err
        frames.append(
            Frame(
                frame_id=int(row.frame_id),
                camera=camera,
                timestamp=float(row.timestamp),
                color_path=paths["color_path"],
                depth_path=paths["depth_path"],
                instance_path=paths["instance_path"],
                valid=valid,
            )
        )
    return frames


def write_scene(
    scene: Scene,
    out_dir: str | Path,
    images_by_frame: Mapping[int, Mapping[str, np.ndarray]] | None = None,
    inputs=(),
    face_labels: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Write ``scene`` as a scene folder, atomically.

    Image files already referenced by frames are copied from ``scene.root`` to
    ``frames/<kind>/<frame_id:06d>.<ext>``. Arrays in
    ``images_by_frame[frame_id]`` under "color" (H, W, 3 uint8), "depth" (H, W metres) or
    "instance" (H, W ids, -1 = none) are written as PNGs and the frames' paths set to them.
    ``out_dir`` is replaced only when it is a scene folder the workbench wrote (or empty), and
    must not hold or lie inside ``scene.root`` or any of ``inputs``; image paths must stay
    inside ``scene.root``. ``face_labels`` adds per-face arrays (``FACE_LABEL_KEYS``, e.g. a
    segmenter's ``face_class_id``) to mesh_labels.npz.
    """
    out_dir = Path(out_dir)
    images_by_frame = images_by_frame or {}
    inputs = list(inputs) + ([scene.root] if scene.root is not None else [])
    with atomic_directory(out_dir, "scene", inputs) as tmp:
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
                    source = confined_path(
                        scene.root, paths[kind], scene.root, key=f"frame {frame.frame_id} {kind}"
                    )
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
        write_scene_files(tmp, Scene(**{**scene.__dict__, "frames": tuple(frames)}), face_labels)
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


def read_scene(scene_dir: str | Path, load_mesh: bool = True, check_images: bool = True) -> Scene:
    """Read a scene folder written by ``write_scene`` (or by a recipe), validated at the edge.

    Checked before anything is returned: scene.json's keys and types (known format_version,
    name, up_axis, classes a list of strings, depth_scale > 0, n_frames against the index),
    the mesh (finite vertices, faces in range), mesh_labels.npz (integer arrays of one label
    per vertex, class ids below the number of classes, face_class_id of one per face), the
    frame index (``frames_from_table``) and, with ``check_images``, every image it names:
    inside the folder (symbolic links followed), present, and of the size the frame's
    intrinsics give (depth and instance images 16-bit single channel). Every failure is a
    DataFormatError naming the file, the key or row and the problem.
    """
    scene_dir = Path(scene_dir)
    meta_path, meta = _read_meta(scene_dir)
    for key in SCENE_KEYS:
        if key not in meta:
            raise DataFormatError(meta_path, "missing key", key=key)
    version = as_int(meta_path, meta.get("format_version", FORMAT_VERSION), "format_version")
    if version != FORMAT_VERSION:
        raise DataFormatError(
            meta_path,
            f"format_version {version} is not one this reader knows ({FORMAT_VERSION})",
            key="format_version",
        )
    name = as_str(meta_path, meta["name"], "name")
    if not name.strip():
        raise DataFormatError(meta_path, "scene name is empty", key="name")
    classes = tuple(as_list(meta_path, meta["classes"], "classes", of=str))
    if len(set(classes)) != len(classes):
        raise DataFormatError(meta_path, "class names repeat", key="classes")
    up_axis = as_str(meta_path, meta["up_axis"], "up_axis")
    source = as_str(meta_path, meta.get("source", ""), "source")
    depth_scale = as_float(meta_path, meta.get("depth_scale", 1000.0), "depth_scale", positive=True)
    mesh = None
    mesh_path = _own_file(scene_dir, "mesh.ply")
    if load_mesh and mesh_path.exists():
        mesh, _ = read_ply_mesh(mesh_path)
        labels = read_mesh_labels(_own_file(scene_dir, "mesh_labels.npz"), mesh, len(classes))
        if labels:
            mesh = Mesh(
                mesh.vertices,
                mesh.faces,
                mesh.vertex_colors,
                labels["instance_id"],
                labels["class_id"],
            )
    index_path = _own_file(scene_dir, "frames/index.parquet")
    frames: list[Frame] = []
    if index_path.exists():
        frames = frames_from_table(read_parquet(index_path), index_path)
    if "n_frames" in meta:
        n_frames = as_int(meta_path, meta["n_frames"], "n_frames", minimum=0)
        if n_frames != len(frames):
            raise DataFormatError(
                meta_path,
                f"says {n_frames} frames but frames/index.parquet has {len(frames)}",
                key="n_frames",
            )
    if check_images:
        check_frame_images(scene_dir, frames, index_path)
    truth_path = _own_file(scene_dir, "truth/objects.parquet")
    truth = read_parquet(truth_path) if truth_path.exists() else None
    try:
        return Scene(
            name=name,
            mesh=mesh,
            frames=tuple(frames),
            classes=classes,
            up_axis=up_axis,
            source=source,
            depth_scale=depth_scale,
            truth=truth,
            root=scene_dir,
        )
    except ValueError as err:
        raise DataFormatError(meta_path, str(err)) from err


def _own_file(scene_dir: Path, rel: str) -> Path:
    """A file of the scene folder's layout, refused when a symbolic link takes it outside the
    folder (the reader never reads what the scene does not hold)."""
    return confined_path(scene_dir, rel, scene_dir / rel)


def _read_meta(scene_dir: Path) -> tuple[Path, dict]:
    if not scene_dir.is_dir():
        raise DataFormatError(scene_dir, "scene folder not found")
    meta_path = _own_file(scene_dir, "scene.json")
    meta = read_json(meta_path)
    if not isinstance(meta, dict):
        raise DataFormatError(meta_path, "expected a JSON object")
    return meta_path, meta


def read_scene_name(scene_dir: str | Path) -> str:
    """The name in a scene folder's scene.json (checked), without reading anything else."""
    meta_path, meta = _read_meta(Path(scene_dir))
    if "name" not in meta:
        raise DataFormatError(meta_path, "missing key", key="name")
    return as_str(meta_path, meta["name"], "name")


def read_frame_count(scene_dir: str | Path) -> int | None:
    """The frame count scene.json states (``n_frames``), without reading anything else: a
    driver's progress total. None when the file does not say (``read_scene`` then checks)."""
    try:
        meta_path, meta = _read_meta(Path(scene_dir))
        return as_int(meta_path, meta["n_frames"], "n_frames", minimum=0)
    except (DataFormatError, KeyError):
        return None


def read_parquet(path: Path) -> pd.DataFrame:
    """A parquet table; an unreadable file is a DataFormatError naming it."""
    try:
        return pd.read_parquet(path)
    except Exception as err:  # pyarrow raises several types for damaged files
        raise DataFormatError(path, f"cannot read parquet: {err}") from err


def _label_array(path: Path, labels, key: str, length: int, what: str, n_classes=None):
    values = labels[key]
    if values.shape != (length,):
        raise DataFormatError(
            path, f"{values.shape} labels for {length} {what} (expected ({length},))", key=key
        )
    if not np.issubdtype(values.dtype, np.integer):
        raise DataFormatError(path, f"labels must be integers, got {values.dtype}", key=key)
    if length and values.min() < -1:
        raise DataFormatError(path, f"label {int(values.min())} < -1 (-1 means none)", key=key)
    if length and values.max() > np.iinfo(np.int32).max:
        raise DataFormatError(path, f"label {int(values.max())} does not fit int32", key=key)
    if n_classes is not None and length and values.max() >= n_classes:
        raise DataFormatError(
            path,
            f"class id {int(values.max())} but scene.json lists {n_classes} classes",
            key=key,
        )
    return values.astype(np.int32)


def read_mesh_labels(path: Path, mesh: Mesh, n_classes: int) -> dict[str, np.ndarray]:
    """mesh_labels.npz checked against the mesh: instance_id and class_id per vertex and the
    optional per-face arrays (face_class_id, face_class_id_true). {} when the file is absent."""
    if not path.exists():
        return {}
    out = {}
    try:
        with np.load(path, allow_pickle=False) as labels:
            for key in ("instance_id", "class_id"):
                if key not in labels:
                    raise DataFormatError(path, "missing array", key=key)
            out["instance_id"] = _label_array(
                path, labels, "instance_id", mesh.n_vertices, "vertices"
            )
            out["class_id"] = _label_array(
                path, labels, "class_id", mesh.n_vertices, "vertices", n_classes
            )
            for key in FACE_LABEL_KEYS:
                if key in labels:
                    out[key] = _label_array(path, labels, key, mesh.n_faces, "faces", n_classes)
    except DataFormatError:
        raise
    except Exception as err:  # zipfile, zlib and numpy raise many types for damaged files
        raise DataFormatError(path, f"cannot read npz: {err}") from err
    return out


def read_face_labels(scene: Scene, key: str = "face_class_id") -> np.ndarray | None:
    """A per-face label array of the scene's mesh_labels.npz (checked), or None."""
    if scene.root is None or scene.mesh is None:
        return None
    labels = read_mesh_labels(Path(scene.root) / "mesh_labels.npz", scene.mesh, len(scene.classes))
    return labels.get(key)


def describe(scene: Scene) -> str:
    """A few lines summarising a scene (what ``workbench info`` prints)."""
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
