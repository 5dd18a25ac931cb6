"""ScanNet scans: ``<scan>_vh_clean_2.ply``, ``<scan>_vh_clean_2.0.010000.segs.json``,
``<scan>[_vh_clean].aggregation.json`` and frames exported by ScanNet's SensReader
(``pose/<i>.txt`` 4x4 camera-to-world, ``intrinsic/intrinsic_color.txt``, ``color/<i>.jpg``).

Per-vertex labels: a vertex's over-segment (segs.json) belongs to at most one segGroup of
the aggregation; its objectId is the instance id and its label the class (classes are the
sorted distinct labels unless ``classes`` is given). Poses ScanNet could not track are rows
of -inf: those frames are kept and marked invalid. A finite pose that is not a rigid
transform is an error naming the file.

Frames carry the colour camera only; ScanNet's depth (640x480, intrinsic_depth.txt) has
other intrinsics and is not attached to them.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from workbench.dataio.checks import as_int, as_list, as_str
from workbench.dataio.errors import FILE_ROTATION_ATOL, DataFormatError, read_json
from workbench.dataio.ply import read_ply_mesh
from workbench.dataio.textfiles import read_matrix_file
from workbench.structs import Camera, Frame, Intrinsics, Mesh, Scene
from workbench.transforms import check_rigid_transform, nearest_rotation

SCANNET_COLOR_SIZE = (1296, 968)


def _find(scan_dir: Path, patterns: list[str], what: str) -> Path:
    for pattern in patterns:
        hits = sorted(scan_dir.glob(pattern))
        if hits:
            return hits[0]
    raise DataFormatError(scan_dir, f"no {what} found (looked for {', '.join(patterns)})")


def _int_array(path: Path, value, key: str) -> np.ndarray:
    """A JSON list of integers as an int64 array."""
    items = as_list(path, value, key)
    return np.array([as_int(path, v, key) for v in items], dtype=np.int64)


def read_vertex_labels(
    segs_path: Path, aggregation_path: Path, n_vertices: int, classes: list[str] | None = None
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(instance_id, class_id, classes) per vertex from ScanNet's segs + aggregation files."""
    segs = read_json(segs_path)
    if not isinstance(segs, dict) or "segIndices" not in segs:
        raise DataFormatError(segs_path, "missing key", key="segIndices")
    seg_indices = _int_array(segs_path, segs["segIndices"], "segIndices")
    if seg_indices.shape != (n_vertices,):
        raise DataFormatError(
            segs_path,
            f"{seg_indices.size} segment indices for {n_vertices} mesh vertices",
            key="segIndices",
        )
    aggregation = read_json(aggregation_path)
    if not isinstance(aggregation, dict) or "segGroups" not in aggregation:
        raise DataFormatError(aggregation_path, "missing key", key="segGroups")
    groups = as_list(aggregation_path, aggregation["segGroups"], "segGroups")
    for i, group in enumerate(groups):
        for key in ("objectId", "label", "segments"):
            if not isinstance(group, dict) or key not in group:
                raise DataFormatError(aggregation_path, "missing key", key=f"segGroups[{i}].{key}")
        as_int(aggregation_path, group["objectId"], f"segGroups[{i}].objectId", minimum=0)
        as_str(aggregation_path, group["label"], f"segGroups[{i}].label")
        _int_array(aggregation_path, group["segments"], f"segGroups[{i}].segments")
    if classes is None:
        classes = sorted({str(g["label"]) for g in groups})
    class_index = {name: k for k, name in enumerate(classes)}
    segment_to_object: dict[int, int] = {}
    segment_to_class: dict[int, int] = {}
    for i, group in enumerate(groups):
        object_id = int(group["objectId"])
        class_id = class_index.get(str(group["label"]), -1)
        for seg in group["segments"]:
            seg = int(seg)
            if seg in segment_to_object and segment_to_object[seg] != object_id:
                raise DataFormatError(
                    aggregation_path, f"segment {seg} belongs to objects {segment_to_object[seg]} and {object_id}",
                    key=f"segGroups[{i}].segments",
                )  # fmt: skip
            segment_to_object[seg] = object_id
            segment_to_class[seg] = class_id
    unique_segs, inverse = np.unique(seg_indices, return_inverse=True)
    inst_lut = np.array([segment_to_object.get(int(s), -1) for s in unique_segs], dtype=np.int32)
    cls_lut = np.array([segment_to_class.get(int(s), -1) for s in unique_segs], dtype=np.int32)
    return inst_lut[inverse], cls_lut[inverse], list(classes)


