"""Rigid transforms, rotations and quaternions, numpy float64: the layer below structs and
camera (both import it; it imports nothing of the workbench).

Poses are named for what they map: ``T_b_from_a`` takes points of frame a into frame b;
(4, 4) homogeneous matrices, rotation (3, 3) with det +1. Quaternions are (x, y, z, w), as
scipy and TUM store them. Written by hand (a few lines each) because the checks and names
are the workbench's conventions; scipy.spatial.transform is the test oracle.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "as_points",
    "invert_pose",
    "compose_poses",
    "transform_points",
    "is_rotation",
    "check_rotation",
    "is_rigid_transform",
    "check_rigid_transform",
    "nearest_rotation",
    "quat_to_matrix",
    "matrix_to_quat",
    "pose_from_tum",
    "pose_to_tum",
    "pose_from_Rt",
]


# --------------------------------------------------------------------------- validation


def wrap_angle(angle: Any) -> np.ndarray:
    """Angles (radians) wrapped to [-pi, pi)."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def as_points(points: Any, dim: int, name: str = "points") -> np.ndarray:
    """Validate and return an (N, dim) float64 array; a single (dim,) point becomes (1, dim)."""
    array = np.asarray(points, dtype=np.float64)
    if array.ndim == 1 and array.shape[0] == dim:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != dim:
        raise ValueError(f"{name}: expected shape (N, {dim}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(array), axis=1))[0])
        raise ValueError(f"{name}: row {bad} is not finite ({array[bad].tolist()})")
    return array


def _as_matrix(T: Any, shape: tuple[int, int], name: str) -> np.ndarray:
    array = np.asarray(T, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    return array


def is_rotation(R: Any, atol: float = 1e-6) -> bool:
    """True for a finite (3, 3) matrix with R^T R = I (within atol) and det(R) = +1."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return False
    if np.max(np.abs(R.T @ R - np.eye(3))) > atol:
        return False
    return bool(abs(np.linalg.det(R) - 1.0) <= 3 * atol)


def check_rotation(R: Any, name: str = "R", atol: float = 1e-6) -> np.ndarray:
    """Return R as float64 (3, 3) or raise ValueError saying what is wrong with it."""
    R = _as_matrix(R, (3, 3), name)
    if not np.all(np.isfinite(R)):
        raise ValueError(f"{name}: rotation has non-finite entries")
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > atol:
        raise ValueError(f"{name}: not a rotation, max |R^T R - I| = {err:.3g} > {atol:g}")
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > 3 * atol:
        raise ValueError(f"{name}: not a rotation, det(R) = {det:.6g} (a reflection?)")
    return R


def is_rigid_transform(T: Any, atol: float = 1e-6) -> bool:
    """True for a finite (4, 4) [R t; 0 0 0 1] with R a rotation."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    if np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])) > atol:
        return False
    return is_rotation(T[:3, :3], atol)


def check_rigid_transform(T: Any, name: str = "T", atol: float = 1e-6) -> np.ndarray:
    """Return T as float64 (4, 4) or raise ValueError saying what is wrong with it."""
    T = _as_matrix(T, (4, 4), name)
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name}: pose has non-finite entries")
    if np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])) > atol:
        raise ValueError(f"{name}: last row must be [0 0 0 1], got {T[3].tolist()}")
    check_rotation(T[:3, :3], name, atol)
    return T


def nearest_rotation(R: Any) -> np.ndarray:
    """The rotation closest to R in the Frobenius norm (SVD projection), for poses stored with
    few digits; check R first with ``check_rotation`` so real errors are not hidden."""
    R = _as_matrix(R, (3, 3), "R")
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


# --------------------------------------------------------------------------- poses


def pose_from_Rt(R: Any, t: Any) -> np.ndarray:
    """(4, 4) rigid transform from a (3, 3) rotation and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3] = _as_matrix(R, (3, 3), "R")
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert_pose(T: Any) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform, using R^T rather than a general inverse."""
    T = _as_matrix(T, (4, 4), "T")
    R, t = T[:3, :3], T[:3, 3]
    inv = np.eye(4)
    inv[:3, :3] = R.T
    inv[:3, 3] = -R.T @ t
    return inv


def compose_poses(*transforms: Any) -> np.ndarray:
    """compose_poses(T_a_from_b, T_b_from_c, ...) -> T_a_from_c (left-to-right product)."""
    if not transforms:
        return np.eye(4)
    result = _as_matrix(transforms[0], (4, 4), "T[0]").copy()
    for i, T in enumerate(transforms[1:], start=1):
        result = result @ _as_matrix(T, (4, 4), f"T[{i}]")
    return result


def transform_points(T_b_from_a: Any, points_a: Any) -> np.ndarray:
    """(N, 3) points in frame a -> (N, 3) points in frame b."""
    T = _as_matrix(T_b_from_a, (4, 4), "T")
    points = as_points(points_a, 3)
    return points @ T[:3, :3].T + T[:3, 3]


def quat_to_matrix(q: Any) -> np.ndarray:
    """Unit quaternion (qx, qy, qz, qw) -> (3, 3) rotation. The input is normalised first."""
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"quaternion: expected 4 finite values (qx, qy, qz, qw), got {q.tolist()}")
    norm = float(np.linalg.norm(q))
    if norm < 1e-12:
        raise ValueError("quaternion: zero norm")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: Any) -> np.ndarray:
    """(3, 3) rotation -> unit quaternion (qx, qy, qz, qw) with qw >= 0 (Shepperd's method)."""
    R = check_rotation(R)
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    candidates = np.array([trace, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    elif k == 1:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif k == 2:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4, (R[1, 0] - R[0, 1]) / s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def pose_from_tum(values: Any) -> np.ndarray:
    """TUM line values (tx ty tz qx qy qz qw) -> (4, 4) T_world_from_cam."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.shape != (7,):
        raise ValueError(f"TUM pose: expected 7 values (tx ty tz qx qy qz qw), got {values.size}")
    return pose_from_Rt(quat_to_matrix(values[3:]), values[:3])


def pose_to_tum(T: Any) -> np.ndarray:
    """(4, 4) rigid transform -> (7,) tx ty tz qx qy qz qw."""
    T = check_rigid_transform(T)
    return np.concatenate([T[:3, 3], matrix_to_quat(T[:3, :3])])
