"""Back-projection of 2D detections onto a mesh by ray casting (the coral paper, 3.4-4).

Each detection's pixels are undistorted, turned into world rays and cast with Open3D's
RaycastingScene (all detections of a scene in one batch). A box (axis-aligned in the world,
as the paper's min / max of x, y, z) is built from what they hit:

- ``core``: the rays of the 2D box's 4 corners, the extents of their hits (the paper);
- ``dense``: a grid of rays inside the 2D box (``dense_step_px``), the extents of the hit
  points (``dense_extent="hits"``) or of the vertices of the faces hit (``"faces"``);
- ``faces``: the mesh faces whose centres lie inside the dense box, min / max of those
  centres (the paper's first refinement);
- ``faces_cc``: only faces labelled with the detection's class (the scene's per-face labels,
  e.g. a segmenter's), split into connected components over shared vertices; the component
  the rays hit most gives the box (the second refinement); ``cc_within_box`` restricts it to
  the faces inside the dense box.

Rays that miss the mesh are counted per detection (``n_miss``), never dropped silently.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd

METHODS = ("core", "dense", "faces", "faces_cc")


@dataclass(frozen=True)
class LiftConfig:
    method: str = "faces_cc"
    dense_step_px: float = 8.0
    max_rays_per_detection: int = 4096
    min_hits: int = 1
    # dense: the box spans the hit points ("hits") or the vertices of the faces hit ("faces",
    # larger on coarse meshes whose triangles reach beyond the visible part).
    dense_extent: str = "hits"
    # faces_cc: by default the whole connected component of the detection's class that the
    # rays hit most, so a view that sees part of an object still yields the whole object;
    # True keeps only its faces inside the back-projected box (the paper's wording).
    cc_within_box: bool = False

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"LiftConfig.method must be one of {METHODS}, got {self.method!r}")
        if self.dense_step_px <= 0:
            raise ValueError("LiftConfig.dense_step_px must be positive")


class MeshIndex:
    """A mesh prepared for back-projection: ray-casting scene, face centres, per-face
    labels, and face adjacency over shared vertices (for connected components)."""

    def __init__(
        self, vertices: np.ndarray, faces: np.ndarray, face_class: np.ndarray | None = None
    ):
        import open3d as o3d

        self.vertices = np.asarray(vertices, np.float64)
        self.faces = np.asarray(faces, np.int64)
        self.face_class = None if face_class is None else np.asarray(face_class, np.int64)
        self.centres = self.vertices[self.faces].mean(axis=1)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(self.vertices.astype(np.float32)),
            o3d.core.Tensor(self.faces.astype(np.uint32)),
        )
        self._vertex_faces = None

    def undistortion_guess(self, camera, uv: np.ndarray) -> np.ndarray | None:
        """Starting points for undistorting ``uv``: bilinear interpolation in the camera
        model's undistorted pixel grid (computed once per model). Newton then converges in
        one or two steps to the same tolerance."""
        if camera.distortion.is_zero:
            return None
        from scipy.ndimage import map_coordinates

        from workbench.camera import undistort_pixels

        cache = self.__dict__.setdefault("_undistortion_grids", {})
        key = (camera.intrinsics, camera.distortion)
        if key not in cache:
            K = camera.intrinsics
            pad = 2
            u, v = np.meshgrid(
                np.arange(-pad, K.width + pad, dtype=float),
                np.arange(-pad, K.height + pad, dtype=float),
            )
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                grid = undistort_pixels(camera, np.column_stack([u.ravel(), v.ravel()])).reshape(
                    u.shape + (2,)
                )
            cache[key] = (grid, pad)
        grid, pad = cache[key]
        coords = [uv[:, 1] + pad, uv[:, 0] + pad]
        guess = np.stack(
            [map_coordinates(grid[..., k], coords, order=1, mode="nearest") for k in range(2)],
            axis=1,
        )
        return np.where(np.isfinite(guess), guess, np.nan_to_num(guess))

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) rays -> (t (N,), face id (N,), -1 = miss)."""
        import open3d as o3d

        rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
        answer = self.scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        return answer["t_hit"].numpy(), answer["primitive_ids"].numpy().view(np.int32)

    def components(self, face_ids: np.ndarray) -> np.ndarray:
        """Connected-component label of each given face, over shared vertices."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        local = np.arange(len(face_ids))
        used, vertex_index = np.unique(self.faces[face_ids].ravel(), return_inverse=True)
        # Bipartite face-vertex graph: faces sharing a vertex end up in one component.
        rows = np.repeat(local, 3)
        cols = vertex_index + len(face_ids)
        size = len(face_ids) + len(used)
        graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(size, size))
        _, labels = connected_components(graph, directed=False)
        return labels[: len(face_ids)]


def _grid_pixels(
    boxes: np.ndarray, method: str, step: float, max_rays: int
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of many detections at once: (M, 2) pixels and (M,) row index of their box.
    ``core``: the 4 corners; otherwise a regular grid of cell centres inside each box, of
    spacing >= ``step`` and at most ``max_rays`` cells."""
    n = len(boxes)
    if method == "core":
        corners = np.stack(
            [boxes[:, [0, 1]], boxes[:, [2, 1]], boxes[:, [2, 3]], boxes[:, [0, 3]]], axis=1
        )
        return corners.reshape(-1, 2), np.repeat(np.arange(n), 4)
    w = np.maximum(boxes[:, 2] - boxes[:, 0], 1e-9)
    h = np.maximum(boxes[:, 3] - boxes[:, 1], 1e-9)
    spacing = np.maximum(step, np.sqrt(w * h / max_rays))
    nx = np.maximum(1, np.floor(w / spacing)).astype(np.int64)
    ny = np.maximum(1, np.floor(h / spacing)).astype(np.int64)
    counts = nx * ny
    which = np.repeat(np.arange(n), counts)
    k = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    kx, ky = k % nx[which], k // nx[which]
    u = boxes[which, 0] + (kx + 0.5) * (w[which] / nx[which])
    v = boxes[which, 1] + (ky + 0.5) * (h[which] / ny[which])
    return np.column_stack([u, v]), which


