"""The label stage: objects from an instance-segmented reconstruction, their boxes, and per
frame the 9 projected control points with the filters of the localisation thesis (4.2).

Every object and every (frame, object) candidate keeps a row; dropped ones say why
(``reason``) and carry the value measured (``reason_value``):

objects:   ``too_few_vertices`` (count), ``size_ratio`` (the worst side ratio to the class
           template, outside ``size_ratio_range``);
frames:    ``invalid_pose``, ``behind_camera`` (centre z, m), ``centre_outside`` (the centre's
           distance outside the image, px), ``corners_outside`` (corners inside), ``occluded``
           (occluded fraction by ``occlusion_method``; 1 when the object has no pixel in the
           frame's instance image), ``too_small`` (2D box's shorter side, px).

Each label row carries three 2D boxes: x1..y2 the projected 3D box (BOP's bbox_obj), mesh_*
the projected object vertices, vis_* the tight box of the object's own pixels in the
instance image (BOP's bbox_visib, with ``visible_pixels``), and per control point a COCO
visibility flag ``kv0..kv8`` (2 seen, 1 off the image or occluded).

Checks run in that order; the first failing one is the reason. Visible fractions are
measured for candidates that pass the geometric checks (NaN otherwise).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import pandas as pd
from tqdm import tqdm

from workbench.box_table import boxes_to_table
from workbench.camera import in_image, project
from workbench.image_boxes import mask_boxes
from workbench.labels.canonical import DEFAULT_CLASS_SPECS, ClassSpec, canonicalize, spec_for
from workbench.labels.fitting import Fit, FitConfig, fit_upright
from workbench.labels.floor import FloorConfig, extend_to_floor, fit_floor
from workbench.labels.visibility import (
    SilhouetteCaster,
    visible_fraction_depth,
    visible_fraction_mask,
)
from workbench.render import Renderer
from workbench.structs import Box3D, Frame, Scene
from workbench.transforms import is_rigid_transform

REASONS = (
    "kept", "too_few_vertices", "size_ratio", "invalid_pose", "behind_camera",
    "centre_outside", "corners_outside", "occluded", "too_small",
)  # fmt: skip


@dataclass(frozen=True)
class LabelConfig:
    """The label stage's settings: box fit, the floor the boxes of floor-standing classes are
    extended to (``floor``; None: boxes as fitted), the thesis' filters (size ratio, corners
    in image, occluded fraction, minimum box size in pixels) and the occlusion test."""

    fit: FitConfig = FitConfig(method="min_area")
    floor: FloorConfig | None = FloorConfig()
    class_specs: tuple[ClassSpec, ...] = DEFAULT_CLASS_SPECS
    min_vertices: int = 20
    size_ratio_range: tuple[float, float] = (0.5, 2.0)
    min_corners_in_image: int = 5
    occlusion_method: str = "depth"  # or "mask"
    max_occluded_fraction: float = 0.4
    depth_tolerance: float = 0.015
    min_box_px: float = 10.0
    silhouette_max_rays: int = 20000

    def __post_init__(self) -> None:
        if self.occlusion_method not in ("depth", "mask"):
            raise ValueError(
                f"LabelConfig.occlusion_method must be 'depth' or 'mask', got {self.occlusion_method!r}"
            )
        lo, hi = self.size_ratio_range
        if not 0 < lo <= 1 <= hi:
            raise ValueError(
                f"LabelConfig.size_ratio_range must satisfy 0 < lo <= 1 <= hi, got {self.size_ratio_range}"
            )
        if not 0 <= self.min_corners_in_image <= 8:
            raise ValueError("LabelConfig.min_corners_in_image must lie in [0, 8]")

    def to_dict(self) -> dict:
        """A JSON-ready dict of every field (the manifest's ``config``)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> LabelConfig:
        """The config a ``to_dict`` (or a user's JSON) describes; unknown keys are an error."""
        data = dict(data)
        fit = FitConfig(**{"method": "min_area", **data.pop("fit", {})})
        floor = data.pop("floor", {})
        floor = None if floor is None else FloorConfig(**floor)
        specs = tuple(
            ClassSpec(
                **{
                    **s,
                    "template_size": tuple(s["template_size"]) if s.get("template_size") else None,
                }
            )
            for s in data.pop("class_specs", [asdict(s) for s in DEFAULT_CLASS_SPECS])
        )
        for key in ("size_ratio_range",):
            if key in data:
                data[key] = tuple(data[key])
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"label config: unknown keys {sorted(unknown)}")
        return cls(fit=fit, floor=floor, class_specs=specs, **data)


