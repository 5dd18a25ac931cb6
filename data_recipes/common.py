"""Shared parts of the recipes: primitive meshes, a builder that labels what it adds, tight
truth boxes, camera helpers and the frame-writing loop."""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.box_table import boxes_to_table
from workbench.boxes import Box3D
from workbench.transforms import pose_from_Rt


@dataclass(frozen=True)
class Degradation:
    """A switchable defect with a strength (its unit is the recipe's to say)."""

    enabled: bool = True
    strength: float = 1.0

    @property
    def active(self) -> bool:
        return self.enabled and self.strength > 0


# --------------------------------------------------------------------------- primitives


def _o3d_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(mesh.vertices, dtype=np.float64).copy(), np.asarray(
        mesh.triangles, dtype=np.int64
    ).copy()


def box(size, subdivisions: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Closed box centred at the origin, each face split by midpoint subdivision."""
    import open3d as o3d

    sx, sy, sz = (float(v) for v in size)
    mesh = o3d.geometry.TriangleMesh.create_box(sx, sy, sz)
    mesh.translate((-sx / 2, -sy / 2, -sz / 2))
    if subdivisions:
        mesh = mesh.subdivide_midpoint(int(subdivisions))
    return _o3d_arrays(mesh)


def cylinder(
    radius: float, height: float, resolution: int = 24, split: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """Closed cylinder about +z, centred at the origin."""
    import open3d as o3d

    return _o3d_arrays(o3d.geometry.TriangleMesh.create_cylinder(radius, height, resolution, split))


def cone(
    radius: float, height: float, resolution: int = 24, split: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """Cone about +z with its base at z = 0."""
    import open3d as o3d

    return _o3d_arrays(o3d.geometry.TriangleMesh.create_cone(radius, height, resolution, split))


def sphere(radius: float, resolution: int = 16) -> tuple[np.ndarray, np.ndarray]:
    import open3d as o3d

    return _o3d_arrays(o3d.geometry.TriangleMesh.create_sphere(radius, resolution))


def rotation_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def placed(
    part: tuple[np.ndarray, np.ndarray], R=None, t=(0, 0, 0)
) -> tuple[np.ndarray, np.ndarray]:
    vertices, faces = part
    R = np.eye(3) if R is None else np.asarray(R)
    return vertices @ R.T + np.asarray(t, dtype=np.float64), faces


# --------------------------------------------------------------------------- builder


@dataclass
class MeshBuilder:
    """Accumulates labelled parts into one mesh. Labels are per vertex (instance, class, part
    tag) and per face; colours are per face (albedo in [0, 1])."""

    vertices: list = field(default_factory=list)
    faces: list = field(default_factory=list)
    vertex_instance: list = field(default_factory=list)
    vertex_class: list = field(default_factory=list)
    vertex_part: list = field(default_factory=list)
    face_albedo: list = field(default_factory=list)
    part_names: list = field(default_factory=lambda: [""])
    n: int = 0

    def add(self, part, instance_id: int, class_id: int, albedo, tag: str = "") -> None:
        vertices, faces = part
        if tag not in self.part_names:
            self.part_names.append(tag)
        self.vertices.append(vertices)
        self.faces.append(faces + self.n)
        self.vertex_instance.append(np.full(len(vertices), instance_id, np.int32))
        self.vertex_class.append(np.full(len(vertices), class_id, np.int32))
        self.vertex_part.append(np.full(len(vertices), self.part_names.index(tag), np.int32))
        self.face_albedo.append(np.tile(np.asarray(albedo, np.float32), (len(faces), 1)))
        self.n += len(vertices)

    def build(self) -> dict[str, np.ndarray]:
        faces = np.vstack(self.faces)
        vertex_instance = np.concatenate(self.vertex_instance)
        vertex_class = np.concatenate(self.vertex_class)
        return {
            "vertices": np.vstack(self.vertices),
            "faces": faces,
            "vertex_instance": vertex_instance,
            "vertex_class": vertex_class,
            "vertex_part": np.concatenate(self.vertex_part),
            "face_instance": vertex_instance[faces[:, 0]],
            "face_class": vertex_class[faces[:, 0]],
            "face_albedo": np.vstack(self.face_albedo),
        }


def keep_faces(mesh: dict[str, np.ndarray], keep: np.ndarray) -> dict[str, np.ndarray]:
    """Drop faces (and the vertices no face uses any more), keeping every label aligned."""
    faces = mesh["faces"][keep]
    used = np.zeros(len(mesh["vertices"]), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    out = dict(mesh)
    out["faces"] = remap[faces]
    for key in ("vertices", "vertex_instance", "vertex_class", "vertex_part"):
        out[key] = mesh[key][used]
    for key in ("face_instance", "face_class", "face_albedo"):
        out[key] = mesh[key][keep]
    return out


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


# --------------------------------------------------------------------------- truth


def tight_upright_box(
    local_vertices: np.ndarray, R_world_from_local: np.ndarray, t_world_from_local
) -> Box3D:
    """The smallest box aligned with the object's own axes around its vertices (exact: its
    faces touch the extreme vertices)."""
    lo, hi = local_vertices.min(axis=0), local_vertices.max(axis=0)
    center_local = (lo + hi) / 2
    center = R_world_from_local @ center_local + np.asarray(t_world_from_local, dtype=np.float64)
    return Box3D(center, hi - lo, R_world_from_local)


def truth_table(scene: str, boxes, object_ids, classes, **extra) -> pd.DataFrame:
    return boxes_to_table(boxes, scene, object_ids, classes, **extra)


# --------------------------------------------------------------------------- cameras


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_from_cam for an OpenCV camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return pose_from_Rt(np.column_stack([x, y, z]), eye)


def perturb_pose(
    T: np.ndarray, rng: np.random.Generator, rot_sigma_rad: float, trans_sigma_m: float
) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    delta = Rotation.from_rotvec(rng.normal(0, rot_sigma_rad, 3)).as_matrix()
    out = T.copy()
    out[:3, :3] = delta @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + rng.normal(0, trans_sigma_m, 3)
    return out


# The bar over every frame of a batch of scenes (``all_scenes_progress``), while one runs.
_ALL_SCENES: list = []


@contextlib.contextmanager
def all_scenes_progress(total: int, desc: str = "all scenes"):
    """A tqdm bar of ``total`` frames that every scene's ``progress`` bar inside the block
    also advances: frames done out of all with an ETA, under each scene's own bar."""
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="frame", position=0)
    _ALL_SCENES.append(bar)
    try:
        yield bar
    finally:
        _ALL_SCENES.remove(bar)
        bar.close()


