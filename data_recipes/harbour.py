"""harbour: an own vessel's camera and rotating lidar among ships, small craft and buoys.

The sea is the plane z = 0 (a far shore closes the horizon). Ships of three hull types
(container ship, ferry, tug) and small craft move on smooth tracks (constant speed and turn
rate: straight lines and circular arcs); buoys are moored (static, part of the mesh). Every
object's box starts at the waterline, so its bottom centre lies on the sea, which is the
KITTI convention the monocular lifting uses. The own vessel steams along +x with a gentle
yaw; its camera (level, at ``camera_height``) and its lidar (at ``lidar_height``) share one
10 Hz timeline, so frame k's image and scan have the same timestamp.

The lidar is a rotating scanner: ``lidar_channels`` beams between the elevation limits,
``lidar_azimuth_steps`` firings per turn, ray-cast against the scene; range noise
(Gaussian, ``lidar_range_std``), random dropouts, a maximum range, and the sea returns
almost nothing (``lidar_sea_return``: water reflects the beam away). Scans are stored in
the lidar frame (x forward, y left, z up) as lidar/NNNNNN.npz with lidar/index.parquet
(frame_id, timestamp, path, T_world_from_lidar); the per-point instance ids are truth, kept
in the same file under ``truth_instance``.

Truth: truth/objects.parquet holds the moored buoys; truth/tracks.parquet the moving
objects' boxes per frame (object_id, class, centre, size along (length, beam, height), yaw).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from data_recipes.common import (
    MeshBuilder,
    box,
    cone,
    cylinder,
    placed,
    progress,
    rotation_z,
    scene_mesh,
    tight_upright_box,
    truth_table,
    write_frame_images,
)
from workbench.dataio.atomic import atomic_directory
from workbench.dataio.lidar import write_scan, write_scan_index
from workbench.dataio.scene_folder import write_scene_files
from workbench.render import MovableMesh, Renderer, ShadingConfig
from workbench.structs import Camera, Distortion, Frame, Intrinsics, Scene
from workbench.transforms import pose_from_Rt

CLASSES = ("container_ship", "ferry", "tug", "small_craft", "buoy")
SHIP_CLASSES = CLASSES[:4]
CLASS_COLOURS = ((0.62, 0.26, 0.22), (0.9, 0.9, 0.86), (0.92, 0.6, 0.12), (0.3, 0.5, 0.85), (0.85, 0.2, 0.3))  # fmt: skip
DISTANCES = {"container_ship": (0.5, 1.0), "ferry": (0.25, 0.9), "tug": (0.0, 0.6), "small_craft": (0.0, 0.4)}  # fmt: skip
# lidar frame (x forward, y left, z up) -> OpenCV camera axes (x right, y down, z forward)
CAM_FROM_BODY = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class HarbourConfig:
    name: str = "harbour"
    seed: int = 0
    n_ships: int = 5  # container ships, ferries and tugs
    n_small_craft: int = 2
    n_buoys: int = 4
    n_frames: int = 120
    fps: float = 10.0
    own_speed: float = 3.0  # m/s along +x
    camera_height: float = 8.0
    lidar_height: float = 9.0
    width: int = 640
    height: int = 360
    focal: float = 560.0
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    region: tuple[float, float, float] = (40.0, 260.0, 90.0)  # x from, x to, |y| at x to (m)
    lidar_channels: int = 32
    lidar_elevation: tuple[float, float] = (-12.0, 6.0)  # degrees
    lidar_azimuth_steps: int = 1800
    lidar_max_range: float = 150.0
    lidar_range_std: float = 0.02
    lidar_dropout: float = 0.05
    lidar_sea_return: float = 0.002
    progress: bool = True

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics(self.focal, self.focal, (self.width - 1) / 2, (self.height - 1) / 2, self.width, self.height)  # fmt: skip


PRESETS = {
    "tiny": HarbourConfig(
        n_ships=2,
        n_small_craft=1,
        n_buoys=2,
        n_frames=6,
        width=320,
        height=180,
        focal=280.0,
        region=(40.0, 160.0, 60.0),
        lidar_channels=16,
        lidar_azimuth_steps=720,
    ),  # fmt: skip
    "default": HarbourConfig(),
    # MultiBin training data: many objects, a view per second (ships turn between frames).
    "train": HarbourConfig(n_ships=8, n_small_craft=4, n_buoys=4, n_frames=40, fps=1.0),
}


def _hull(length: float, beam: float, freeboard: float, bow: float = 0.25):
    """A hull from the waterline up: a prism whose deck outline is a rectangle with a
    pointed bow (the bow takes ``bow`` of the length), bow towards +x."""
    x_stern, x_shoulder, x_bow = -length / 2, length / 2 - bow * length, length / 2
    outline = np.array([[x_stern, -beam / 2], [x_shoulder, -beam / 2], [x_bow, 0.0],
                        [x_shoulder, beam / 2], [x_stern, beam / 2]])  # fmt: skip
    n = len(outline)
    vertices = np.vstack([np.c_[outline, np.zeros(n)], np.c_[outline, np.full(n, freeboard)]])
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces += [[i, j, n + j], [i, n + j, n + i]]
    for k in range(1, n - 1):
        faces += [[0, k + 1, k], [n, n + k, n + k + 1]]
    return vertices, np.array(faces)


def _merge(parts):
    vertices, faces, offset = [], [], 0
    for v, f in parts:
        vertices.append(v)
        faces.append(f + offset)
        offset += len(v)
    return np.vstack(vertices), np.vstack(faces)


def ship_parts(kind: str, rng: np.random.Generator):
    """Vertices and faces of one ship (local frame: x towards the bow, z up, waterline 0)."""
    if kind == "container_ship":
        L, B, F = rng.uniform(90, 130), rng.uniform(16, 22), rng.uniform(6, 8)
        stack = rng.uniform(5, 9)
        parts = [_hull(L, B, F, 0.15),
                 placed(box((0.6 * L, 0.9 * B, stack)), t=(0.05 * L, 0, F + stack / 2)),
                 placed(box((0.08 * L, B, 14.0)), t=(-0.4 * L, 0, F + 7.0))]  # fmt: skip
    elif kind == "ferry":
        L, B, F = rng.uniform(45, 70), rng.uniform(12, 17), rng.uniform(4, 5.5)
        parts = [_hull(L, B, F, 0.2),
                 placed(box((0.7 * L, 0.95 * B, 6.0)), t=(-0.05 * L, 0, F + 3.0)),
                 placed(box((0.2 * L, 0.6 * B, 3.0)), t=(0.05 * L, 0, F + 7.5))]  # fmt: skip
    elif kind == "tug":
        L, B, F = rng.uniform(24, 32), rng.uniform(9, 12), rng.uniform(2.5, 3.5)
        parts = [_hull(L, B, F, 0.3),
                 placed(box((0.3 * L, 0.6 * B, 4.5)), t=(0.05 * L, 0, F + 2.25)),
                 placed(cylinder(0.8, 3.0, 12, 1), t=(-0.15 * L, 0, F + 1.5))]  # fmt: skip
    elif kind == "small_craft":
        L, B, F = rng.uniform(6, 10), rng.uniform(2.4, 3.4), rng.uniform(0.8, 1.2)
        parts = [_hull(L, B, F, 0.35),
                 placed(box((0.3 * L, 0.7 * B, 1.4)), t=(-0.05 * L, 0, F + 0.7))]  # fmt: skip
    else:
        raise ValueError(kind)
    return _merge(parts)


def buoy_parts(rng: np.random.Generator):
    r, h = rng.uniform(0.6, 0.9), rng.uniform(1.2, 1.8)
    return _merge([placed(cylinder(r, h, 16, 1), t=(0, 0, h / 2)), placed(cone(0.5 * r, 1.2, 12, 1), t=(0, 0, h))])  # fmt: skip


@dataclass(frozen=True)
class Track:
    """Constant speed (m/s) and turn rate (rad/s) from (x0, y0, heading0) at t = 0."""

    x0: float
    y0: float
    heading0: float
    speed: float
    turn_rate: float

    def pose(self, t: float) -> tuple[float, float, float]:
        h = self.heading0 + self.turn_rate * t
        if abs(self.turn_rate) < 1e-9:
            return self.x0 + self.speed * t * math.cos(h), self.y0 + self.speed * t * math.sin(h), h  # fmt: skip
        r = self.speed / self.turn_rate
        x = self.x0 + r * (math.sin(h) - math.sin(self.heading0))
        y = self.y0 - r * (math.cos(h) - math.cos(self.heading0))
        return x, y, h


def _own_pose(config: HarbourConfig, t: float) -> tuple[float, float, float]:
    duration = config.n_frames / config.fps
    yaw = math.radians(3.0) * math.sin(2 * math.pi * t / max(duration, 1e-9))
    return config.own_speed * t, 0.0, yaw


def _objects(config: HarbourConfig, rng: np.random.Generator):
    """Kinds, meshes and tracks of the moving objects (no two come within 10 m of touching
    over the sequence; an object with no such track is left out), and the buoys' positions."""
    duration = config.n_frames / config.fps
    x_from, x_to, y_max = config.region
    mid_x = _own_pose(config, duration / 2)[0]
    kinds = [("tug", "ferry", "container_ship")[k % 3] for k in range(config.n_ships)] + ["small_craft"] * config.n_small_craft  # fmt: skip
    times = np.linspace(0, duration, 9)
    placed_objects = []
    for kind in kinds:
        vertices, faces = ship_parts(kind, rng)
        radius = float(np.linalg.norm(vertices[:, :2], axis=1).max())
        for _ in range(200):
            near, far = DISTANCES[kind]  # big ships keep farther off
            x = x_from + (x_to - x_from) * rng.uniform(near, far)
            track = Track(
                mid_x + x, rng.uniform(-y_max, y_max) * x / x_to,
                rng.uniform(-math.pi, math.pi), rng.uniform(1.0, 5.0), rng.uniform(-0.02, 0.02),
            )  # fmt: skip
            path = np.array([track.pose(t)[:2] for t in times])
            clear = all(
                np.min(np.linalg.norm(path - other_path, axis=1)) > radius + other_radius + 10
                for _, _, _, other_path, other_radius in placed_objects
            )
            if clear:
                placed_objects.append((kind, (vertices, faces), track, path, radius))
                break  # (an object with no clear track after 200 draws is left out)
    buoys = []
    for _ in range(config.n_buoys):
        buoys.append((rng.uniform(x_from * 0.6, x_to * 0.6), rng.uniform(-0.6, 0.6) * y_max))
    return placed_objects, buoys


