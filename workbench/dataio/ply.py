"""PLY meshes (ASCII and binary) read into ``Mesh`` with errors that name the file.

plyfile does the parsing; this module checks what a mesh needs (x, y, z; triangle or
polygon faces; indices in range) and triangulates polygons as fans.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.dataio.atomic import atomic_file
from workbench.dataio.errors import DataFormatError
from workbench.structs import Mesh


def read_ply(path: str | Path):
    """Parse a PLY file with plyfile; returns the PlyData or raises DataFormatError."""
    import plyfile  # heavy: loaded on first use, so importing this module stays cheap

    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, "file not found")
    try:
        return plyfile.PlyData.read(str(path), known_list_len={"face": {"vertex_indices": 3}})
    except plyfile.PlyParseError as err:
        # Polygon faces do not fit the fixed-length fast path; parse generically.
        try:
            return plyfile.PlyData.read(str(path))
        except plyfile.PlyParseError as err2:
            raise DataFormatError(path, f"malformed or truncated PLY: {err2}") from err
    except (ValueError, OSError, EOFError) as err:
        raise DataFormatError(path, f"malformed or truncated PLY: {err}") from err


def _faces_from_element(path: Path, face_element, n_vertices: int) -> np.ndarray:
    names = face_element.data.dtype.names or ()
    key = next((k for k in ("vertex_indices", "vertex_index") if k in names), None)
    if key is None:
        raise DataFormatError(path, "face element has no vertex_indices property", key="face")
    column = face_element.data[key]
    if column.dtype != object and column.ndim == 2:
        faces = column.astype(np.int64)
    else:
        triangles = []
        for i, polygon in enumerate(column):
            polygon = np.asarray(polygon, dtype=np.int64)
            if len(polygon) < 3:
                raise DataFormatError(
                    path, f"face {i} has {len(polygon)} vertices (< 3)", key="face"
                )
            for k in range(1, len(polygon) - 1):
                triangles.append((polygon[0], polygon[k], polygon[k + 1]))
        faces = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= n_vertices):
        bad = int(np.flatnonzero((faces < 0).any(1) | (faces >= n_vertices).any(1))[0])
        raise DataFormatError(
            path,
            f"face {bad} references vertex {faces[bad].tolist()} outside [0, {n_vertices})",
            key="face",
        )
    return faces


def read_ply_mesh(path: str | Path, scale: float = 1.0) -> tuple[Mesh, dict[str, np.ndarray]]:
    """Read a triangle mesh. ``scale`` multiplies vertex coordinates (0.001 for BOP's mm).

    Returns the Mesh (colours from red/green/blue when present) and every per-vertex property
    as arrays (for labels stored in the PLY, such as ScanNet's or ours).
    """
    path = Path(path)
    ply = read_ply(path)
    names = [e.name for e in ply.elements]
    if "vertex" not in names:
        raise DataFormatError(path, "no 'vertex' element", key="vertex")
    vertex = ply["vertex"].data
    fields = vertex.dtype.names or ()
    missing = [k for k in ("x", "y", "z") if k not in fields]
    if missing:
        raise DataFormatError(path, f"vertex element lacks {', '.join(missing)}", key="vertex")
    vertices = np.column_stack([vertex[k].astype(np.float64) for k in ("x", "y", "z")]) * scale
    if not np.all(np.isfinite(vertices)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(vertices), axis=1))[0])
        raise DataFormatError(path, f"vertex {bad} has non-finite coordinates", key="vertex")
    faces = (
        _faces_from_element(path, ply["face"], len(vertices))
        if "face" in names
        else np.zeros((0, 3), np.int64)
    )
    colors = None
    if all(k in fields for k in ("red", "green", "blue")):
        colors = np.column_stack([vertex[k] for k in ("red", "green", "blue")]).astype(np.uint8)
    properties = {k: np.asarray(vertex[k]) for k in fields}
    return Mesh(vertices, faces, colors), properties


def write_ply_mesh(
    path: str | Path, mesh: Mesh, extra_vertex_properties: dict | None = None
) -> Path:
    """Write a binary little-endian PLY (float64 coordinates, so a round trip is exact)."""
    import plyfile  # heavy: loaded on first use, so importing this module stays cheap

    fields = [("x", "f8"), ("y", "f8"), ("z", "f8")]
    if mesh.vertex_colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    extra = extra_vertex_properties or {}
    for name, values in extra.items():
        fields.append((name, np.asarray(values).dtype.str))
    vertex = np.empty(mesh.n_vertices, dtype=fields)
    for i, k in enumerate("xyz"):
        vertex[k] = mesh.vertices[:, i]
    if mesh.vertex_colors is not None:
        for i, k in enumerate(("red", "green", "blue")):
            vertex[k] = mesh.vertex_colors[:, i]
    for name, values in extra.items():
        vertex[name] = values
    face = np.empty(mesh.n_faces, dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = mesh.faces.astype(np.int32)
    data = plyfile.PlyData(
        [plyfile.PlyElement.describe(vertex, "vertex"), plyfile.PlyElement.describe(face, "face")],
        text=False,
        byte_order="<",
    )
    path = Path(path)
    with atomic_file(path) as tmp:
        data.write(str(tmp))
    return path
