"""The localisation thesis' per-object pose metrics (its evaluation chapter, after
singleshotpose's protocol): the 3D-vertex error ADD (mean distance of the object's mesh
vertices under the estimated and the true pose; ADD-S, the mean distance to the nearest
vertex, for symmetric objects) against 10 % of the object's diameter, the rotation and
translation errors of the object in the camera, the mesh vertices' reprojection error
(the 5-px measure) and the corner-order error.

Shapes: vertices (N, 3) world; poses (4, 4) T_cam_from_world; points (9, 2) pixels in the
workbench's control-point order (8 box corners, the centre).

ADD-S's nearest neighbours come from scipy's cKDTree, the diameter from the vertices of
scipy's convex hull (the farthest pair of a set lies on its hull), the corner assignment
from scipy's Hungarian solver.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import ConvexHull, QhullError, cKDTree
from scipy.spatial.distance import pdist

from workbench.boxes import symmetric_orders
from workbench.camera import project
from workbench.evaluate.poses import rotation_angle_deg
from workbench.structs import Camera, Scene
from workbench.transforms import as_points

ADD_FRACTION = 0.1  # of the diameter: the thesis' and singleshotpose's threshold


def _in_camera(vertices: np.ndarray, T_cam_from_world: np.ndarray) -> np.ndarray:
    T = np.asarray(T_cam_from_world, np.float64)
    return vertices @ T[:3, :3].T + T[:3, 3]


def add_error(vertices, T_true: np.ndarray, T_estimated: np.ndarray) -> float:
    """ADD: the mean distance (the vertices' units) between each vertex (N, 3) under the
    true and under the estimated T_cam_from_world."""
    vertices = as_points(vertices, 3, "vertices")
    if not len(vertices):
        raise ValueError("add_error: no vertices")
    a, b = _in_camera(vertices, T_true), _in_camera(vertices, T_estimated)
    return float(np.linalg.norm(a - b, axis=1).mean())


def add_s_error(vertices, T_true: np.ndarray, T_estimated: np.ndarray) -> float:
    """ADD-S: the mean distance from each vertex under the estimated pose to the nearest
    vertex under the true pose (a symmetric object's pose is only defined up to its
    symmetry)."""
    vertices = as_points(vertices, 3, "vertices")
    if not len(vertices):
        raise ValueError("add_s_error: no vertices")
    distance, _ = cKDTree(_in_camera(vertices, T_true)).query(_in_camera(vertices, T_estimated))
    return float(np.mean(distance))


def object_diameter(vertices) -> float:
    """The largest distance between two of the vertices (N, 3); 0 for fewer than two."""
    vertices = as_points(vertices, 3, "vertices")
    if len(vertices) < 2:
        return 0.0
    try:
        vertices = vertices[ConvexHull(vertices).vertices]
    except QhullError:  # flat or degenerate: every pair
        pass
    return float(pdist(vertices).max())


def object_pose_errors(T_true: np.ndarray, T_estimated: np.ndarray, centre) -> tuple[float, float]:
    """(rotation degrees, translation) of an object whose world centre is ``centre`` (3,),
    seen from the camera at the true and the estimated T_cam_from_world: the angle between
    the two rotations and the distance between the centre's two camera-frame positions."""
    T_true, T_estimated = np.asarray(T_true, np.float64), np.asarray(T_estimated, np.float64)
    rotation = rotation_angle_deg(T_estimated[:3, :3] @ T_true[:3, :3].T)
    c = np.asarray(centre, np.float64).reshape(1, 3)
    translation = float(np.linalg.norm(_in_camera(c, T_true) - _in_camera(c, T_estimated)))
    return rotation, translation


def corner_order_error(predicted, truth, symmetry: str = "none") -> float:
    """The share of the 8 predicted corners (9, 2) that the closest one-to-one assignment to
    the labelled corners (Hungarian on pixel distance) gives to another corner than their
    own, in the labelled order of ``symmetry`` (``boxes.symmetric_orders``) that agrees best;
    0 when the prediction keeps the labels' order, 1 when no corner is where it belongs."""
    predicted = np.asarray(predicted, np.float64).reshape(9, 2)[:8]
    truth = np.asarray(truth, np.float64).reshape(9, 2)
    cost = np.linalg.norm(predicted[:, None] - truth[None, :8], axis=-1)
    _, assigned = linear_sum_assignment(cost)  # predicted corner i -> label corner assigned[i]
    best = min(int((assigned != order[:8]).sum()) for order in symmetric_orders(symmetry))
    return best / 8.0


def mesh_reprojection_error(vertices: np.ndarray, camera: Camera, T_estimated: np.ndarray) -> float:
    """Mean pixel distance of ``vertices`` (N, 3) projected by ``camera`` and by the same
    camera at ``T_estimated`` (world from camera); NaN when none projects in both."""
    a, va = project(camera, vertices)
    b, vb = project(Camera(camera.intrinsics, camera.distortion, T_estimated), vertices)
    both = va & vb
    return float(np.linalg.norm(a[both] - b[both], axis=1).mean()) if both.any() else np.nan


def object_vertices(scene: Scene, object_ids, limit: int, seed: int = 0) -> dict:
    """object_id -> (<= limit, 3) world vertices of its instance in the scene mesh (an
    evenly seeded subset when larger); empty when the mesh has no instance labels."""
    mesh = scene.mesh
    if mesh is None or mesh.instance_id is None:
        return {}
    rng = np.random.default_rng(seed)
    out = {}
    for object_id in object_ids:
        idx = np.flatnonzero(mesh.instance_id == object_id)
        if len(idx) > limit:
            idx = np.sort(rng.choice(idx, limit, replace=False))
        out[int(object_id)] = mesh.vertices[idx]
    return out