def build_scene(config: HarbourConfig):
    """The static mesh (sea, far shore, buoys), the buoys' truth, and the moving objects."""
    rng = np.random.default_rng(config.seed)
    palette = np.array(CLASS_COLOURS)
    builder = MeshBuilder()
    extent, n = 4000.0, 40
    cell = extent / n
    for i in range(n):
        for j in range(n):
            shade = rng.uniform(0.9, 1.1)
            tile = placed(box((cell, cell, 0.01)), t=(-extent / 4 + (i + 0.5) * cell, -extent / 2 + (j + 0.5) * cell, -0.005))  # fmt: skip
            builder.add(tile, -1, -1, np.array([0.16, 0.3, 0.42]) * shade, "sea")
    shore = placed(box((40.0, extent, 30.0)), t=(extent * 0.7, 0, 15.0))
    builder.add(shore, -1, -1, (0.35, 0.4, 0.3), "shore")
    moving, buoys = _objects(config, rng)
    boxes, ids, classes = [], [], []
    for k, (x, y) in enumerate(buoys):
        vertices, faces = buoy_parts(rng)
        object_id = len(moving) + k
        builder.add((vertices + [x, y, 0.0], faces), object_id, CLASSES.index("buoy"), palette[4], "object")  # fmt: skip
        boxes.append(tight_upright_box(vertices, np.eye(3), [x, y, 0.0]))
        ids.append(object_id)
        classes.append("buoy")
    truth = truth_table(config.name, boxes, ids, classes)
    objects = []
    for object_id, (kind, (vertices, faces), track, _, _) in enumerate(moving):
        albedo = tuple(float(a) * rng.uniform(0.85, 1.15) for a in palette[CLASSES.index(kind)])
        objects.append((MovableMesh(vertices, faces, object_id, CLASSES.index(kind), albedo), track, kind))  # fmt: skip
    return builder.build(), truth, objects


