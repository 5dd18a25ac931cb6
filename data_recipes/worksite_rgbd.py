"""worksite_rgbd: a mobile robot's RGB-D sequence in a corridor under construction.

Static worksite objects (safety cone, hard hat, bucket, recycle bin, safety gloves, gas
canister) stand along a corridor (floor, walls, ceiling); people walk through it. The robot
drives along the corridor (1 m/s, 30 Hz) with its RGB-D sensor at 1.0 m; its poses as stored in
frames/index.parquet come from odometry (true increments plus noise, integrated, so they
drift), the true poses are in truth/poses.parquet. Depth has the noise of a structured-
light sensor (sigma = 1.2 mm + 1.9 mm (z - 0.4 m)^2, after Nguyen et al. 2012), random
dropouts, holes at depth edges and nothing beyond 4 m. One object is added part-way
(``first_frame`` in the truth table) so that model updates can be tested; mesh.ply is the
corridor as it was before (the prior map), without people and without the added object.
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
    class_palette,
    cone,
    cylinder,
    placed,
    progress,
    rotation_z,
    scene_mesh,
    sphere,
    tight_upright_box,
    truth_table,
    write_frame_images,
)
from workbench.dataio.atomic import atomic_directory
from workbench.dataio.scene_folder import write_scene_files
from workbench.render import MovableMesh, Renderer, ShadingConfig
from workbench.structs import Camera, Distortion, Frame, Intrinsics, Scene
from workbench.transforms import pose_from_Rt

CLASSES = (
    "safety_cone",
    "hard_hat",
    "bucket",
    "recycle_bin",
    "safety_gloves",
    "gas_canister",
    "person",
)


@dataclass(frozen=True)
class WorksiteConfig:
    name: str = "worksite_rgbd"
    seed: int = 0
    corridor: tuple[float, float, float] = (14.0, 2.6, 2.8)  # length, width, height
    n_objects: int = 12
    n_people: int = 2
    n_frames: int = 300
    fps: float = 30.0
    speed: float = 1.0  # m/s: 300 frames cover 10 m of the 14 m corridor
    sensor_height: float = 1.0
    width: int = 640
    height: int = 480
    odometry_noise: tuple[float, float] = (0.02, 0.01)  # relative translation, yaw rad per metre
    depth_dropout: float = 0.01
    max_range: float = 4.0
    added_object_frame: float = 0.5  # fraction of the sequence
    progress: bool = True

    @property
    def intrinsics(self) -> Intrinsics:
        scale = self.width / 640.0
        return Intrinsics(
            525.0 * scale,
            525.0 * scale,
            (self.width - 1) / 2,
            (self.height - 1) / 2,
            self.width,
            self.height,
        )


PRESETS = {
    "tiny": WorksiteConfig(
        corridor=(6.0, 2.4, 2.6),
        n_objects=5,
        n_people=1,
        n_frames=8,
        width=320,
        height=240,
        speed=1.5,
    ),
    "default": WorksiteConfig(),
}


def _object_parts(kind: str, rng: np.random.Generator):
    if kind == "safety_cone":
        return [
            placed(box((0.38, 0.38, 0.03), 1), t=(0, 0, 0.015)),
            placed(cone(0.14, 0.7, 24, 4), t=(0, 0, 0.03)),
        ]
    if kind == "hard_hat":
        v, f = sphere(0.13, 16)
        v[:, 2] = np.maximum(v[:, 2], 0.0)
        return [
            (v * [1.0, 1.2, 0.9] + [0, 0, 0.01], f),
            placed(cylinder(0.17, 0.01, 24, 1), np.diag([1.0, 1.2, 1.0]), (0, 0, 0.01)),
        ]
    if kind == "bucket":
        r, h = rng.uniform(0.13, 0.16), rng.uniform(0.3, 0.38)
        return [placed(cylinder(r, h, 24, 3), t=(0, 0, h / 2))]
    if kind == "recycle_bin":
        s = np.array([rng.uniform(0.45, 0.6), rng.uniform(0.45, 0.6), rng.uniform(0.8, 1.0)])
        return [placed(box(s, 2), t=(0, 0, s[2] / 2))]
    if kind == "safety_gloves":
        return [
            placed(box((0.12, 0.25, 0.03), 1), rotation_z(0.3), (-0.06, 0, 0.015)),
            placed(box((0.12, 0.25, 0.03), 1), rotation_z(-0.2), (0.08, 0.02, 0.015)),
        ]
    if kind == "gas_canister":
        r, h = rng.uniform(0.1, 0.13), rng.uniform(0.5, 0.7)
        return [
            placed(cylinder(r, h, 24, 4), t=(0, 0, h / 2)),
            placed(cylinder(0.025, 0.08, 8, 1), t=(0, 0, h + 0.04)),
        ]
    raise ValueError(kind)


def _person(rng: np.random.Generator):
    height = rng.uniform(1.6, 1.9)
    body_h = height - 0.2
    body = placed(cylinder(0.2, body_h, 16, 4), np.diag([1.0, 0.65, 1.0]), (0, 0, body_h / 2))
    head = placed(sphere(0.11, 12), t=(0, 0, height - 0.11))
    v = np.vstack([body[0], head[0]])
    f = np.vstack([body[1], head[1] + len(body[0])])
    return v, f


def build_scene(config: WorksiteConfig):
    rng = np.random.default_rng(config.seed)
    L, W, H = config.corridor
    builder = MeshBuilder()
    t = 0.1
    for part in (
        placed(box((L, W, t), 4), t=(L / 2, 0, -t / 2)),
        placed(box((L, W, t), 3), t=(L / 2, 0, H + t / 2)),
        placed(box((L, t, H), 4), t=(L / 2, -W / 2 - t / 2, H / 2)),
        placed(box((L, t, H), 4), t=(L / 2, W / 2 + t / 2, H / 2)),
    ):
        builder.add(part, -1, -1, (0.7, 0.7, 0.68), "structure")
    palette = class_palette(len(CLASSES), seed=11)
    boxes, kinds, first_frames, added = [], [], [], None
    n_static = config.n_objects
    positions = np.sort(rng.uniform(1.5, L - 0.5, n_static + 1))
    added_index = int(rng.integers(n_static // 2, n_static + 1))
    for object_id, x in enumerate(positions):
        kind = CLASSES[object_id % 6] if object_id < 6 else CLASSES[int(rng.integers(6))]
        side = 1 if object_id % 2 == 0 else -1
        y = side * rng.uniform(0.5, W / 2 - 0.35)
        R = rotation_z(rng.uniform(-math.pi, math.pi))
        tt = np.array([x, y, 0.0])
        parts = _object_parts(kind, rng)
        albedo = palette[CLASSES.index(kind)]
        boxes.append(tight_upright_box(np.vstack([p[0] for p in parts]), R, tt))
        kinds.append(kind)
        if object_id == added_index:
            v = np.vstack([p[0] for p in parts])
            f = np.vstack([p[1] + sum(len(q[0]) for q in parts[:k]) for k, p in enumerate(parts)])
            added = MovableMesh(
                v @ R.T + tt, f, object_id, CLASSES.index(kind), tuple(float(a) for a in albedo)
            )
            first_frames.append(int(config.added_object_frame * config.n_frames))
        else:
            for p in parts:
                builder.add(placed(p, R, tt), object_id, CLASSES.index(kind), albedo, "object")
            first_frames.append(0)
    mesh = builder.build()
    people = []
    for k in range(config.n_people):
        v, f = _person(rng)
        pid = len(positions) + k
        people.append(
            {
                "mesh": MovableMesh(v, f, pid, CLASSES.index("person"), (0.3, 0.35, 0.7)),
                "start": np.array([rng.uniform(2.0, L - 1.0), rng.uniform(-0.4, 0.4)]),
                "velocity": np.array([rng.choice([-1, 1]) * rng.uniform(0.8, 1.3), 0.0]),
                "local": v,
            }
        )
    truth = truth_table(
        config.name, boxes, list(range(len(boxes))), kinds, first_frame=first_frames
    )
    return mesh, truth, added, people


def robot_trajectory(config: WorksiteConfig, rng: np.random.Generator):
    """True and odometry T_world_from_cam per frame (the camera looks along +x)."""
    n, dt = config.n_frames, 1.0 / config.fps
    cam_from_base = np.array(
        [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float
    )  # OpenCV axes, x forward
    true, odom = [], []
    x, y, yaw = 0.3, 0.0, 0.0
    ox, oy, oyaw = x, y, yaw
    sigma_t, sigma_yaw = config.odometry_noise
    for i in range(n):
        heading = 0.05 * math.sin(2 * math.pi * i / max(n, 1))
        if i:
            step = config.speed * dt
            dyaw = heading - yaw
            x, y, yaw = x + step * math.cos(yaw), y + step * math.sin(yaw), heading
            # Odometry integrates noisy increments, so its error grows with distance.
            noisy_step = step * (1 + rng.normal(0, sigma_t))
            noisy_dyaw = dyaw + rng.normal(0, sigma_yaw * step)
            ox, oy = ox + noisy_step * math.cos(oyaw), oy + noisy_step * math.sin(oyaw)
            oyaw = oyaw + noisy_dyaw
        for pose_list, (px, py, pyaw) in ((true, (x, y, yaw)), (odom, (ox, oy, oyaw))):
            R = rotation_z(pyaw) @ cam_from_base
            pose_list.append(pose_from_Rt(R, [px, py, config.sensor_height]))
    return true, odom


def sensor_depth(depth: np.ndarray, config: WorksiteConfig, rng: np.random.Generator) -> np.ndarray:
    """Structured-light noise, dropouts, edge holes and range limit (0 = no measurement)."""
    z = depth.astype(np.float64)
    valid = z > 0
    sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
    noisy = z + rng.standard_normal(z.shape) * sigma
    gy, gx = np.gradient(z)
    edges = np.hypot(gx, gy) > 0.05 * np.maximum(z, 0.1)
    holes = (
        edges | (rng.random(z.shape) < config.depth_dropout) | (z > config.max_range) | (z < 0.4)
    )
    return np.where(valid & ~holes, noisy, 0.0).astype(np.float32)


def frame_count(config) -> int:
    """The frames ``main`` renders with ``config``."""
    return config.n_frames


def main(config: WorksiteConfig, out_dir: str | Path) -> Path:
    out_dir = Path(out_dir)
    mesh, truth, added, people = build_scene(config)
    renderer = Renderer.from_arrays(mesh, noise_seed=config.seed)
    rng = np.random.default_rng([config.seed, 5])
    true_poses, odom_poses = robot_trajectory(config, rng)
    intrinsics = config.intrinsics
    first_added = int(truth["first_frame"].max())
    track_rows = []
    with atomic_directory(out_dir, "scene") as tmp:
        frames = []
        for i in progress(
            range(config.n_frames), config.n_frames, f"{config.name}: rendering", config.progress
        ):
            stamp = i / config.fps
            movable = []
            for person in people:
                xy = person["start"] + person["velocity"] * stamp
                L = config.corridor[0]
                xy[0] = 0.5 + (xy[0] - 0.5) % (L - 1.0)  # walk back in at the other end
                yaw = 0.0 if person["velocity"][0] > 0 else math.pi
                T = pose_from_Rt(rotation_z(yaw), [xy[0], xy[1], 0.0])
                movable.append((person["mesh"], T))
                b = tight_upright_box(person["local"], rotation_z(yaw), T[:3, 3])
                track_rows.append({"frame_id": i, "object_id": person["mesh"].instance_id, "class": "person",
                                   "cx": b.center[0], "cy": b.center[1], "cz": b.center[2], "sx": b.size[0], "sy": b.size[1], "sz": b.size[2], "yaw": yaw})  # fmt: skip
            if added is not None and i >= first_added:
                movable.append((added, np.eye(4)))
            camera = Camera(intrinsics, Distortion(), true_poses[i])
            frame = renderer.render(camera, rng, ShadingConfig(), movable=movable)
            rel = write_frame_images(
                tmp, i, frame.rgb, sensor_depth(frame.depth, config, rng), frame.instance_id
            )
            frames.append(
                Frame(
                    i,
                    Camera(intrinsics, Distortion(), odom_poses[i]),
                    stamp,
                    rel["color"],
                    rel["depth"],
                    rel["instance"],
                )
            )
        scene = Scene(
            config.name,
            scene_mesh(mesh),
            tuple(frames),
            CLASSES,
            "+z",
            f"recipe:worksite_rgbd seed={config.seed}",
            1000.0,
            truth,
        )
        write_scene_files(tmp, scene)
        pd.DataFrame(
            {
                "frame_id": range(config.n_frames),
                "T_world_from_cam": [p.reshape(16).tolist() for p in true_poses],
            }
        ).to_parquet(tmp / "truth" / "poses.parquet", index=False)
        pd.DataFrame(track_rows).to_parquet(tmp / "truth" / "tracks.parquet", index=False)
    return out_dir
