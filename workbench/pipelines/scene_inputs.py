"""What several drivers derive from a scene folder before their stages run: the truth 2D
boxes from its instance masks, the mesh index with its face classes (the segmenter's when
mesh_labels.npz has them), whether a back-projection method fits its mesh, the oracle's
detections with moving objects, the true box of an object in a frame, and the class size
priors of scenes' truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.frame_images import read_frame_images
from workbench.dataio.scene_folder import read_face_labels, read_scene
from workbench.dataio.truth import read_truth_tracks, with_moving_objects
from workbench.detect.oracle import NoisyOracle, truth_boxes_2d
from workbench.lift.config import METHODS
from workbench.lift.mesh_index import MeshIndex
from workbench.lift.size_priors import SizePriors, priors_from_truth
from workbench.pipelines.progress import frames_progress
from workbench.structs import Box3D, Scene

__all__ = [
    "TruthBoxes",
    "check_method_fits",
    "mesh_index",
    "oracle_detections",
    "priors_from_scenes",
    "truth_boxes",
]


def check_method_fits(scene: Scene, method: str) -> None:
    """Refuse (ValueError) a method that follows the mesh's classes on a mesh without any
    (no face_class_id in mesh_labels.npz, no vertex classes: a reconstructed mesh)."""
    if not METHODS[method].uses_classes:
        return
    vertex_classes = scene.mesh.class_id if scene.mesh is not None else None
    if read_face_labels(scene) is None and (vertex_classes is None or (vertex_classes < 0).all()):
        raise ValueError(
            f"{scene.root}: the mesh has no classes (no face_class_id in mesh_labels.npz, no "
            f"vertex classes), which --method {method} follows; a reconstructed mesh has "
            "none: use --method core, faces, dense or dense_faces"
        )


def truth_boxes(scene: Scene, min_pixels: int = 50, progress: bool = False) -> pd.DataFrame:
    """``detect.oracle.truth_boxes_2d`` with the instance masks read from the scene folder
    (a progress bar over the frames with ``progress``)."""
    read = frames_progress(
        lambda frame: read_frame_images(scene, frame)[1],
        len(scene.frames),
        "instance masks",
        progress,
    )
    return truth_boxes_2d(scene, read, min_pixels)


def mesh_index(scene: Scene, use_segmenter_labels: bool = True) -> MeshIndex:
    """The scene's mesh with per-face class labels: the segmenter's (``face_class_id`` in
    mesh_labels.npz) when present, else the class of each face's first vertex."""
    mesh = scene.mesh
    if mesh is None or mesh.n_faces == 0:
        where = f"{scene.root}/mesh.ply" if scene.root is not None else f"scene {scene.name!r}"
        raise ValueError(
            f"{where}: back-projection needs a triangle mesh, "
            + ("the scene has none" if mesh is None else "this one has no faces (a point cloud)")
        )
    face_class = read_face_labels(scene) if use_segmenter_labels else None
    if face_class is None and mesh.class_id is not None:
        face_class = mesh.class_id[mesh.faces[:, 0]]
    return MeshIndex(mesh.vertices, mesh.faces, face_class)


def oracle_detections(scene: Scene, preset: str = "default", truth_2d=None) -> pd.DataFrame:
    """The noisy oracle's detections (``detect.oracle``) from the scene's instance masks,
    moving objects included (``with_moving_objects``)."""
    if truth_2d is None:
        truth_2d = truth_boxes(with_moving_objects(scene))
    return NoisyOracle(preset)(scene, truth_2d)


class TruthBoxes:
    """The true world box of an object in a frame: a moving object's (truth/tracks.parquet)
    at that frame, else the static truth table's; ``None`` for objects of neither."""

    def __init__(self, scene: Scene):
        self.static = scene.truth.set_index("object_id")
        moving = read_truth_tracks(scene.root) if scene.root is not None else None
        self.moving = moving.set_index(["frame_id", "object_id"]) if moving is not None else None

    def __call__(self, frame_id: int, object_id: int) -> tuple[Box3D, str] | None:
        if self.moving is not None and (frame_id, object_id) in self.moving.index:
            m = self.moving.loc[(frame_id, object_id)]
            return Box3D.from_upright([m.cx, m.cy, m.cz], [m.sx, m.sy, m.sz], m.yaw), m["class"]
        if object_id in self.static.index:
            t = self.static.loc[object_id]
            return Box3D([t.cx, t.cy, t.cz], [t.sx, t.sy, t.sz], np.reshape(t.R, (3, 3))), t["class"]  # fmt: skip
        return None


def priors_from_scenes(scene_dirs) -> SizePriors:
    """Class size priors (``lift.size_priors``) from the truth of scene folders, their
    moving objects (people) included at their first frame's box."""
    tables, names = [], []
    for folder in scene_dirs:
        scene = read_scene(folder, load_mesh=False)
        if scene.truth is None:
            raise ValueError(f"{folder}: the scene has no truth (truth/objects.parquet) to measure sizes on")  # fmt: skip
        tables.append(with_moving_objects(scene).truth)
        names.append(scene.name if scene.name else str(folder))
    return priors_from_truth(tables, tuple(f"{n} ({Path(f).name})" for n, f in zip(names, scene_dirs, strict=True)))  # fmt: skip