def lidar_directions(config: HarbourConfig) -> np.ndarray:
    """(channels x azimuth steps, 3) unit beam directions in the lidar frame."""
    elevation = np.radians(np.linspace(*config.lidar_elevation, config.lidar_channels))
    azimuth = np.linspace(-math.pi, math.pi, config.lidar_azimuth_steps, endpoint=False)
    e, a = np.meshgrid(elevation, azimuth, indexing="ij")
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)  # fmt: skip


def lidar_scan(renderer, movable, T_world_from_lidar, directions, config, rng):
    """One scan: (k, 3) float32 points in the lidar frame and (k,) truth instance ids."""
    R, t = T_world_from_lidar[:3, :3], T_world_from_lidar[:3, 3]
    rays = np.hstack([np.broadcast_to(t, directions.shape), directions @ R.T]).astype(np.float32)
    ranges, instance = renderer.cast_scene(rays, movable)
    ranges = ranges.astype(np.float64) + rng.normal(0, config.lidar_range_std, len(ranges))
    keep = np.isfinite(ranges) & (ranges < config.lidar_max_range) & (ranges > 1.0)
    ranges = np.where(keep, ranges, 0.0)
    keep &= rng.random(len(ranges)) >= config.lidar_dropout
    hit_z = t[2] + ranges * (directions @ R.T)[:, 2]
    sea = (instance < 0) & (np.abs(hit_z) < 0.05 + 3 * config.lidar_range_std)
    keep &= ~sea | (rng.random(len(ranges)) < config.lidar_sea_return)
    points = directions[keep] * ranges[keep, None]
    return points.astype(np.float32), instance[keep].astype(np.int32)


