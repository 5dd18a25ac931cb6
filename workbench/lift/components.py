"""Connected components of a labelled mesh (the coral paper's second refinement): faces of
one class joined over shared vertices and, optionally, across small gaps.

scipy's ``connected_components`` labels the graph and Open3D's point-to-triangle distance
measures gaps; what is written here is the graph construction and the candidate pairs
(sweep and prune), which neither library offers for this case.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from workbench.render import raycasting_scene

NO_FACES = np.zeros(0, np.int64)
NO_FACES.flags.writeable = False


def face_components(
    vertices: np.ndarray, faces: np.ndarray, face_ids: np.ndarray, gap: float = 0.0
) -> np.ndarray:
    """Connected-component label of each of ``face_ids``, over shared vertices.

    Args:
        vertices: (V, 3); faces: (F, 3) vertex indices; face_ids: (K,) faces to label.
        gap: > 0 also joins components where a vertex of one lies within ``gap`` (the
            vertices' units) of the other's surface (``join_within_gap``).
    Returns:
        (K,) int labels.
    """

    face_ids = np.asarray(face_ids, np.int64)
    local = np.arange(len(face_ids))
    used, vertex_index = np.unique(faces[face_ids].ravel(), return_inverse=True)
    # Bipartite face-vertex graph: faces sharing a vertex end up in one component.
    rows = np.repeat(local, 3)
    cols = vertex_index + len(face_ids)
    size = len(face_ids) + len(used)
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(size, size))
    _, labels = connected_components(graph, directed=False)
    labels = labels[: len(face_ids)]
    if gap > 0 and len(face_ids):
        labels = join_within_gap(vertices, faces[face_ids], labels, gap)
    return labels


def _near_pairs(lo: np.ndarray, hi: np.ndarray, gap: float) -> np.ndarray:
    """(P, 2) pairs i < j of (N, 3) boxes that come within ``gap`` of each other: sweep and
    prune along x (a box's partners start at or after it in x order), then y and z. Linear
    in the pairs found, also when one box (a floor) spans all the others."""
    order = np.argsort(lo[:, 0], kind="stable")
    lo_x = lo[order, 0]
    reach = np.searchsorted(lo_x, hi[order, 0] + gap, side="right")
    pairs = []
    for k in range(len(order)):
        j = order[k + 1 : reach[k]]
        if len(j) == 0:
            continue
        i = order[k]
        near = np.all((lo[j, 1:] <= hi[i, 1:] + gap) & (lo[i, 1:] <= hi[j, 1:] + gap), axis=1)
        j = j[near]
        pairs.append(np.column_stack([np.minimum(i, j), np.maximum(i, j)]))
    return np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)


def join_within_gap(
    vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray, gap: float
) -> np.ndarray:
    """Join components that come within ``gap`` of each other.

    Args:
        vertices: (V, 3) mesh vertices; faces: (F, 3) the faces to label;
        labels: (F,) their component labels (e.g. over shared vertices);
        gap: distance in the vertices' units.
    Returns:
        (F,) labels 0..K-1 of the joined components: two components join when a vertex of
        one lies within ``gap`` of the other's surface (Open3D's point-to-triangle distance),
        transitively. Only pairs whose bounds come within ``gap`` are measured.
    """
    import open3d as o3d  # heavy: loaded on first use, so importing this module stays cheap

    labels = np.unique(labels, return_inverse=True)[1].reshape(-1)
    n = int(labels.max()) + 1 if len(labels) else 0
    if n < 2:
        return labels
    by_label = np.argsort(labels, kind="stable")
    members = np.split(by_label, np.flatnonzero(np.diff(labels[by_label])) + 1)
    points = [np.unique(faces[m].ravel()) for m in members]
    lo = np.array([vertices[p].min(axis=0) for p in points])
    hi = np.array([vertices[p].max(axis=0) for p in points])
    pairs = _near_pairs(lo, hi, gap)
    scenes: dict = {}

    def distance_to(target: int, source: int) -> float:
        """Least distance from the source's vertices (near the target) to the target."""
        pts = vertices[points[source]]
        pts = pts[np.all((pts >= lo[target] - gap) & (pts <= hi[target] + gap), axis=1)]
        if len(pts) == 0:
            return np.inf
        # Open3D works in float32: coordinates relative to the target's corner keep
        # millimetres exact also on georeferenced meshes far from the origin.
        if target not in scenes:  # the target's own vertices only: scenes copy them
            used = points[target]
            local = np.searchsorted(used, faces[members[target]])
            scenes[target] = raycasting_scene(vertices[used] - lo[target], local)
        query = o3d.core.Tensor((pts - lo[target]).astype(np.float32))
        return float(scenes[target].compute_distance(query).numpy().min())

    joined = [
        (i, j) for i, j in pairs.tolist() if distance_to(j, i) <= gap or distance_to(i, j) <= gap
    ]
    edges = np.array(joined, np.int64).reshape(-1, 2)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, merged = connected_components(graph, directed=False)
    return merged[labels]


@dataclass(frozen=True)
class ComponentParts:
    """The per-class connected components of a mesh, numbered across classes."""

    of_face: np.ndarray  # (F + 1,) component of each face, -1 none; the last entry is for misses
    cls: np.ndarray  # (C + 1,) class of each component; the last entry (-3) for "none"
    lo: np.ndarray  # (C, 3) vertex extents
    hi: np.ndarray
    size: np.ndarray  # (C,) faces per component
    members: list  # C arrays of face ids
    member_array: np.ndarray  # (C + 1,) object: the members, then an empty array
    of_face32: np.ndarray  # (F,) int32 component of each face, -1 none (for the kernels)
    face_class32: np.ndarray  # (F,) int32 class of each face's component, -3 none


def component_parts(mesh, gap: float = 0.0) -> ComponentParts:
    """Connected components over shared vertices of each class's faces (of all faces when
    the mesh has no per-face labels), joined across gaps up to ``gap``. ``mesh``: a
    ``MeshIndex`` (``MeshIndex.component_parts`` keeps the result per gap)."""
    n_faces = len(mesh.faces)
    of_face = np.full(n_faces + 1, -1, np.int64)
    if mesh.face_class is None:
        groups = [(0, np.arange(n_faces))]
    else:
        groups = [
            (int(c), np.flatnonzero(mesh.face_class == c))
            for c in np.unique(mesh.face_class)
            if c >= 0
        ]
    classes, offset = [], 0
    for class_id, faces in groups:
        if len(faces) == 0:
            continue
        labels = mesh.components(faces, gap)
        of_face[faces] = labels + offset
        n = int(labels.max()) + 1
        classes.append(np.full(n, class_id, np.int64))
        offset += n
    cls = np.concatenate([*classes, np.array([-3], np.int64)])
    labelled = np.flatnonzero(of_face[:n_faces] >= 0)
    by_comp = labelled[np.argsort(of_face[labelled], kind="stable")]
    cuts = np.searchsorted(of_face[by_comp], np.arange(offset))
    size = np.diff(np.append(cuts, len(by_comp)))
    face_lo, face_hi = mesh.face_vertex_extents()
    lo = np.minimum.reduceat(face_lo[by_comp], cuts, axis=0) if offset else np.zeros((0, 3))
    hi = np.maximum.reduceat(face_hi[by_comp], cuts, axis=0) if offset else np.zeros((0, 3))
    members = np.split(by_comp, cuts[1:]) if offset else []
    for m in members:
        m.flags.writeable = False
    member_array = np.empty(len(members) + 1, dtype=object)
    member_array[:] = [*members, NO_FACES]
    face_class32 = np.where(of_face >= 0, cls[of_face], -3)[:n_faces].astype(np.int32)
    return ComponentParts(
        of_face, cls, lo, hi, size, members, member_array,
        of_face[:n_faces].astype(np.int32), face_class32,
    )  # fmt: skip
