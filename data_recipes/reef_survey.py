"""reef_survey: a stereo camera pair flown over a coral reef in a lawn-mower pattern.

The seabed is a smooth random height field; out of it grow coral colonies of the seven
classes of the coral paper (section 3.1): Acropora palmata (branching), Orbicella and
Siderastrea (boulders), Porites astreoides (lumpy boulder), Gorgonia ventalina (sea fan), sea
rods and Antillogorgia (sea plumes: rods with side branches). A downward-looking stereo pair
(baseline 0.12 m) flies survey lines at 2 frames/s with a GoPro-like barrel lens; images are
rendered through that distortion (each pixel's ray is undistorted), with colour attenuated
through water with distance.

The mesh is one welded surface, as a photogrammetric reef model is: each colony's foot
shares vertices with the seabed (bridge triangles from its lowest vertices to the nearest
seabed vertices), and colonies that touch share vertices with each other. Colonies are
crowded: a share of them (``crowding``) settles beside an earlier colony, often of the same
class (``same_class_neighbour``), so same-class neighbours touch, as they do on a reef.

mesh_labels.npz carries, besides the true per-vertex labels, per-face class labels as a
multi-view segmenter would give them (``face_class_id``), with the coherent errors of
``reef_labels.SegmentationErrors``: boundary bleeding into the seabed, whole colonies of the
wrong class, missed patches and a little per-face noise. The ``clean`` presets have
separated colonies and true labels, for tests that check exactness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from data_recipes.common import (
    MeshBuilder,
    class_palette,
    cylinder,
    placed,
    progress,
    rotation_x,
    rotation_y,
    rotation_z,
    scene_mesh,
    sphere,
    truth_table,
    write_frame_images,
)
from data_recipes.reef_labels import NO_ERRORS, SegmentationErrors, segmenter_labels
from workbench.dataio.atomic import atomic_directory
from workbench.dataio.scene_folder import write_scene_files
from workbench.render import Renderer, ShadingConfig, WaterModel
from workbench.structs import Camera, Distortion, Frame, Intrinsics, Scene
from workbench.transforms import pose_from_Rt

CLASSES = (
    "acropora_palmata", "orbicella", "siderastrea", "porites_astreoides",
    "gorgonia_ventalina", "sea_rods", "antillogorgia",
)  # fmt: skip
GOPRO_DISTORTION = Distortion(k1=-0.28, k2=0.09, p1=0.0005, p2=-0.0004, k3=-0.012)


@dataclass(frozen=True)
class ReefSurveyConfig:
    name: str = "reef_survey"
    seed: int = 0
    area: tuple[float, float] = (12.0, 8.0)  # metres, x by y
    n_corals: int = 40
    seabed_resolution: float = 0.08  # metres between height-field samples
    altitude: float = 2.2  # camera height above the mean seabed
    line_spacing: float = 1.6
    speed: float = 0.5  # m/s along survey lines
    fps: float = 2.0
    baseline: float = 0.12
    width: int = 640
    height: int = 480
    focal: float = 420.0  # pixels at 640 wide
    distortion: Distortion = GOPRO_DISTORTION
    # Share of colonies that settle beside an earlier one (0: spread out, at least
    # ``min_spacing`` apart), how often such a colony is of its neighbour's class, and the
    # gap between their footprint circles (metres; circles bound the colony, so the meshes'
    # own gap is wider; slightly negative lets boulders touch).
    crowding: float = 0.75
    same_class_neighbour: float = 0.6
    neighbour_gap: tuple[float, float] = (-0.05, 0.05)
    min_spacing: float = 1.2  # metres between colony centres when not crowded
    weld: bool = True  # colonies share vertices with the seabed and with colonies they touch
    segmentation: SegmentationErrors = SegmentationErrors()
    max_frames: int | None = None
    progress: bool = True

    @property
    def intrinsics(self) -> Intrinsics:
        scale = self.width / 640.0
        f = self.focal * scale
        return Intrinsics(
            f, f, (self.width - 1) / 2, (self.height - 1) / 2, self.width, self.height
        )


_TINY = dict(
    area=(4.0, 3.0), n_corals=9, seabed_resolution=0.12, width=320, height=240, max_frames=4
)
_CLEAN = dict(n_corals=28, crowding=0.0, segmentation=NO_ERRORS)
PRESETS = {
    "tiny": ReefSurveyConfig(**_TINY),
    "default": ReefSurveyConfig(),
    # Separated colonies (1.2 m apart) and true per-face labels: one class component is one
    # colony, so exact answers are checkable.
    "clean": ReefSurveyConfig(**_CLEAN),
    "tiny_clean": ReefSurveyConfig(**{**_TINY, **_CLEAN, "n_corals": 7}),
}


def _seabed(config: ReefSurveyConfig, rng: np.random.Generator):
    Lx, Ly = config.area
    margin = 2.0
    xs = np.arange(-Lx / 2 - margin, Lx / 2 + margin + 1e-9, config.seabed_resolution)
    ys = np.arange(-Ly / 2 - margin, Ly / 2 + margin + 1e-9, config.seabed_resolution)
    X, Y = np.meshgrid(xs, ys)
    Z = np.zeros_like(X)
    for _ in range(12):
        k = rng.uniform(0.3, 2.5)
        theta = rng.uniform(0, 2 * math.pi)
        Z += rng.normal(0, 0.12 / k) * np.sin(
            k * (X * math.cos(theta) + Y * math.sin(theta)) + rng.uniform(0, 2 * math.pi)
        )
    vertices = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    ny, nx = X.shape
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, 1:].ravel(),
        idx[1:, :-1].ravel(),
    )
    faces = np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])

    def height_at(x, y):
        i = np.clip(np.round((y - ys[0]) / config.seabed_resolution).astype(int), 0, ny - 1)
        j = np.clip(np.round((x - xs[0]) / config.seabed_resolution).astype(int), 0, nx - 1)
        return Z[i, j]

    return (vertices, faces), height_at


def _coral(kind: str, rng: np.random.Generator):
    """Parts of one colony in its local frame, base at z = 0."""
    parts = []
    if kind == "acropora_palmata":
        parts.append(placed(cylinder(0.06, 0.3, 12, 3), t=(0, 0, 0.15)))
        for _ in range(int(rng.integers(4, 7))):
            yaw, tilt = rng.uniform(0, 2 * math.pi), rng.uniform(0.6, 1.1)
            length = rng.uniform(0.35, 0.6)
            R = rotation_z(yaw) @ rotation_y(tilt)
            blade = placed(
                cylinder(0.08, length, 16, 4), R @ np.diag([1.0, 0.35, 1.0]), (0, 0, 0.28)
            )
            v, f = blade
            v = v + (R @ np.array([0, 0, length / 2]))
            parts.append((v, f))
    elif kind in ("orbicella", "siderastrea", "porites_astreoides"):
        radius = {
            "orbicella": rng.uniform(0.35, 0.6),
            "siderastrea": rng.uniform(0.15, 0.3),
            "porites_astreoides": rng.uniform(0.2, 0.35),
        }[kind]
        v, f = sphere(radius, 20)
        v = v * np.array([1.0, rng.uniform(0.8, 1.0), rng.uniform(0.55, 0.8)])
        if kind == "porites_astreoides":  # lumpy surface
            bumps = 1 + 0.12 * np.sin(9 * v[:, 0] / radius) * np.sin(9 * v[:, 1] / radius)
            v = v * bumps[:, None]
        v[:, 2] = np.maximum(v[:, 2], -0.05 * radius)  # flattened base
        v[:, 2] += 0.05 * radius
        parts.append((v, f))
    elif kind == "gorgonia_ventalina":
        width, height = rng.uniform(0.4, 0.8), rng.uniform(0.4, 0.8)
        fan = placed(
            cylinder(0.5, 0.02, 32, 1),
            rotation_x(math.pi / 2) @ np.diag([width, height, 1.0]),
            (0, 0, 0.1 + height / 2),
        )
        parts.append(fan)
        parts.append(placed(cylinder(0.02, 0.12, 8, 2), t=(0, 0, 0.06)))
    elif kind in ("sea_rods", "antillogorgia"):
        n = int(rng.integers(3, 7))
        tall = (0.5, 1.1) if kind == "antillogorgia" else (0.3, 0.7)
        for _ in range(n):
            h = rng.uniform(*tall)
            R = rotation_z(rng.uniform(0, 2 * math.pi)) @ rotation_y(rng.uniform(0, 0.25))
            base = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.0])
            v, f = cylinder(0.018, h, 8, 6)
            parts.append((v @ R.T + base + R @ [0, 0, h / 2], f))
            if kind == "antillogorgia":  # plume: side branches
                for k in range(4):
                    z = h * (0.35 + 0.15 * k)
                    side = rotation_z(rng.uniform(0, 2 * math.pi)) @ rotation_y(1.0)
                    vb, fb = cylinder(0.008, 0.15, 6, 2)
                    parts.append(
                        (vb @ (R @ side).T + base + R @ [0, 0, z] + R @ side @ [0, 0, 0.075], fb)
                    )
    else:
        raise ValueError(kind)
    return parts


def connect_parts(parts) -> tuple[np.ndarray, np.ndarray]:
    """One mesh from a colony's parts, each joined to the ones before it by bridge triangles
    (its vertices nearest to them and their two nearest vertices), so the colony is one
    connected surface, as a reconstruction of it would be."""
    from scipy.spatial import cKDTree

    vertices, faces = [parts[0][0]], [parts[0][1]]
    n = len(parts[0][0])
    for part_vertices, part_faces in parts[1:]:
        previous = np.vstack(vertices)
        tree = cKDTree(previous)
        distance, _ = tree.query(part_vertices)
        faces.append(part_faces + n)
        # Four bridges from the part's four nearest vertices: a mislabelled face or two
        # (the segmenter's errors) must not cut a branch off.
        for k in np.argsort(distance)[:4]:
            _, pair = tree.query(part_vertices[k], k=2)
            faces.append(np.array([[n + int(k), int(pair[0]), int(pair[1])]]))
        vertices.append(part_vertices)
        n += len(part_vertices)
    return np.vstack(vertices), np.vstack(faces)


@dataclass
class _Colony:
    kind: str
    vertices: np.ndarray  # (V, 3) in the colony's frame turned by its yaw, base at z = 0
    faces: np.ndarray
    radius: float  # of its footprint's bounding circle about the base centre
    xy: np.ndarray | None = None


def _grown_colony(kind: str, rng: np.random.Generator) -> _Colony:
    vertices, faces = connect_parts(_coral(kind, rng))
    vertices = vertices @ rotation_z(rng.uniform(-math.pi, math.pi)).T
    return _Colony(kind, vertices, faces, float(np.linalg.norm(vertices[:, :2], axis=1).max()))


def _settle(colony: _Colony, neighbour, placed, config: ReefSurveyConfig, rng) -> np.ndarray:
    """A position for the colony: beside ``neighbour`` (footprint circles ``neighbour_gap``
    apart) when given, else anywhere in the area; never overlapping a placed colony's
    circle by more than the gap allows, and ``min_spacing`` from every centre when the reef
    is not crowded. After 200 tries, the candidate with the most room."""
    Lx, Ly = config.area
    lo, hi = np.array([-Lx / 2 + 0.6, -Ly / 2 + 0.6]), np.array([Lx / 2 - 0.6, Ly / 2 - 0.6])
    best, best_room = None, -np.inf
    for attempt in range(200):
        if neighbour is not None and attempt < 150:
            angle = rng.uniform(0, 2 * math.pi)
            reach = neighbour.radius + colony.radius + rng.uniform(*config.neighbour_gap)
            xy = neighbour.xy + reach * np.array([math.cos(angle), math.sin(angle)])
            if not ((xy >= lo) & (xy <= hi)).all():
                continue
        else:
            xy = rng.uniform(lo, hi)
        room = min(
            (
                min(np.linalg.norm(xy - o.xy) - o.radius - colony.radius - config.neighbour_gap[0],
                    np.linalg.norm(xy - o.xy) - (config.min_spacing if config.crowding == 0 else 0))
                for o in placed
            ),
            default=np.inf,
        )  # fmt: skip
        if room >= 0:
            return xy
        if room > best_room:
            best, best_room = xy, room
    return best


def _bridges(vertices, sources, targets, target_tree):
    """(K, 3) triangles joining each of the vertices ``sources`` (indices into ``vertices``)
    to its two nearest ``targets`` (indices into ``vertices``, searched in ``target_tree``)."""
    _, pair = target_tree.query(vertices[sources], k=2)
    return np.column_stack([sources, targets[pair[:, 0]], targets[pair[:, 1]]])


def _weld(mesh: dict, colonies: list[tuple[int, int]], n_seabed: int, height_at, touch=0.03):
    """Bridge faces that make the reef one surface: each colony's foot (its vertices less
    than 3 cm above the seabed, else its 3 lowest) to the nearest seabed vertices, and each
    colony to every colony it touches (vertices within ``touch`` metres; at most 8 bridges a
    pair). Foot bridges are seabed (unlabelled, the seabed's colour), so a colony's own faces
    are exactly its surface; bridges between colonies take the labels and colour of the
    colony they start from, so touching colonies of one class are one labelled surface."""
    from scipy.spatial import cKDTree

    vertices = mesh["vertices"]
    seabed = np.arange(n_seabed)
    seabed_tree = cKDTree(vertices[:n_seabed])
    owner = np.full(len(vertices), -1, np.int64)
    for k, (start, stop) in enumerate(colonies):
        owner[start:stop] = k
    coral_tree = cKDTree(vertices[n_seabed:])
    feet, touching = [], []
    for k, (start, stop) in enumerate(colonies):
        v = vertices[start:stop]
        above = v[:, 2] - height_at(v[:, 0], v[:, 1])
        foot = np.flatnonzero(above < 0.03)
        foot = foot if len(foot) else np.argsort(above)[:3]
        feet.append(_bridges(vertices, start + foot, seabed, seabed_tree))
        near = coral_tree.query_ball_point(v, touch)
        for other in sorted({int(owner[n_seabed + j]) for row in near for j in row} - {k}):
            if other < k:  # one direction per pair: the later colony bridges to the earlier
                o_start, o_stop = colonies[other]
                tree = cKDTree(vertices[o_start:o_stop])
                distance, _ = tree.query(v)
                closest = np.argsort(distance)[:8]
                closest = closest[distance[closest] < touch]
                touching.append(
                    _bridges(vertices, start + closest, np.arange(o_start, o_stop), tree)
                )
    # (seabed, seabed, colony): a seabed vertex first, so that labels read from a face's
    # first vertex (a scene folder's per-vertex labels) also call the bridge seabed.
    feet = np.roll(np.vstack(feet), -1, axis=1) if feet else np.zeros((0, 3), np.int64)
    touching = np.vstack(touching) if touching else np.zeros((0, 3), np.int64)
    first = touching[:, 0]
    face_of_vertex = np.zeros(len(vertices), np.int64)  # a face that uses each vertex
    face_of_vertex[mesh["faces"].ravel()] = np.repeat(np.arange(len(mesh["faces"])), 3)
    out = dict(mesh)
    out["faces"] = np.vstack([mesh["faces"], feet, touching])
    for key, source in (("face_instance", "vertex_instance"), ("face_class", "vertex_class")):
        out[key] = np.concatenate(
            [mesh[key], np.full(len(feet), -1, mesh[key].dtype), mesh[source][first]]
        )
    out["face_albedo"] = np.vstack(
        [mesh["face_albedo"], mesh["face_albedo"][face_of_vertex[feet[:, 0]]],
         mesh["face_albedo"][face_of_vertex[first]]]
    )  # fmt: skip
    return out


def build_scene(config: ReefSurveyConfig):
    rng = np.random.default_rng(config.seed)
    builder = MeshBuilder()
    seabed, height_at = _seabed(config, rng)
    builder.add(seabed, -1, -1, (0.75, 0.7, 0.55), "seabed")
    palette = class_palette(len(CLASSES), seed=3)
    placed: list[_Colony] = []
    for object_id in range(config.n_corals):
        neighbour = None
        if placed and rng.random() < config.crowding:
            neighbour = placed[int(rng.integers(len(placed)))]
        if object_id < len(CLASSES):  # every class at least once
            kind = CLASSES[object_id]
        elif neighbour is not None and rng.random() < config.same_class_neighbour:
            kind = neighbour.kind
        else:
            kind = CLASSES[int(rng.integers(len(CLASSES)))]
        colony = _grown_colony(kind, rng)
        colony.xy = _settle(colony, neighbour, placed, config, rng)
        placed.append(colony)
    boxes, classes, ranges = [], [], []
    from workbench.labels.fitting import FitConfig, fit_upright

    for object_id, colony in enumerate(placed):
        x, y = colony.xy
        t = np.array([x, y, float(height_at(x, y)) - 0.02])
        albedo = np.clip(palette[CLASSES.index(colony.kind)] * rng.uniform(0.85, 1.1), 0, 1)
        start = builder.n
        builder.add((colony.vertices + t, colony.faces), object_id, CLASSES.index(colony.kind), albedo, "coral")  # fmt: skip
        ranges.append((start, builder.n))
        # Colonies have no natural front: the true box is the tightest upright box (minimum
        # footprint area, by rotating calipers) around the colony's vertices.
        boxes.append(fit_upright(colony.vertices + t, FitConfig(method="min_area")).box)
        classes.append(colony.kind)
    mesh = builder.build()
    if config.weld:
        mesh = _weld(mesh, ranges, len(seabed[0]), height_at)
    truth = truth_table(config.name, boxes, list(range(len(boxes))), classes)
    face_class = segmenter_labels(
        mesh["vertices"], mesh["faces"], mesh["face_instance"], mesh["face_class"],
        len(CLASSES), config.segmentation, np.random.default_rng([config.seed, 3]),
    )  # fmt: skip
    return mesh, truth, face_class


def survey_poses(config: ReefSurveyConfig) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """(timestamp, T_world_from_left, T_world_from_right) along lawn-mower lines."""
    Lx, Ly = config.area
    n_lines = max(1, int(Ly // config.line_spacing) + 1)
    ys = np.linspace(-Ly / 2 + 0.5, Ly / 2 - 0.5, n_lines)
    step = config.speed / config.fps
    out, t = [], 0.0
    # Camera looks straight down: z_cam = -z_world; x_cam along the flight direction's right.
    for k, y in enumerate(ys):
        direction = 1 if k % 2 == 0 else -1
        xs = np.arange(-Lx / 2 + 0.5, Lx / 2 - 0.5 + 1e-9, step)[::direction]
        R = np.column_stack([[0, -direction, 0], [-direction, 0, 0], [0, 0, -1]]).astype(float)
        for x in xs:
            left = pose_from_Rt(R, [x, y, config.altitude])
            right = pose_from_Rt(R, np.array([x, y, config.altitude]) + R[:, 0] * config.baseline)
            out.append((t, left, right))
            t += 1.0 / config.fps
    if config.max_frames is not None:
        out = out[: config.max_frames]
    return out


def frame_count(config) -> int:
    """The frames ``main`` renders with ``config``."""
    return len(survey_poses(config))


def main(config: ReefSurveyConfig, out_dir: str | Path) -> Path:
    out_dir = Path(out_dir)
    mesh, truth, face_class = build_scene(config)
    renderer = Renderer.from_arrays(mesh, texture_scale=0.05, noise_seed=config.seed)
    noise_rng = np.random.default_rng([config.seed, 2])
    shading = ShadingConfig(light_dir_cam=(0.2, 0.3, 1.0), water=WaterModel(), noise_std=3.0)
    poses = survey_poses(config)
    intrinsics = config.intrinsics
    with atomic_directory(out_dir, "scene") as tmp:
        frames = []
        for i in progress(
            range(len(poses)), len(poses), f"{config.name}: rendering", config.progress
        ):
            stamp, left, right = poses[i]
            for side, T in (("left", left), ("right", right)):
                frame_id = 2 * i + (side == "right")
                camera = Camera(intrinsics, config.distortion, T)
                frame = renderer.render(camera, noise_rng, shading)
                rel = write_frame_images(tmp, frame_id, frame.rgb, frame.depth, frame.instance_id)
                frames.append(
                    Frame(frame_id, camera, stamp, rel["color"], rel["depth"], rel["instance"])
                )
        scene = Scene(
            config.name,
            scene_mesh(mesh),
            tuple(frames),
            CLASSES,
            "+z",
            f"recipe:reef_survey seed={config.seed}",
            1000.0,
            truth,
        )
        write_scene_files(
            tmp,
            scene,
            extra_labels={
                "face_class_id": face_class.astype(np.int32),
                "face_class_id_true": mesh["face_class"].astype(np.int32),
            },
        )
        pd.DataFrame(
            {
                "frame_id": [f.frame_id for f in frames],
                "camera": ["left" if f.frame_id % 2 == 0 else "right" for f in frames],
            }
        ).to_parquet(tmp / "frames" / "stereo.parquet", index=False)
    return out_dir