def frame_count(config) -> int:
    """The frames ``main`` renders with ``config``."""
    return config.n_frames


def main(config: HarbourConfig, out_dir: str | Path) -> Path:
    out_dir = Path(out_dir)
    mesh, truth, objects = build_scene(config)
    renderer = Renderer.from_arrays(mesh, noise_seed=config.seed)
    rng = np.random.default_rng([config.seed, 7])
    intrinsics = config.intrinsics
    distortion = Distortion(*config.distortion)
    directions = lidar_directions(config)
    shading = ShadingConfig(background=(0.72, 0.82, 0.92), texture_strength=0.05)
    track_rows, scans = [], []
    with atomic_directory(out_dir, "scene") as tmp:
        frames = []
        for i in progress(range(config.n_frames), config.n_frames, f"{config.name}: rendering", config.progress):  # fmt: skip
            stamp = i / config.fps
            ox, oy, oyaw = _own_pose(config, stamp)
            body = rotation_z(oyaw)
            T_cam = pose_from_Rt(body @ CAM_FROM_BODY.T, [ox, oy, config.camera_height])
            T_lidar = pose_from_Rt(body, [ox, oy, config.lidar_height])
            movable = []
            for obj, track, kind in objects:
                x, y, heading = track.pose(stamp)
                T = pose_from_Rt(rotation_z(heading), [x, y, 0.0])
                movable.append((obj, T))
                b = tight_upright_box(obj.vertices, rotation_z(heading), T[:3, 3])
                track_rows.append({"frame_id": i, "object_id": obj.instance_id, "class": kind,
                                   "cx": b.center[0], "cy": b.center[1], "cz": b.center[2], "sx": b.size[0], "sy": b.size[1], "sz": b.size[2], "yaw": heading})  # fmt: skip
            camera = Camera(intrinsics, distortion, T_cam)
            frame = renderer.render(camera, rng, shading, movable=movable)
            depth = np.where(frame.depth < 600.0, frame.depth, 0.0)
            rel = write_frame_images(tmp, i, frame.rgb, depth, frame.instance_id, depth_scale=100.0)
            frames.append(Frame(i, camera, stamp, rel["color"], rel["depth"], rel["instance"]))
            points, instance = lidar_scan(renderer, movable, T_lidar, directions, config, rng)
            scans.append((i, stamp, write_scan(tmp, i, points, instance), T_lidar))
        scene = Scene(
            config.name, scene_mesh(mesh), tuple(frames), CLASSES, "+z",
            f"recipe:harbour seed={config.seed}", 100.0, truth,
        )  # fmt: skip
        write_scene_files(tmp, scene)
        write_scan_index(tmp, scans)
        pd.DataFrame(track_rows).to_parquet(tmp / "truth" / "tracks.parquet", index=False)
    return out_dir
