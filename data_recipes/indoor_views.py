"""indoor_rooms' single-object setting (the localisation thesis' section 5.1, SIXD-like
renders): random views of an object, random light per frame, unlabelled clutter on the
floor. The room itself is built by ``data_recipes.indoor_rooms``; these take its config."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from data_recipes.common import box, look_at, placed, rotation_z
from workbench.boxes import rotated_rectangle_intersection_area
from workbench.render import ShadingConfig


def clutter_boxes(config, objects: list[dict], rng: np.random.Generator):
    """``config.clutter`` unlabelled boxes (0.15-0.8 m, random colours) on the floor, clear
    of the furniture's footprints: [(part, albedo)]."""
    L, W = config.room_size
    out, footprints = [], [(o["center"], o["size"][:2] + 0.3, o["yaw"]) for o in objects]
    for _ in range(config.clutter):
        size = rng.uniform(0.15, 0.8, 3)
        for _attempt in range(100):
            yaw = rng.uniform(-math.pi, math.pi)
            center = (
                rng.uniform(-L / 2 + 0.6, L / 2 - 0.6),
                rng.uniform(-W / 2 + 0.6, W / 2 - 0.6),
            )
            if all(
                rotated_rectangle_intersection_area(
                    [center], [size[:2]], [yaw], [c], [s], [y]
                )[0] == 0
                for c, s, y in footprints
            ):  # fmt: skip
                footprints.append((center, size[:2], yaw))
                part = placed(box(tuple(size), 1), rotation_z(yaw), (*center, size[2] / 2))
                out.append((part, rng.uniform(0.1, 0.95, 3)))
                break
    return out


def object_views(config, truth, rng: np.random.Generator) -> list[np.ndarray]:
    """Random views of the objects (the thesis' SIXD-like renders): each frame looks at one
    object (in turn) from a random side, 15-45 degrees above it and 2.5-5.5 m away, aimed
    off its centre so that it lands anywhere in the image; the eye stays in the room
    (another side is drawn when it would not)."""
    L, W = config.room_size
    centres = truth[["cx", "cy", "cz"]].to_numpy(np.float64)
    poses = []
    for i in range(config.n_frames):
        centre = centres[i % len(centres)]
        for _attempt in range(50):  # a side whose viewpoint is inside the room
            azimuth, elevation = rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(15, 45))
            distance = rng.uniform(2.5, 5.5)
            direction = np.array([math.cos(elevation) * math.cos(azimuth),
                                  math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])  # fmt: skip
            eye = centre + distance * direction
            if abs(eye[0]) < L / 2 - 0.2 and abs(eye[1]) < W / 2 - 0.2:
                break
        eye[:2] = np.clip(eye[:2], [-L / 2 + 0.2, -W / 2 + 0.2], [L / 2 - 0.2, W / 2 - 0.2])
        T = look_at(eye, centre)
        aim = T[:3, :3] @ np.array([*rng.uniform(-0.22, 0.22, 2), 0.0]) * distance
        poses.append(look_at(eye, centre + aim))
    return poses


def frame_lighting(shading: ShadingConfig, config, rng: np.random.Generator):
    """The frame's shading: the default, or with ``random_lighting`` a light from a random
    direction in front of the camera and random ambient and diffuse strengths."""
    if not config.random_lighting:
        return shading
    direction = rng.normal(size=3)
    direction[2] = abs(direction[2]) + 0.3  # travelling away from the camera, into the scene
    return replace(shading, light_dir_cam=tuple(direction / np.linalg.norm(direction)),
                   ambient=float(rng.uniform(0.15, 0.45)), diffuse=float(rng.uniform(0.45, 0.85)))  # fmt: skip


class FrameColours:
    """New random colours for every part of one colour (an object, a wall, a clutter box)
    of a renderer's mesh, drawn anew at each call: the thesis' random textures in every
    view. The renderer's procedural texture is kept (it multiplies the colour)."""

    def __init__(self, renderer, face_albedo: np.ndarray):
        base = np.asarray(face_albedo, np.float32)
        self.renderer, self.baked = renderer, renderer.face_albedo[:-1].copy()
        colours, self.group = np.unique(base, axis=0, return_inverse=True)
        self.group = self.group.reshape(-1)
        self.base = np.maximum(colours, 1e-3)

    def __call__(self, rng: np.random.Generator) -> None:
        colours = rng.uniform(0.1, 0.95, self.base.shape).astype(np.float32)
        self.renderer.face_albedo[:-1] = self.baked * (colours / self.base)[self.group]