def _detection_rays(detections: pd.DataFrame, frames: dict, config: LiftConfig, mesh: MeshIndex):
    """World rays of every detection: (origins, directions, owner row), undistorted in one
    batch per camera model and rotated per ray (no per-frame Python loop)."""
    from workbench.camera import undistort_pixels

    boxes = detections[["x1", "y1", "x2", "y2"]].to_numpy(np.float64)
    frame_ids = detections["frame_id"].to_numpy()
    usable = np.array(
        [frame_id in frames and frames[frame_id].valid for frame_id in frame_ids], dtype=bool
    )
    pixels, which = _grid_pixels(
        boxes, config.method, config.dense_step_px, config.max_rays_per_detection
    )
    keep = usable[which]
    pixels, which = pixels[keep], which[keep]
    xy = np.full((len(pixels), 2), np.nan)
    model_of = {}
    for row in np.flatnonzero(usable):
        cam = frames[frame_ids[row]].camera
        model_of.setdefault((cam.intrinsics, cam.distortion), []).append(row)
    row_model = np.full(len(boxes), -1)
    for m, rows in enumerate(model_of.values()):
        row_model[rows] = m
    for m, rows in enumerate(model_of.values()):
        camera = frames[frame_ids[rows[0]]].camera
        sel = row_model[which] == m
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            xy[sel] = undistort_pixels(
                camera, pixels[sel], initial=mesh.undistortion_guess(camera, pixels[sel])
            )
    d_cam = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    poses = (
        np.stack(
            [frames[f].camera.T_world_from_cam if f in frames else np.eye(4) for f in frame_ids]
        )
        if len(frame_ids)
        else np.zeros((0, 4, 4))
    )
    R = poses[which, :3, :3]
    directions = np.einsum("nij,nj->ni", R, d_cam)
    origins = poses[which, :3, 3]
    ok = np.all(np.isfinite(directions), axis=1)
    return origins[ok], directions[ok], which[ok]


