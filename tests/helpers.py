"""Random cameras and poses for tests."""

import numpy as np
from scipy.spatial.transform import Rotation

from workbench.structs import Camera, Distortion, Intrinsics
from workbench.transforms import pose_from_Rt


def random_rotation(rng) -> np.ndarray:
    return Rotation.random(random_state=rng).as_matrix()


def random_pose(rng, scale=5.0) -> np.ndarray:
    return pose_from_Rt(random_rotation(rng), rng.uniform(-scale, scale, 3))


def random_camera(rng, distortion: Distortion | None = None) -> Camera:
    width = int(rng.integers(320, 1921))
    height = int(rng.integers(240, 1081))
    fx = float(rng.uniform(0.9, 1.6) * max(width, height))
    fy = fx * float(rng.uniform(0.95, 1.05))
    cx = width / 2 + float(rng.uniform(-20, 20))
    cy = height / 2 + float(rng.uniform(-20, 20))
    if distortion is None:
        distortion = Distortion(
            k1=float(rng.uniform(-0.3, 0.3)),
            k2=float(rng.uniform(-0.1, 0.1)),
            p1=float(rng.uniform(-0.003, 0.003)),
            p2=float(rng.uniform(-0.003, 0.003)),
            k3=float(rng.uniform(-0.02, 0.02)),
        )
    return Camera(Intrinsics(fx, fy, cx, cy, width, height), distortion, random_pose(rng))


def image_grid_with_corners(camera: Camera, n: int, rng) -> np.ndarray:
    """Random pixels over the image plus its four corners and edge midpoints."""
    K = camera.intrinsics
    w, h = K.width - 1, K.height - 1
    fixed = np.array(
        [[0, 0], [w, 0], [0, h], [w, h], [w / 2, 0], [0, h / 2], [w, h / 2], [w / 2, h]],
        dtype=float,
    )
    random = rng.uniform([0, 0], [w, h], size=(n, 2))
    return np.vstack([fixed, random])