@dataclass
class SceneObject:
    """One instance of the reconstruction while it is labelled: its vertices and faces, the fitted
    box and why it was dropped."""

    object_id: int
    class_name: str
    vertices: np.ndarray  # (N, 3) world
    faces: np.ndarray  # (F, 3) indices into vertices
    fit: Fit | None = None
    box: Box3D | None = None
    floor_gap_m: float = 0.0
    symmetry: str = "1"
    reason: str = "kept"
    reason_value: float = math.nan
    caster: SilhouetteCaster | None = field(default=None, repr=False)

    @property
    def kept(self) -> bool:
        return self.reason == "kept"


@dataclass
class LabelResult:
    """The label stage's output: objects (one row per object, box columns, kept, reason),
    frame_labels (one row per frame and object: the 9 projected control points in pixels, 2D
    box, visible fractions, kept, reason) and the yaw sweeps."""

    objects: pd.DataFrame
    frame_labels: pd.DataFrame
    sweeps: pd.DataFrame
    scene_objects: list[SceneObject] = field(default_factory=list, repr=False)

    def counts(self) -> dict[str, int]:
        """reason -> how many objects and labels it dropped (``kept``: labels kept)."""
        labels = self.frame_labels["reason"].value_counts().to_dict()
        objects = self.objects.loc[~self.objects["kept"], "reason"].value_counts().to_dict()
        return {
            reason: int(labels.get(reason, 0) + objects.get(reason, 0))
            for reason in REASONS
            if labels.get(reason, 0) or objects.get(reason, 0)
        }


def _up_rotation(up_axis: str) -> np.ndarray:
    """R with R @ up = +z (identity for +z scenes)."""
    axis = {"x": 0, "y": 1, "z": 2}[up_axis[1]]
    sign = 1.0 if up_axis[0] == "+" else -1.0
    table = {
        (2, 1.0): np.eye(3),
        (2, -1.0): np.diag([1.0, -1.0, -1.0]),
        (1, 1.0): np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),
        (1, -1.0): np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),
        (0, 1.0): np.array([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]]),
        (0, -1.0): np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]]),
    }
    return table[(axis, sign)]


def extract_objects(scene: Scene) -> list[SceneObject]:
    """One SceneObject per instance id of the reconstruction's vertex labels."""
    mesh = scene.mesh
    if mesh is None or mesh.instance_id is None:
        raise ValueError(
            f"scene {scene.name!r}: the reconstruction has no per-vertex instance labels"
        )
    objects = []
    face_instance = mesh.instance_id[mesh.faces[:, 0]] if mesh.n_faces else np.zeros(0, np.int32)
    for object_id in np.unique(mesh.instance_id):
        if object_id < 0:
            continue
        idx = np.flatnonzero(mesh.instance_id == object_id)
        class_ids = mesh.class_id[idx] if mesh.class_id is not None else np.full(len(idx), -1)
        values, counts = np.unique(class_ids, return_counts=True)
        class_id = int(values[np.argmax(counts)])
        name = (
            scene.classes[class_id] if 0 <= class_id < len(scene.classes) else f"class_{class_id}"
        )
        remap = np.full(mesh.n_vertices, -1, np.int64)
        remap[idx] = np.arange(len(idx))
        faces = remap[mesh.faces[face_instance == object_id]]
        faces = faces[(faces >= 0).all(axis=1)]
        objects.append(SceneObject(int(object_id), name, mesh.vertices[idx], faces))
    return objects


