"""reef_survey: a stereo camera pair flown over a coral reef in a lawn-mower pattern.

The seabed is a smooth random height field; on it stand coral colonies of the seven classes
of the coral paper (section 3.1): Acropora palmata (branching), Orbicella and Siderastrea
(boulders), Porites astreoides (lumpy boulder), Gorgonia ventalina (sea fan), sea rods and
Antillogorgia (sea plumes: rods with side branches). A downward-looking stereo pair
(baseline 0.12 m) flies survey lines at 2 frames/s with a GoPro-like barrel lens; images are
rendered through that distortion (each pixel's ray is undistorted), with colour attenuated
through water with distance.

mesh_labels.npz carries, besides the true per-vertex labels, per-face class labels as a
multi-view segmenter would give them (``face_class_id``), with a configurable error rate:
that fraction of coral faces gets another class or the seabed's -1.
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
    n_corals: int = 28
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
    label_error_rate: float = 0.1
    max_frames: int | None = None
    progress: bool = True

    @property
    def intrinsics(self) -> Intrinsics:
        scale = self.width / 640.0
        f = self.focal * scale
        return Intrinsics(
            f, f, (self.width - 1) / 2, (self.height - 1) / 2, self.width, self.height
        )


PRESETS = {
    "tiny": ReefSurveyConfig(
        area=(4.0, 3.0), n_corals=7, seabed_resolution=0.12, width=320, height=240, max_frames=4
    ),
    "default": ReefSurveyConfig(),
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


def build_scene(config: ReefSurveyConfig):
    rng = np.random.default_rng(config.seed)
    builder = MeshBuilder()
    seabed, height_at = _seabed(config, rng)
    builder.add(seabed, -1, -1, (0.75, 0.7, 0.55), "seabed")
    palette = class_palette(len(CLASSES), seed=3)
    Lx, Ly = config.area
    boxes, classes, centers = [], [], []
    for object_id in range(config.n_corals):
        kind = (
            CLASSES[object_id % len(CLASSES)]
            if object_id < len(CLASSES)
            else CLASSES[int(rng.integers(len(CLASSES)))]
        )
        for _ in range(100):
            xy = rng.uniform([-Lx / 2 + 0.6, -Ly / 2 + 0.6], [Lx / 2 - 0.6, Ly / 2 - 0.6])
            if all(np.linalg.norm(xy - c) > 1.2 for c in centers):
                break
        centers.append(xy)
        yaw = rng.uniform(-math.pi, math.pi)
        R = rotation_z(yaw)
        t = np.array([xy[0], xy[1], float(height_at(xy[0], xy[1])) - 0.02])
        parts = _coral(kind, rng)
        albedo = np.clip(palette[CLASSES.index(kind)] * rng.uniform(0.85, 1.1), 0, 1)
        builder.add(
            placed(connect_parts(parts), R, t), object_id, CLASSES.index(kind), albedo, "coral"
        )
        # Colonies have no natural front: the true box is the tightest upright box (minimum
        # footprint area, by rotating calipers) around the colony's vertices.
        from workbench.labels.fitting import FitConfig, fit_upright

        world = np.vstack([p[0] for p in parts]) @ R.T + t
        boxes.append(fit_upright(world, FitConfig(method="min_area")).box)
        classes.append(kind)
    mesh = builder.build()
    truth = truth_table(config.name, boxes, list(range(len(boxes))), classes)
    # Segmenter-like per-face labels with errors.
    face_class = mesh["face_class"].copy()
    coral = np.flatnonzero(face_class >= 0)
    wrong = coral[rng.random(len(coral)) < config.label_error_rate]
    face_class[wrong] = rng.integers(-1, len(CLASSES), len(wrong))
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