def _frame_number(path: Path) -> int:
    match = re.search(r"(\d+)$", path.stem)
    if match is None:
        raise DataFormatError(path, "pose file name has no frame number")
    return int(match.group(1))


def read_scannet_frames(
    frames_dir: str | Path, frame_step: int = 1, image_size: tuple[int, int] | None = None
) -> list[Frame]:
    """Frames exported by SensReader: pose/*.txt, intrinsic/intrinsic_color.txt, color/*.jpg."""

    frames_dir = Path(frames_dir)
    K = read_matrix_file(frames_dir / "intrinsic" / "intrinsic_color.txt", (4, 4))[:3, :3]
    pose_files = sorted((frames_dir / "pose").glob("*.txt"), key=_frame_number)
    if not pose_files:
        raise DataFormatError(frames_dir / "pose", "no pose files")
    if image_size is None:
        colors = sorted((frames_dir / "color").glob("*.jpg")) + sorted(
            (frames_dir / "color").glob("*.png")
        )
        image_size = SCANNET_COLOR_SIZE
        if colors:
            image = cv2.imread(str(colors[0]), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise DataFormatError(colors[0], "cannot decode image")
            image_size = (image.shape[1], image.shape[0])
    intrinsics = Intrinsics.from_K(K, *image_size)
    frames = []
    for pose_path in pose_files[::frame_step]:
        number = _frame_number(pose_path)
        T = read_matrix_file(pose_path, (4, 4))
        valid = bool(np.all(np.isfinite(T)))
        if valid:
            try:
                check_rigid_transform(T, "pose", atol=FILE_ROTATION_ATOL)
            except ValueError as err:
                raise DataFormatError(pose_path, str(err).split(": ", 1)[-1]) from err
            T = T.copy()
            T[:3, :3] = nearest_rotation(T[:3, :3])
        color = next(
            (
                f"color/{number}{ext}"
                for ext in (".jpg", ".png")
                if (frames_dir / "color" / f"{number}{ext}").is_file()
            ),
            "",
        )
        frames.append(
            Frame(number, Camera(intrinsics, T_world_from_cam=T), float(number), color, valid=valid)
        )
    return frames


def read_scannet(
    scan_dir: str | Path,
    frames_dir: str | Path | None = None,
    classes: list[str] | None = None,
    frame_step: int = 1,
    image_size: tuple[int, int] | None = None,
) -> Scene:
    """Read a ScanNet scan folder (and its exported frames, default ``scan_dir``) into a Scene."""
    scan_dir = Path(scan_dir)
    if not scan_dir.is_dir():
        raise DataFormatError(scan_dir, "scan folder not found")
    mesh_path = _find(scan_dir, ["*_vh_clean_2.ply"], "mesh (*_vh_clean_2.ply)")
    scan_name = mesh_path.name[: -len("_vh_clean_2.ply")]
    segs_path = _find(
        scan_dir, [f"{scan_name}_vh_clean_2.0.010000.segs.json", "*.segs.json"], "segs.json"
    )
    aggregation_path = _find(
        scan_dir, [f"{scan_name}.aggregation.json", f"{scan_name}_vh_clean.aggregation.json", "*.aggregation.json"],
        "aggregation.json",
    )  # fmt: skip
    mesh, _ = read_ply_mesh(mesh_path)
    instance_id, class_id, classes = read_vertex_labels(
        segs_path, aggregation_path, mesh.n_vertices, classes
    )
    mesh = Mesh(mesh.vertices, mesh.faces, mesh.vertex_colors, instance_id, class_id)
    frames_dir = Path(frames_dir) if frames_dir is not None else scan_dir
    frames: list[Frame] = []
    if (frames_dir / "pose").is_dir():
        frames = read_scannet_frames(frames_dir, frame_step, image_size)
    return Scene(
        name=scan_name,
        mesh=mesh,
        frames=tuple(frames),
        classes=tuple(classes),
        up_axis="+z",
        source=f"scannet:{scan_dir}",
        root=frames_dir,
    )