def fit_objects(objects: list[SceneObject], scene: Scene, config: LabelConfig) -> pd.DataFrame:
    """Fit, extend to the floor (floor-standing classes), canonicalise and size-filter each
    object in place; returns the sweep table."""
    R_up = _up_rotation(scene.up_axis)
    floor = None
    standing = any(spec_for(o.class_name, config.class_specs).on_floor for o in objects)
    if standing and config.floor is not None and scene.mesh is not None and scene.mesh.instance_id is not None:  # fmt: skip
        floor = fit_floor(scene.mesh.vertices @ R_up.T, scene.mesh.faces, scene.mesh.instance_id < 0, config.floor)  # fmt: skip
    sweeps = []
    for obj in objects:
        if len(obj.vertices) < config.min_vertices:
            obj.reason, obj.reason_value = "too_few_vertices", float(len(obj.vertices))
            continue
        levelled = obj.vertices @ R_up.T
        fit = fit_upright(levelled, config.fit)
        spec = spec_for(obj.class_name, config.class_specs)
        if floor is not None and spec.on_floor and fit.box.is_upright():
            extended, obj.floor_gap_m = extend_to_floor(fit.box, floor, config.floor)
            fit = replace(fit, box=extended)
        box, symmetry = (
            canonicalize(fit.box, levelled, spec)
            if fit.box.is_upright()
            else (fit.box, spec.symmetry)
        )
        obj.fit = fit
        obj.symmetry = symmetry
        obj.box = Box3D(R_up.T @ box.center, box.size, R_up.T @ box.R)
        if fit.sweep is not None:
            sweeps.append(fit.sweep.assign(object_id=obj.object_id, **{"class": obj.class_name}))
        if spec.template_size is not None:
            ratios = box.size / np.asarray(spec.template_size)
            lo, hi = config.size_ratio_range
            worst = float(ratios[np.argmax(np.maximum(ratios / hi, lo / ratios))])
            if np.any(ratios < lo) or np.any(ratios > hi):
                obj.reason, obj.reason_value = "size_ratio", worst
    return (
        pd.concat(sweeps, ignore_index=True)
        if sweeps
        else pd.DataFrame(
            columns=["offset_deg", "yaw_deg", "volume", "footprint_area", "object_id", "class"]
        )
    )


def objects_table(scene: Scene, objects: list[SceneObject], config: LabelConfig) -> pd.DataFrame:
    """The objects table of the fitted (and unfitted) objects, sorted by object id."""
    rows = [o for o in objects if o.box is not None]
    table = boxes_to_table(
        [o.box for o in rows], scene.name, [o.object_id for o in rows], [o.class_name for o in rows],
        fit_method=[config.fit.label] * len(rows),
        symmetry=[o.symmetry for o in rows],
        n_vertices=[len(o.vertices) for o in rows],
        footprint_area=[o.fit.footprint_area for o in rows],
        floor_gap_m=[o.floor_gap_m for o in rows],
        kept=[o.kept for o in rows],
        reason=[o.reason for o in rows],
        reason_value=[o.reason_value for o in rows],
    )  # fmt: skip
    unfitted = [o for o in objects if o.box is None]
    if unfitted:
        extra = pd.DataFrame(
            {"scene": scene.name, "object_id": [o.object_id for o in unfitted], "class": [o.class_name for o in unfitted],
             "fit_method": config.fit.label, "n_vertices": [len(o.vertices) for o in unfitted], "kept": False,
             "reason": [o.reason for o in unfitted], "reason_value": [o.reason_value for o in unfitted]}
        )  # fmt: skip
        table = pd.concat([table, extra], ignore_index=True)
    table["kept"] = table["kept"].astype(bool)  # object dtype when no object was fitted
    return table.sort_values("object_id", ignore_index=True)


def _inside(uv: np.ndarray, valid: np.ndarray, width: int, height: int) -> np.ndarray:
    return valid & in_image(uv, width, height)