def progress(iterable, total: int, desc: str, enabled: bool = True):
    """tqdm progress bar (to stderr) of one scene's ``total`` frames, advancing the batch's
    bar too inside ``all_scenes_progress``; the plain iterable when disabled."""
    if not enabled:
        return iterable
    from tqdm import tqdm

    if not _ALL_SCENES:
        return tqdm(iterable, total=total, desc=desc, unit="frame", leave=False)
    return _counted(tqdm(iterable, total=total, desc=desc, unit="frame", leave=False, position=1), _ALL_SCENES[-1])  # fmt: skip


def _counted(items, bar):
    """``items``, advancing ``bar`` by one after each."""
    for item in items:
        yield item
        bar.update()


def class_palette(n: int, seed: int = 7) -> np.ndarray:
    """(n, 3) distinct albedos in [0.15, 0.9]."""
    rng = np.random.default_rng(seed)
    hues = (np.arange(n) / max(n, 1) + rng.uniform(0, 0.02)) % 1.0
    import colorsys

    return np.array([colorsys.hsv_to_rgb(h, 0.55, 0.85) for h in hues], dtype=np.float32)


def write_frame_images(
    folder: Path, frame_id: int, rgb, depth, instance, depth_scale: float = 1000.0
) -> dict[str, str]:
    """Write one frame's colour, depth and instance PNGs; returns their paths relative to
    ``folder`` (frames/<kind>/<frame_id:06d>.png)."""
    from workbench.dataio import images

    rel = {k: f"frames/{k}/{frame_id:06d}.png" for k in ("color", "depth", "instance")}
    for path in rel.values():
        (folder / path).parent.mkdir(parents=True, exist_ok=True)
    images.write_color(folder / rel["color"], rgb)
    images.write_depth(folder / rel["depth"], depth, depth_scale)
    images.write_instance(folder / rel["instance"], instance)
    return rel


def vertex_colors(mesh: dict) -> np.ndarray:
    """(V, 3) uint8: each vertex takes the albedo of a face that uses it."""
    colors = np.zeros((len(mesh["vertices"]), 3), np.float32)
    for k in range(3):
        colors[mesh["faces"][:, k]] = mesh["face_albedo"]
    return np.clip(np.round(colors * 255), 0, 255).astype(np.uint8)


def scene_mesh(mesh: dict):
    """A recipe's mesh dict (vertices, faces, face_albedo, vertex_instance, vertex_class) as
    the scene's Mesh, with per-vertex colours."""
    from workbench.structs import Mesh

    return Mesh(
        mesh["vertices"],
        mesh["faces"],
        vertex_colors(mesh),
        mesh["vertex_instance"],
        mesh["vertex_class"],
    )
