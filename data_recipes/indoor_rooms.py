"""indoor_rooms: a furnished room scanned by a hand-held RGB-D camera, ScanNet-like.

A room (floor and four walls) holds furniture of the classes chair, table, couch, cabinet,
bed, each instance sized within its class range, turned by a random yaw and placed without
interpenetration; tables are rectangular, square (4-fold symmetric) or round (continuous
symmetry). A hand-held camera walks a loop at eye height looking around the room
(640x480, ScanNet's depth intrinsics). Frames are rendered from the clean scene.

The reconstruction written as mesh.ply is degraded the way ScanNet's are (the localisation
thesis, "limitations of ScanNet"), each defect switchable with a strength:
missing bottoms (fraction of downward faces removed), sides against walls (fraction of
faces facing a wall within 0.2 m removed), thin legs partly missing (fraction of each leg's
height missing from the floor up), vertex noise (sigma in metres), uneven vertex density
(extra midpoint-subdivision levels drawn per part, up to 2 x strength), floor tilt
(degrees), pose noise on the stored frame poses (degrees and centimetres sigma).

truth/objects.parquet holds the true boxes: tight around each object's clean vertices in
its own axes, with shape and symmetry columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from data_recipes.common import (
    Degradation,
    MeshBuilder,
    box,
    class_palette,
    cylinder,
    face_normals,
    keep_faces,
    look_at,
    perturb_pose,
    placed,
    progress,
    rotation_x,
    rotation_z,
    scene_mesh,
    tight_upright_box,
    truth_table,
    write_frame_images,
)
from data_recipes.indoor_views import FrameColours, clutter_boxes, frame_lighting, object_views
from workbench.boxes import rotated_rectangle_intersection_area
from workbench.dataio.atomic import atomic_directory
from workbench.dataio.scene_folder import write_scene_files
from workbench.render import Renderer, ShadingConfig
from workbench.structs import Camera, Distortion, Frame, Intrinsics, Mesh, Scene

CLASSES = ("chair", "table", "couch", "cabinet", "bed")
# Full extents (x = width, y = depth, z = height), metres.
SIZE_RANGES = {
    "chair": ((0.42, 0.58), (0.42, 0.58), (0.80, 1.00)),
    "table": ((1.00, 1.80), (0.60, 1.00), (0.70, 0.78)),
    "couch": ((1.60, 2.30), (0.80, 1.00), (0.75, 0.90)),
    "cabinet": ((0.40, 1.20), (0.35, 0.60), (0.80, 2.00)),
    "bed": ((1.40, 1.80), (1.95, 2.15), (0.80, 1.10)),
}
COUNTS = {"chair": 4, "table": 2, "couch": 1, "cabinet": 2, "bed": 1}


@dataclass(frozen=True)
class IndoorDegradations:
    missing_bottoms: Degradation = Degradation(True, 0.9)
    wall_sides: Degradation = Degradation(True, 0.8)
    thin_legs: Degradation = Degradation(True, 0.5)
    vertex_noise: Degradation = Degradation(True, 0.004)
    uneven_density: Degradation = Degradation(True, 1.0)
    floor_tilt: Degradation = Degradation(True, 0.7)
    pose_noise: Degradation = Degradation(True, 0.3)  # degrees; translation sigma = strength cm

    def off(self) -> IndoorDegradations:
        return IndoorDegradations(
            *(replace(getattr(self, f), enabled=False) for f in self.__dataclass_fields__)
        )

    def only(self, name: str) -> IndoorDegradations:
        off = self.off()
        return replace(off, **{name: replace(getattr(self, name), enabled=True)})


@dataclass(frozen=True)
class IndoorRoomsConfig:
    name: str = "indoor_rooms"
    seed: int = 0
    room_size: tuple[float, float] = (7.0, 6.0)
    wall_height: float = 2.6
    counts: dict = field(default_factory=lambda: dict(COUNTS))
    n_frames: int = 150
    width: int = 640
    height: int = 480
    subdivisions: int = (
        3  # midpoint-subdivision levels of box parts (4 ** n triangles per face pair)
    )
    degradations: IndoorDegradations = IndoorDegradations()
    progress: bool = True
    # The thesis' single-object renders (SIXD-like) switch these on: "object" views look at
    # a random object from a random side, height and distance, off the image centre; walls,
    # floor and furniture get random colours (new ones in every frame with
    # appearance_per_frame); each frame a random light; unlabelled clutter boxes stand on
    # the floor.
    views: str = "loop"  # "loop": the hand-held loop; "object": random views of the objects
    against_wall: float = 0.8  # probability that a cabinet, bed or couch stands at a wall
    clutter: int = 0
    random_appearance: bool = False
    appearance_per_frame: bool = False  # with random_appearance: new colours in every frame
    random_lighting: bool = False
    # One known mesh (the thesis' setting: one object model in random textures): with a
    # seed, every scene's objects take their size and shape from it (the n-th object of a
    # class is the same mesh in every scene), while placement, colour, views and the room
    # still vary.
    object_seed: int | None = None

    def __post_init__(self) -> None:
        if self.views not in ("loop", "object"):
            raise ValueError(f"views must be 'loop' or 'object', got {self.views!r}")
        if not 0 <= self.against_wall <= 1 or self.clutter < 0:
            raise ValueError("against_wall must be in [0, 1] and clutter >= 0")

    @property
    def intrinsics(self) -> Intrinsics:
        # ScanNet's depth camera (577.6 px at 640x480), scaled to the image size.
        scale = self.width / 640.0
        return Intrinsics(
            577.59 * scale,
            578.73 * scale,
            (self.width - 1) / 2,
            (self.height - 1) / 2,
            self.width,
            self.height,
        )


PRESETS = {
    "tiny": IndoorRoomsConfig(
        room_size=(5.0, 4.5), counts={"chair": 2, "table": 1, "couch": 1, "cabinet": 1, "bed": 0},
        n_frames=6, width=320, height=240, subdivisions=2,
    ),
    "default": IndoorRoomsConfig(),
    # Training data for the keypoint network: many rooms, few frames each (a room's 150
    # frames of one loop show the same ten objects; new rooms show new ones).
    "train": IndoorRoomsConfig(n_frames=40),
    # The thesis' own setting (its section 5.1): one couch (its sofa) in random views, random
    # colours and light, clutter around it; a clean reconstruction, as a known mesh.
    "single": IndoorRoomsConfig(
        room_size=(12.0, 12.0), counts={"couch": 1}, n_frames=40, views="object",
        against_wall=0.0, clutter=8, random_appearance=True, random_lighting=True,
        degradations=IndoorDegradations().off(), object_seed=0, appearance_per_frame=True,
    ),
}  # fmt: skip


# --------------------------------------------------------------------------- furniture


def _furniture_parts(kind: str, size: np.ndarray, rng: np.random.Generator, sub: int):
    """Parts of one piece in its local frame (origin at the footprint centre, floor z = 0).
    Returns [(vertices, faces, tag)], shape, symmetry."""
    sx, sy, sz = size
    parts = []
    shape, symmetry = "rect", 1

    def add(part, tag=""):
        parts.append((*part, tag))

    if kind == "chair":
        seat_h, leg = 0.5 * sz, 0.04
        add(placed(box((sx, sy, 0.05), sub), t=(0, 0, seat_h + 0.025)), "seat")
        for ix in (-1, 1):
            for iy in (-1, 1):
                add(
                    placed(
                        box((leg, leg, seat_h), max(sub - 2, 0)),
                        t=(ix * (sx - leg) / 2, iy * (sy - leg) / 2, seat_h / 2),
                    ),
                    "leg",
                )
        back_h = sz - seat_h - 0.05
        add(
            placed(
                box((sx, 0.05, back_h), sub), t=(0, (sy - 0.05) / 2, seat_h + 0.05 + back_h / 2)
            ),
            "back",
        )
    elif kind == "table":
        style = rng.choice(["rect", "square", "round"], p=[0.5, 0.25, 0.25])
        shape = str(style)
        top = 0.04
        if style == "round":
            d = min(sx, sy)
            size[0] = size[1] = d
            symmetry = "continuous"
            add(placed(cylinder(d / 2, top, 48, 2), t=(0, 0, sz - top / 2)), "top")
            add(placed(cylinder(0.05, sz - top, 12, 4), t=(0, 0, (sz - top) / 2)), "leg")
            add(placed(cylinder(d / 4, 0.03, 24, 1), t=(0, 0, 0.015)), "base")
        else:
            if style == "square":
                sx = sy = min(sx, sy) if min(sx, sy) > 0.7 else 0.8
                size[0] = size[1] = sx
                symmetry = 4
            else:
                symmetry = 2
            leg = 0.05
            add(placed(box((sx, sy, top), sub), t=(0, 0, sz - top / 2)), "top")
            for ix in (-1, 1):
                for iy in (-1, 1):
                    add(
                        placed(
                            box((leg, leg, sz - top), max(sub - 2, 0)),
                            t=(ix * (sx / 2 - leg), iy * (sy / 2 - leg), (sz - top) / 2),
                        ),
                        "leg",
                    )
    elif kind == "couch":
        base_h = 0.45 * sz
        arm_w = 0.15 * sx / 1.9
        add(placed(box((sx, sy, base_h), sub), t=(0, 0, base_h / 2)), "base")
        add(placed(box((sx, 0.22 * sy, sz), sub), t=(0, sy / 2 - 0.11 * sy, sz / 2)), "back")
        for side in (-1, 1):
            add(
                placed(
                    box((arm_w, sy, 0.65 * sz), sub), t=(side * (sx / 2 - arm_w / 2), 0, 0.325 * sz)
                ),
                "arm",
            )
    elif kind == "cabinet":
        add(placed(box((sx, sy, sz), sub), t=(0, 0, sz / 2)), "body")
    elif kind == "bed":
        frame_h = 0.45
        add(placed(box((sx, sy, frame_h), sub), t=(0, 0, frame_h / 2)), "frame")
        add(placed(box((sx, 0.08, sz), sub), t=(0, sy / 2 - 0.04, sz / 2)), "headboard")
    else:
        raise ValueError(f"unknown furniture class {kind!r}")
    return parts, shape, symmetry


def known_object_rng(config: IndoorRoomsConfig, index: int, stream: int = 0):
    """The random stream of the known object ``index`` (its size or its shape), the same in
    every scene of ``config.object_seed``."""
    return np.random.default_rng([config.object_seed, index, stream])


def _room_parts(config: IndoorRoomsConfig):
    L, W = config.room_size
    H, t = config.wall_height, 0.1
    sub = config.subdivisions + 1
    return [
        (placed(box((L, W, t), sub), t=(0, 0, -t / 2)), "floor"),
        (placed(box((L + 2 * t, t, H), sub), t=(0, -W / 2 - t / 2, H / 2)), "wall"),
        (placed(box((L + 2 * t, t, H), sub), t=(0, W / 2 + t / 2, H / 2)), "wall"),
        (placed(box((t, W, H), sub), t=(-L / 2 - t / 2, 0, H / 2)), "wall"),
        (placed(box((t, W, H), sub), t=(L / 2 + t / 2, 0, H / 2)), "wall"),
    ]


def _place_objects(config: IndoorRoomsConfig, rng: np.random.Generator):
    """Sample sizes, yaws and positions without interpenetration (footprints 0.1 m apart)."""
    L, W = config.room_size
    placed_objects = []
    order = [
        k
        for k in ("bed", "couch", "cabinet", "table", "chair")
        for _ in range(config.counts.get(k, 0))
    ]
    for index, kind in enumerate(order):
        size = np.array([rng.uniform(*r) for r in SIZE_RANGES[kind]])
        if config.object_seed is not None:  # the draw above still keeps the scene's stream
            known = known_object_rng(config, index)
            size = np.array([known.uniform(*r) for r in SIZE_RANGES[kind]])
        against_wall = kind in ("cabinet", "bed", "couch") and rng.random() < config.against_wall
        for _attempt in range(200):
            if against_wall:
                wall = int(rng.integers(4))
                yaw = [0.0, math.pi, -math.pi / 2, math.pi / 2][wall] + rng.normal(0, 0.01)
                depth = size[1] / 2 + 0.02
                along = rng.uniform(-1, 1)
                if wall == 0:  # back towards +y wall
                    center = (along * (L / 2 - size[0] / 2 - 0.1), W / 2 - depth)
                elif wall == 1:
                    center = (along * (L / 2 - size[0] / 2 - 0.1), -W / 2 + depth)
                elif wall == 2:
                    center = (L / 2 - depth, along * (W / 2 - size[0] / 2 - 0.1))
                else:
                    center = (-L / 2 + depth, along * (W / 2 - size[0] / 2 - 0.1))
            else:
                yaw = rng.uniform(-math.pi, math.pi)
                reach = 0.5 * math.hypot(size[0], size[1])
                center = (
                    rng.uniform(-L / 2 + reach, L / 2 - reach),
                    rng.uniform(-W / 2 + reach, W / 2 - reach),
                )
            ok = True
            for other in placed_objects:
                area = rotated_rectangle_intersection_area(
                    [center],
                    [size[:2] + 0.1],
                    [yaw],
                    [other["center"]],
                    [other["size"][:2] + 0.1],
                    [other["yaw"]],
                )[0]
                if area > 0:
                    ok = False
                    break
            if ok:
                placed_objects.append(
                    {
                        "kind": kind,
                        "size": size,
                        "yaw": yaw,
                        "center": center,
                        "against_wall": against_wall,
                        "index": index,
                    }
                )
                break
    return placed_objects


# --------------------------------------------------------------------------- building


def build_scene(config: IndoorRoomsConfig):
    """Clean mesh (as MeshBuilder arrays), the degraded reconstruction and the truth boxes."""
    rng = np.random.default_rng(config.seed)
    # The single-object setting's random draws come from their own stream, so the default
    # rooms stay byte-identical.
    look = np.random.default_rng([config.seed, 3])
    palette = class_palette(len(CLASSES))
    builder = MeshBuilder()
    for part, tag in _room_parts(config):
        albedo = (0.55, 0.5, 0.45) if tag == "floor" else (0.8, 0.8, 0.78)
        if config.random_appearance:
            albedo = look.uniform(0.15, 0.9, 3)
        builder.add(part, -1, -1, albedo, tag)
    deg = config.degradations
    objects = _place_objects(config, rng)
    truth_boxes, rows = [], []
    extra_levels = int(round(2 * deg.uneven_density.strength)) if deg.uneven_density.active else 0
    for object_id, obj in enumerate(objects):
        kind = obj["kind"]
        class_id = CLASSES.index(kind)
        shape_rng = rng if config.object_seed is None else known_object_rng(config, obj["index"], 1)
        parts, shape, symmetry = _furniture_parts(kind, obj["size"], shape_rng, config.subdivisions)
        R = rotation_z(obj["yaw"])
        t = np.array([obj["center"][0], obj["center"][1], 0.0])
        albedo = np.clip(palette[class_id] * rng.uniform(0.8, 1.15), 0, 1)
        if config.random_appearance:
            albedo = look.uniform(0.1, 0.95, 3)
        local_all = []
        for vertices, faces, tag in parts:
            if extra_levels:
                # Uneven density: re-subdivide the part with extra levels drawn per part.
                import open3d as o3d

                extra = int(rng.integers(0, extra_levels + 1))
                if extra:
                    m = o3d.geometry.TriangleMesh(
                        o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(faces)
                    )
                    m = m.subdivide_midpoint(extra)
                    vertices, faces = np.asarray(m.vertices).copy(), np.asarray(m.triangles).copy()
            local_all.append(vertices)
            builder.add(placed((vertices, faces), R, t), object_id, class_id, albedo, tag)
        truth_boxes.append(tight_upright_box(np.vstack(local_all), R, t))
        rows.append(
            {"shape": shape, "symmetry": str(symmetry), "against_wall": obj["against_wall"]}
        )
    for part, albedo in clutter_boxes(config, objects, look):
        builder.add(part, -1, -1, albedo, "clutter")
    clean = builder.build()
    truth = truth_table(
        config.name, truth_boxes, list(range(len(objects))), [o["kind"] for o in objects],
        shape=[r["shape"] for r in rows], symmetry=[r["symmetry"] for r in rows],
        against_wall=[r["against_wall"] for r in rows],
        n_vertices_clean=[int((clean["vertex_instance"] == i).sum()) for i in range(len(objects))],
    )  # fmt: skip
    degraded = degrade(clean, builder.part_names, config, rng)
    return clean, degraded, truth


def degrade(
    clean: dict, part_names: list[str], config: IndoorRoomsConfig, rng: np.random.Generator
) -> dict:
    """ScanNet-like defects on the reconstruction (see the module docstring)."""
    deg = config.degradations
    mesh = dict(clean)
    is_object_face = mesh["face_instance"] >= 0
    normals = face_normals(mesh["vertices"], mesh["faces"])
    centroid = mesh["vertices"][mesh["faces"]].mean(axis=1)
    keep = np.ones(len(mesh["faces"]), dtype=bool)
    if deg.missing_bottoms.active:
        down = is_object_face & (normals[:, 2] < -0.9)
        keep &= ~(down & (rng.random(len(keep)) < deg.missing_bottoms.strength))
    if deg.wall_sides.active:
        L, W = config.room_size
        gap = np.stack(
            [
                L / 2 - centroid[:, 0],
                L / 2 + centroid[:, 0],
                W / 2 - centroid[:, 1],
                W / 2 + centroid[:, 1],
            ],
            1,
        )
        facing = np.stack(
            [normals[:, 0] > 0.9, normals[:, 0] < -0.9, normals[:, 1] > 0.9, normals[:, 1] < -0.9],
            1,
        )
        near_wall = np.any(facing & (gap < 0.2), axis=1) & is_object_face
        keep &= ~(near_wall & (rng.random(len(keep)) < deg.wall_sides.strength))
    if deg.thin_legs.active and "leg" in part_names:
        leg_id = part_names.index("leg")
        face_part = mesh["vertex_part"][mesh["faces"][:, 0]]
        is_leg = (face_part == leg_id) & is_object_face
        # Per object, the lowest `strength` fraction of its legs' height goes missing.
        for instance in np.unique(mesh["face_instance"][is_leg]):
            sel = is_leg & (mesh["face_instance"] == instance)
            top = mesh["vertices"][mesh["faces"][sel]][:, :, 2].max()
            keep &= ~(sel & (centroid[:, 2] < deg.thin_legs.strength * top))
    if not keep.all():
        mesh = keep_faces(mesh, keep)
    vertices = mesh["vertices"].copy()
    if deg.vertex_noise.active:
        vertices += rng.normal(0, deg.vertex_noise.strength, vertices.shape)
    if deg.floor_tilt.active:
        axis_angle = rng.uniform(0, 2 * math.pi)
        tilt = math.radians(deg.floor_tilt.strength)
        R = rotation_z(axis_angle) @ rotation_x(tilt) @ rotation_z(-axis_angle)
        vertices = vertices @ R.T
    mesh["vertices"] = vertices
    return mesh


def camera_path(config: IndoorRoomsConfig, rng: np.random.Generator) -> list[np.ndarray]:
    """A hand-held loop at eye height, looking around the room."""
    L, W = config.room_size
    poses = []
    n = config.n_frames
    phase = rng.uniform(0, 2 * math.pi)
    height = rng.uniform(1.4, 1.6)
    for i in range(n):
        s = phase + 2 * math.pi * i / n
        eye = np.array(
            [0.3 * L * math.cos(s), 0.3 * W * math.sin(s), height + 0.03 * math.sin(7 * s)]
        )
        # Look across the room with a sweep, slightly down at the furniture.
        look = s + math.pi + 0.6 * math.sin(3 * s) + rng.normal(0, 0.02)
        target = eye + np.array([math.cos(look), math.sin(look), -0.5 + 0.1 * math.sin(5 * s)])
        T = look_at(eye, target)
        roll = rotation_z(rng.normal(0, 0.02))  # about the optical axis, in the camera frame
        T[:3, :3] = T[:3, :3] @ roll
        poses.append(T)
    return poses


def frame_count(config) -> int:
    """The frames ``main`` renders with ``config``."""
    return config.n_frames


def main(config: IndoorRoomsConfig, out_dir: str | Path) -> Path:
    """Generate the scene folder at ``out_dir`` (replaced atomically) and return its path."""
    out_dir = Path(out_dir)
    rng = np.random.default_rng(config.seed)
    clean, degraded, truth = build_scene(config)
    renderer = Renderer.from_arrays(clean, noise_seed=config.seed)
    intrinsics = config.intrinsics
    path_rng = np.random.default_rng([config.seed, 1])
    noise_rng = np.random.default_rng([config.seed, 2])
    if config.views == "object":
        poses = object_views(config, truth, path_rng)
    else:
        poses = camera_path(config, path_rng)
    deg = config.degradations
    shading = ShadingConfig(background=(0.0, 0.0, 0.0))
    light_rng = np.random.default_rng([config.seed, 4])
    colour_rng = np.random.default_rng([config.seed, 5])
    per_frame = config.random_appearance and config.appearance_per_frame
    recolour = FrameColours(renderer, clean["face_albedo"]) if per_frame else None
    del rng
    with atomic_directory(out_dir, "scene") as tmp:
        frames = []
        for i in progress(
            range(len(poses)), len(poses), f"{config.name}: rendering", config.progress
        ):
            camera = Camera(intrinsics, Distortion(), poses[i])
            if recolour is not None:
                recolour(colour_rng)
            frame = renderer.render(camera, noise_rng, frame_lighting(shading, config, light_rng))
            rel = write_frame_images(tmp, i, frame.rgb, frame.depth, frame.instance_id)
            stored = poses[i]
            if deg.pose_noise.active:
                stored = perturb_pose(
                    stored,
                    noise_rng,
                    math.radians(deg.pose_noise.strength),
                    deg.pose_noise.strength / 100,
                )
            frames.append(
                Frame(
                    i,
                    Camera(intrinsics, Distortion(), stored),
                    i / 30.0,
                    rel["color"],
                    rel["depth"],
                    rel["instance"],
                )
            )
        mesh = scene_mesh(degraded)
        scene = Scene(
            config.name,
            mesh,
            tuple(frames),
            CLASSES,
            "+z",
            f"recipe:indoor_rooms seed={config.seed}",
            1000.0,
            truth,
        )
        write_scene_files(tmp, scene)
        import pandas as pd

        pd.DataFrame(
            {
                "frame_id": range(len(poses)),
                "T_world_from_cam": [p.reshape(16).tolist() for p in poses],
            }
        ).to_parquet(tmp / "truth" / "poses.parquet", index=False)
        _write_clean_mesh(tmp, clean)
    return out_dir


def _write_clean_mesh(folder: Path, clean: dict) -> None:
    """The undegraded mesh, for evaluation (truth/clean_mesh.ply + labels)."""
    from workbench.dataio.ply import write_ply_mesh

    write_ply_mesh(folder / "truth" / "clean_mesh.ply", Mesh(clean["vertices"], clean["faces"]))
    np.savez(
        folder / "truth" / "clean_mesh_labels.npz",
        instance_id=clean["vertex_instance"],
        class_id=clean["vertex_class"],
    )