def label_frame(
    frame: Frame,
    objects: list[SceneObject],
    depth: np.ndarray | None,
    instance: np.ndarray | None,
    config: LabelConfig,
    scene_name: str,
) -> list[dict]:
    """One row per kept object for this frame."""
    rows = []
    camera = frame.camera
    K = camera.intrinsics
    W, H = K.width, K.height
    pose_ok = frame.valid and is_rigid_transform(camera.T_world_from_cam)
    ids = [obj.object_id for obj in objects if obj.kept]
    visible_boxes, visible_pixels = (
        mask_boxes(instance, ids)
        if instance is not None
        else (np.full((len(ids), 4), np.nan), None)
    )
    visible = {i: k for k, i in enumerate(ids)}
    for obj in objects:
        if not obj.kept:
            continue
        row = {"scene": scene_name, "frame_id": frame.frame_id, "object_id": obj.object_id, "class": obj.class_name,
               "kept": False, "reason": "kept", "reason_value": math.nan, "visible_fraction_mask": math.nan,
               "visible_fraction_depth": math.nan, "corners_in_image": 0}  # fmt: skip
        k = visible[obj.object_id]
        row.update(
            zip(("vis_x1", "vis_y1", "vis_x2", "vis_y2"), visible_boxes[k].tolist(), strict=True)
        )
        row["visible_pixels"] = int(visible_pixels[k]) if visible_pixels is not None else -1
        uv = np.full((9, 2), np.nan)
        if not pose_ok:
            row["reason"] = "invalid_pose"
        else:
            uv, valid = project(camera, obj.box.control_points())
            center_cam_z = float((camera.T_cam_from_world @ np.append(obj.box.center, 1.0))[2])
            inside = _inside(uv, valid, W, H)
            row["corners_in_image"] = int(inside[:8].sum())
            if not valid[8]:
                row["reason"], row["reason_value"] = "behind_camera", center_cam_z
            elif not inside[8]:
                du = max(-0.5 - uv[8, 0], uv[8, 0] - (W - 0.5), 0.0)
                dv = max(-0.5 - uv[8, 1], uv[8, 1] - (H - 0.5), 0.0)
                row["reason"], row["reason_value"] = "centre_outside", float(math.hypot(du, dv))
            elif row["corners_in_image"] < config.min_corners_in_image:
                row["reason"], row["reason_value"] = (
                    "corners_outside",
                    float(row["corners_in_image"]),
                )
            else:
                row.update(_measure(obj, camera, uv, valid, depth, instance, config))
                occluded = 1.0 - row[f"visible_fraction_{config.occlusion_method}"]
                x1, y1, x2, y2 = row["x1"], row["y1"], row["x2"], row["y2"]
                if row["visible_pixels"] == 0:  # no pixel of its own in the instance image
                    row["reason"], row["reason_value"] = "occluded", 1.0
                elif not math.isfinite(occluded) or occluded > config.max_occluded_fraction:
                    row["reason"], row["reason_value"] = "occluded", occluded
                elif min(x2 - x1, y2 - y1) < config.min_box_px:
                    row["reason"], row["reason_value"] = "too_small", float(min(x2 - x1, y2 - y1))
                else:
                    row["kept"] = True
        flags = (
            keypoint_visibility(camera, obj.box, uv, depth, config.depth_tolerance)
            if pose_ok
            else np.zeros(9, np.int64)
        )
        for k in range(9):
            row[f"u{k}"], row[f"v{k}"] = float(uv[k, 0]), float(uv[k, 1])
            row[f"kv{k}"] = int(flags[k])
        rows.append(row)
    return rows


def keypoint_visibility(camera, box: Box3D, uv, depth, tolerance: float) -> np.ndarray:
    """COCO visibility flags of the 9 control points: 2 in the image and not behind the
    surface the depth image sees there (within ``tolerance`` metres; no depth: in the image
    is enough), 1 otherwise (labelled, not visible: off the image, occluded or behind the
    camera). (9,) int."""
    uv = np.asarray(uv, dtype=np.float64)
    K = camera.intrinsics
    points = box.control_points()
    z = (points @ camera.T_cam_from_world[:3, :3].T + camera.T_cam_from_world[:3, 3])[:, 2]
    finite = np.isfinite(uv).all(axis=1)
    inside = finite & (z > 0) & in_image(np.where(finite[:, None], uv, -1e9), K.width, K.height)
    flags = np.where(inside, 2, 1)
    if depth is not None and inside.any():
        col = np.clip(np.rint(uv[inside, 0]).astype(np.int64), 0, K.width - 1)
        row = np.clip(np.rint(uv[inside, 1]).astype(np.int64), 0, K.height - 1)
        surface = np.asarray(depth)[row, col]
        hidden = (surface > 0) & np.isfinite(surface) & (z[inside] > surface + tolerance)
        flags[np.flatnonzero(inside)[hidden]] = 1
    return flags.astype(np.int64)


