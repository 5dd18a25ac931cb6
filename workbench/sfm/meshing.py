"""Surfaces from sparse points: the SfM paper's Delaunay surface (a 2D Delaunay
triangulation of the reference image's points, lifted to 3D: only triangles the camera
sees, section III-E) and, for many views, Open3D's ball pivoting on the point cloud.

The 2D triangulation is scipy's (Qhull); Open3D estimates and orients the normals and
pivots the ball. Written here is only the rule that cuts triangles spanning depth jumps
(an edge far longer than the median edge joins a foreground and a background point).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay, QhullError, cKDTree

from workbench.camera import pixel_rays
from workbench.render import raycasting_scene
from workbench.structs import Mesh


def _edge_lengths(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) lengths of each triangle's three edges."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return np.stack(
        [
            np.linalg.norm(a - b, axis=1),
            np.linalg.norm(b - c, axis=1),
            np.linalg.norm(c - a, axis=1),
        ],
        axis=1,
    )


def delaunay_faces(
    uv: np.ndarray, vertices: np.ndarray, max_edge_factor: float = 4.0
) -> np.ndarray:
    """(F, 3) int64 triangles over ``vertices`` (N, 3), from the Delaunay triangulation of
    their image points ``uv`` (N, 2); triangles with a 3D edge longer than
    ``max_edge_factor`` times the median 3D edge are cut (0 keeps every triangle).
    Fewer than 3 points, or points on a line, give no triangles."""

    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    vertices = np.asarray(vertices, np.float64).reshape(-1, 3)
    if len(uv) != len(vertices):
        raise ValueError(f"delaunay_faces: {len(uv)} image points for {len(vertices)} vertices")
    if max_edge_factor < 0:
        raise ValueError(f"delaunay_faces: max_edge_factor must be >= 0, got {max_edge_factor}")
    if len(uv) < 3:
        return np.zeros((0, 3), np.int64)
    try:
        faces = Delaunay(uv).simplices.astype(np.int64)
    except QhullError:
        return np.zeros((0, 3), np.int64)  # collinear or repeated points: no surface
    if max_edge_factor and len(faces):
        lengths = _edge_lengths(vertices, faces)
        faces = faces[lengths.max(axis=1) <= max_edge_factor * np.median(lengths)]
    # Qhull's simplices are not oriented; orient each towards the camera (at the origin of
    # the vertices' frame for the reference view) so that normals face the viewer.
    if len(faces):
        a, b, c = (vertices[faces[:, k]] for k in range(3))
        normals = np.cross(b - a, c - a)
        away = np.einsum("ij,ij->i", normals, a) > 0
        faces[away] = faces[away][:, [0, 2, 1]]
    return faces


def ball_pivoting_mesh(
    points: np.ndarray,
    colors: np.ndarray | None,
    camera_centres: np.ndarray,
    radius_factors: tuple[float, ...] = (1.5, 3.0, 6.0),
    neighbours: int = 16,
) -> Mesh:
    """A mesh over ``points`` (N, 3) by Open3D's ball pivoting with radii ``radius_factors``
    times the mean nearest-neighbour distance; normals from ``neighbours`` nearest points,
    each oriented towards the nearest of ``camera_centres`` (K, 3). ``colors`` (N, 3) uint8
    become vertex colours."""
    import open3d as o3d  # heavy: loaded on first use, so importing this module stays cheap

    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) < 4:
        raise ValueError(f"ball_pivoting_mesh: {len(points)} points; at least 4 are needed")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(neighbours))
    normals = np.asarray(cloud.normals)
    centres = np.asarray(camera_centres, np.float64).reshape(-1, 3)
    _, nearest = cKDTree(centres).query(points)
    towards = centres[nearest] - points
    flip = np.einsum("ij,ij->i", normals, towards) < 0
    normals[flip] *= -1
    cloud.normals = o3d.utility.Vector3dVector(normals)
    spacing, _ = cKDTree(points).query(points, k=2)
    mean_spacing = float(np.mean(spacing[:, 1]))
    radii = o3d.utility.DoubleVector([f * mean_spacing for f in radius_factors])
    mesh = o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(cloud, radii)
    faces = np.asarray(mesh.triangles, np.int64)
    # Ball pivoting keeps the input points as vertices, in order.
    vertices = np.asarray(mesh.vertices)
    if len(vertices) != len(points):
        raise RuntimeError("ball pivoting changed the vertex set; expected the input points")
    colors = None if colors is None else np.asarray(colors, np.uint8).reshape(-1, 3)
    return Mesh(vertices, faces, vertex_colors=colors)


def surface_points(mesh: Mesh, camera, uv: np.ndarray) -> np.ndarray:
    """(N, 3) world points where the rays of the distorted pixels ``uv`` (N, 2) of
    ``camera`` first meet ``mesh`` (Open3D ray casting); NaN rows for rays that miss."""
    import open3d as o3d  # heavy: loaded on first use, so importing this module stays cheap

    origins, directions = pixel_rays(camera, np.asarray(uv, np.float64).reshape(-1, 2))
    scene = raycasting_scene(mesh.vertices, mesh.faces)
    rays = np.hstack([origins, directions]).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
    points = origins + hit[:, None] * directions
    points[~np.isfinite(hit)] = np.nan
    return points
