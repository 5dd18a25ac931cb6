"""Camera pose and surface errors of a reconstruction against the truth.

Relative pose errors (rotation angle, angle between translation directions) are closed
forms. The similarity between a reconstruction (arbitrary scale and frame) and the truth is
Umeyama's least-squares estimate as Open3D computes it
(``TransformationEstimationPointToPoint(with_scaling=True)``); surface distances are
Open3D RaycastingScene's point-to-triangle distances.
"""

from __future__ import annotations

import numpy as np

from workbench.transforms import as_points, invert_pose


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle of the rotation ``R`` (3, 3) in degrees."""
    cos = (np.trace(np.asarray(R, np.float64)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def relative_pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(rotation error, translation direction error) in degrees between two relative poses
    T_cam2_from_cam1 (4, 4); the translations' lengths are ignored (two views fix no scale)."""
    T_est, T_true = np.asarray(T_est, np.float64), np.asarray(T_true, np.float64)
    rotation = rotation_angle_deg(T_est[:3, :3].T @ T_true[:3, :3])
    a, b = T_est[:3, 3], T_true[:3, 3]
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na == 0 or nb == 0:
        raise ValueError("relative_pose_error: a translation is zero; its direction is undefined")
    direction = float(np.degrees(np.arccos(np.clip(a @ b / (na * nb), -1.0, 1.0))))
    return rotation, direction


def similarity_alignment(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) similarity S = [s R | t] minimising sum |S source_i - target_i|^2 over (N, 3)
    corresponding points, N >= 3 not collinear (Umeyama, through Open3D)."""
    import open3d as o3d  # heavy: loaded on first use, so importing this module stays cheap

    source, target = as_points(source, 3, "source"), as_points(target, 3, "target")
    if len(source) != len(target) or len(source) < 3:
        raise ValueError(
            f"similarity_alignment: {len(source)} and {len(target)} points; "
            "expected the same number, at least 3"
        )
    estimation = o3d.pipelines.registration.TransformationEstimationPointToPoint(True)
    pairs = o3d.utility.Vector2iVector(np.repeat(np.arange(len(source))[:, None], 2, axis=1))
    S = estimation.compute_transformation(
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source)),
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target)),
        pairs,
    )
    return np.asarray(S, np.float64)


def apply_similarity(S: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points mapped by the similarity S (4, 4)."""
    points = as_points(points, 3, "points")
    return points @ S[:3, :3].T + S[:3, 3]


def aligned_pose_errors(T_est: np.ndarray, T_true: np.ndarray) -> dict[str, np.ndarray]:
    """Errors of estimated camera poses (N, 4, 4) T_world_from_cam after the similarity that
    best maps their centres onto the true centres: position (N,) in the truth's units,
    rotation (N,) degrees, the similarity S and its scale.

    Centres on one line (a straight survey line) fix the similarity only up to a turn about
    that line, and centres near one line fix it poorly. When the second axis of the
    estimated centres' spread is under 5 % of the first, the rotation is the one that best
    maps the estimated orientations onto the true ones (orthogonal Procrustes over the
    cameras' rotations), with the scale and translation refitted to the centres under it."""
    T_est, T_true = np.asarray(T_est, np.float64), np.asarray(T_true, np.float64)
    source, target = T_est[:, :3, 3], T_true[:, :3, 3]
    spread = np.linalg.svd(source - source.mean(axis=0), compute_uv=False)
    if len(source) < 3 or spread[1] <= 0.05 * spread[0]:
        R_align = _nearest_rotation(
            sum(t[:3, :3] @ e[:3, :3].T for e, t in zip(T_est, T_true, strict=True))
        )
        centred, goal = source - source.mean(axis=0), target - target.mean(axis=0)
        scale = float(np.sum((centred @ R_align.T) * goal) / max(np.sum(centred**2), 1e-300))
        S = np.eye(4)
        S[:3, :3] = scale * R_align
        S[:3, 3] = target.mean(axis=0) - scale * R_align @ source.mean(axis=0)
    else:
        S = similarity_alignment(source, target)
        scale = float(np.cbrt(np.linalg.det(S[:3, :3])))
        R_align = S[:3, :3] / scale
    positions = np.linalg.norm(apply_similarity(S, source) - target, axis=1)
    rotations = np.array(
        [
            rotation_angle_deg((R_align @ e[:3, :3]).T @ t[:3, :3])
            for e, t in zip(T_est, T_true, strict=True)
        ]
    )
    return {"position": positions, "rotation_deg": rotations, "S": S, "scale": scale}


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation nearest to the (3, 3) matrix M in the Frobenius norm (SVD, det +1)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt


def surface_distances(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N,) distance from each point to the nearest triangle of the mesh (vertices, faces)."""
    import open3d as o3d  # heavy: loaded on first use, so importing this module stays cheap

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(vertices, np.float32)),
        o3d.core.Tensor(np.asarray(faces, np.uint32)),
    )
    query = o3d.core.Tensor(as_points(points, 3, "points").astype(np.float32))
    return scene.compute_distance(query).numpy().astype(np.float64)


def relative_camera_pose(T_world_from_cam1: np.ndarray, T_world_from_cam2: np.ndarray):
    """T_cam2_from_cam1 (4, 4) of two T_world_from_cam poses."""
    return invert_pose(T_world_from_cam2) @ np.asarray(T_world_from_cam1, np.float64)