def _measure(obj: SceneObject, camera, uv, valid, depth, instance, config: LabelConfig) -> dict:
    K = camera.intrinsics
    W, H = K.width, K.height
    corners = uv[:8][valid[:8]]
    x1, y1 = np.clip(corners.min(axis=0), -0.5, [W - 0.5, H - 0.5])
    x2, y2 = np.clip(corners.max(axis=0), -0.5, [W - 0.5, H - 0.5])
    out = {"x1": float(x1), "y1": float(y1), "x2": float(x2), "y2": float(y2)}
    mesh_uv, mesh_valid = project(camera, obj.vertices)
    if mesh_valid.any():
        m = mesh_uv[mesh_valid]
        lo = np.clip(m.min(axis=0), -0.5, [W - 0.5, H - 0.5])
        hi = np.clip(m.max(axis=0), -0.5, [W - 0.5, H - 0.5])
        out.update(
            mesh_x1=float(lo[0]), mesh_y1=float(lo[1]), mesh_x2=float(hi[0]), mesh_y2=float(hi[1])
        )
    if instance is not None:
        out["visible_fraction_mask"] = visible_fraction_mask(
            camera, obj.vertices, instance, obj.object_id
        )
    if depth is not None and len(obj.faces):
        if obj.caster is None:
            obj.caster = SilhouetteCaster(obj.vertices, obj.faces)
        fraction, n = visible_fraction_depth(
            obj.caster, camera, corners, depth, config.depth_tolerance, config.silhouette_max_rays
        )
        out["visible_fraction_depth"] = fraction
        out["silhouette_samples"] = n
    return out


def label_scene(
    scene: Scene,
    config: LabelConfig | None = None,
    frame_images=None,
    progress: bool = False,
    on_frame=None,
) -> LabelResult:
    """Label every object in every frame.

    ``frame_images(frame) -> (depth (H, W) metres or None, instance (H, W) ids or None)``
    supplies each frame's images (``pipelines.labels.label_scene_folder`` reads them from the
    scene folder); whatever it does not supply, or all when it is None, is rendered from the
    reconstruction. The stage reads no files. ``progress`` shows a bar over the frames;
    ``on_frame()``, when given, is called after each frame (a driver's progress across
    processes).
    """
    config = config or LabelConfig()
    if scene.mesh is None or scene.mesh.n_faces == 0:
        where = f"{scene.root}/mesh.ply" if scene.root is not None else f"scene {scene.name!r}"
        raise ValueError(
            f"{where}: labels need a triangle mesh (occlusion tests and rendered masks use its "
            + (
                "surface); the scene has none"
                if scene.mesh is None
                else "surface); it has no faces"
            )
        )
    objects = extract_objects(scene)
    sweeps = fit_objects(objects, scene, config)
    frame_images = FrameImages(scene, frame_images)
    rows = []
    frames = scene.frames
    iterator = frames
    if progress:
        iterator = tqdm(frames, desc=f"{scene.name}: labels", unit="frame", leave=False)
    for frame in iterator:
        depth, instance = frame_images(frame) if frame.valid else (None, None)
        rows += label_frame(frame, objects, depth, instance, config, scene.name)
        if on_frame is not None:
            on_frame()
    columns = ["scene", "frame_id", "object_id", "class", "kept", "reason", "reason_value", "visible_fraction_mask",
               "visible_fraction_depth", "corners_in_image", *[f"{a}{k}" for k in range(9) for a in "uv"],
               *[f"kv{k}" for k in range(9)], "x1", "y1", "x2", "y2", "mesh_x1", "mesh_y1", "mesh_x2", "mesh_y2",
               "vis_x1", "vis_y1", "vis_x2", "vis_y2", "visible_pixels", "silhouette_samples"]  # fmt: skip
    frame_labels = pd.DataFrame(rows).reindex(columns=columns)
    if frame_labels.empty:  # keep the column types a non-empty table has
        frame_labels = frame_labels.astype(
            {
                "frame_id": "int64",
                "object_id": "int64",
                "kept": bool,
                "corners_in_image": "int64",
                "visible_pixels": "int64",
                **{f"kv{k}": "int64" for k in range(9)},
            }
        )
    return LabelResult(objects_table(scene, objects, config), frame_labels, sweeps, objects)


class FrameImages:
    """Depth and instance images of a scene's frames: from ``read(frame) -> (depth or None,
    instance or None)`` (e.g. ``dataio.scene_folder.read_frame_images``), and whatever that
    lacks rendered from the reconstruction (the label stage then uses the reconstruction's
    own view of the scene)."""

    def __init__(self, scene: Scene, read=None):
        self.scene = scene
        self.read = read
        self._renderer = None

    def __call__(self, frame: Frame):
        depth, instance = self.read(frame) if self.read is not None else (None, None)
        if depth is None or instance is None:
            rendered = self.renderer().render(frame.camera, with_rgb=False)
            depth = rendered.depth if depth is None else depth
            instance = rendered.instance_id if instance is None else instance
        return depth, instance

    def renderer(self):
        """The renderer of the reconstruction, built on first use."""
        if self._renderer is None:
            self._renderer = Renderer.from_mesh(self.scene.mesh)
        return self._renderer