def detection_pixels(det: dict, method: str, step: float, max_rays: int) -> np.ndarray:
    """Pixels the stage casts for one detection (the same grid as ``_grid_pixels``)."""
    box = np.array([[det["x1"], det["y1"], det["x2"], det["y2"]]], dtype=np.float64)
    return _grid_pixels(box, method, step, max_rays)[0]


def backproject(
    scene,
    detections: pd.DataFrame,
    mesh: MeshIndex,
    config: LiftConfig,
    class_ids: dict[str, int] | None = None,
) -> tuple[pd.DataFrame, dict]:
    """Per-view 3D boxes for every detection, and ray statistics.

    Returns a table with det_id, frame_id, class, score, method, the box (centre, size; R is
    the identity), n_rays, n_hits, n_miss, n_faces, and the faces used (``faces``, for the
    merge step).
    """
    frames = {f.frame_id: f for f in scene.frames}
    class_ids = class_ids or {name: k for k, name in enumerate(scene.classes)}
    records = detections.to_dict("records")
    origins, directions, owner = _detection_rays(detections, frames, config, mesh)
    if len(owner):
        t, face = mesh.cast(origins, directions)
        hits = origins + directions * np.where(np.isfinite(t), t, 0)[:, None]
    else:
        t, face, hits = np.zeros(0), np.zeros(0, np.int32), np.zeros((0, 3))
    n_det = len(records)
    n_rays = np.bincount(owner, minlength=n_det)
    valid = face >= 0
    n_hits = np.bincount(owner[valid], minlength=n_det)
    # Extents of each detection's hit points, vectorised (sorted by detection, reduceat).
    hit_owner = owner[valid]
    order = np.argsort(hit_owner, kind="stable")
    sorted_owner, sorted_hits, sorted_faces = (
        hit_owner[order],
        hits[valid][order],
        face[valid][order].astype(np.int64),
    )
    starts = np.searchsorted(sorted_owner, np.arange(n_det))
    ends = np.searchsorted(sorted_owner, np.arange(n_det), side="right")
    has = (ends - starts) >= max(config.min_hits, 1)
    lo = np.full((n_det, 3), np.nan)
    hi = np.full((n_det, 3), np.nan)
    if len(sorted_hits):
        lo[has] = np.minimum.reduceat(sorted_hits, starts[has], axis=0) if has.any() else lo[has]
        hi[has] = np.maximum.reduceat(sorted_hits, starts[has], axis=0) if has.any() else hi[has]
    used_faces: list[np.ndarray] = [np.zeros(0, np.int64)] * n_det
    if config.method != "core" and config.dense_extent == "faces":
        for i in np.flatnonzero(has):
            pts = mesh.vertices[mesh.faces[np.unique(sorted_faces[starts[i] : ends[i]])]].reshape(
                -1, 3
            )
            lo[i], hi[i] = pts.min(axis=0), pts.max(axis=0)
    if config.method == "faces" or (config.method == "faces_cc" and config.cc_within_box):
        by_x = np.argsort(mesh.centres[:, 0], kind="stable")
        xs = mesh.centres[by_x, 0]
        for i in np.flatnonzero(has):
            a, b = (
                np.searchsorted(xs, lo[i, 0] - 1e-9),
                np.searchsorted(xs, hi[i, 0] + 1e-9, side="right"),
            )
            cand = by_x[a:b]
            c = mesh.centres[cand]
            inside = cand[np.all((c >= lo[i] - 1e-9) & (c <= hi[i] + 1e-9), axis=1)]
            if config.method == "faces":
                used_faces[i] = np.sort(inside)
            else:
                used_faces[i] = _best_component(
                    mesh,
                    np.sort(inside),
                    sorted_faces[starts[i] : ends[i]],
                    class_ids.get(records[i]["class"], -2),
                )
    elif config.method == "faces_cc":
        for i in np.flatnonzero(has):
            used_faces[i] = _whole_component_fast(
                mesh, sorted_faces[starts[i] : ends[i]], class_ids.get(records[i]["class"], -2)
            )
    n_faces = np.zeros(n_det, np.int64)
    if config.method in ("faces", "faces_cc"):
        lo = np.full((n_det, 3), np.nan)
        hi = np.full((n_det, 3), np.nan)
        for i in np.flatnonzero([len(u) > 0 for u in used_faces]):
            lo[i], hi[i] = _faces_extent(mesh, used_faces[i], config.method == "faces")
            n_faces[i] = len(used_faces[i])
    centre, size = (lo + hi) / 2, hi - lo
    table = pd.DataFrame(
        {
            "det_id": detections["det_id"].to_numpy(),
            "frame_id": detections["frame_id"].to_numpy(),
            "class": detections["class"].to_numpy(),
            "score": detections["score"].to_numpy(),
            "method": config.method,
            "n_rays": n_rays,
            "n_hits": n_hits,
            "n_miss": n_rays - n_hits,
            "n_faces": n_faces,
            "faces": used_faces,
            "cx": centre[:, 0], "cy": centre[:, 1], "cz": centre[:, 2],
            "sx": size[:, 0], "sy": size[:, 1], "sz": size[:, 2],
        }
    )  # fmt: skip
    stats = {
        "n_detections": int(len(records)),
        "n_rays": int(len(owner)),
        "n_hits": int((face >= 0).sum()),
        "n_miss": int((face < 0).sum()),
        "n_detections_without_box": int(table["cx"].isna().sum()) if len(table) else 0,
    }
    return table, stats


def _best_component(
    mesh: MeshIndex, candidate_faces: np.ndarray, hit_faces: np.ndarray, class_id: int
) -> np.ndarray:
    if mesh.face_class is not None:
        candidate_faces = candidate_faces[mesh.face_class[candidate_faces] == class_id]
    if len(candidate_faces) == 0:
        return candidate_faces
    labels = mesh.components(candidate_faces)
    position = {int(f): k for k, f in enumerate(candidate_faces)}
    votes = np.zeros(labels.max() + 1, np.int64)
    for f in hit_faces:
        k = position.get(int(f))
        if k is not None:
            votes[labels[k]] += 1
    if votes.max() == 0:
        return np.zeros(0, np.int64)
    return candidate_faces[labels == int(np.argmax(votes))]


def _class_components(mesh: MeshIndex, class_id: int) -> np.ndarray:
    """Per face: its component label among the faces of the class (-1 for other faces),
    computed once per class."""
    cache = mesh.__dict__.setdefault("_components", {})
    if class_id not in cache:
        if mesh.face_class is None:
            faces = np.arange(len(mesh.faces))
        else:
            faces = np.flatnonzero(mesh.face_class == class_id)
        lookup = np.full(len(mesh.faces), -1, np.int64)
        if len(faces):
            lookup[faces] = mesh.components(faces)
        cache[class_id] = lookup
    return cache[class_id]


def _whole_component_fast(mesh: MeshIndex, hit_faces: np.ndarray, class_id: int) -> np.ndarray:
    """The class component the hit faces vote for most, from per-class face lists."""
    lookup = _class_components(mesh, class_id)
    votes = lookup[hit_faces]
    votes = votes[votes >= 0]
    if len(votes) == 0:
        return np.zeros(0, np.int64)
    members = mesh.__dict__.setdefault("_component_members", {})
    if class_id not in members:
        faces = np.flatnonzero(lookup >= 0)
        order = np.argsort(lookup[faces], kind="stable")
        faces = faces[order]
        labels = lookup[faces]
        cuts = np.flatnonzero(np.diff(labels)) + 1
        members[class_id] = (
            dict(zip(labels[np.r_[0, cuts]].tolist(), np.split(faces, cuts), strict=True))
            if len(faces)
            else {}
        )
    return members[class_id][int(np.bincount(votes).argmax())]


def _faces_extent(
    mesh: MeshIndex, faces: np.ndarray, centres: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Extent of a face set (their centres, or their vertices), memoised: many detections of
    one object pick the same whole component."""
    cache = mesh.__dict__.setdefault("_extent_cache", {})
    key = (centres, len(faces), hash(faces.tobytes()))
    hit = cache.get(key)
    if hit is None:
        pts = mesh.centres[faces] if centres else mesh.vertices[mesh.faces[faces]].reshape(-1, 3)
        hit = cache[key] = (pts.min(axis=0), pts.max(axis=0))
    return hit
