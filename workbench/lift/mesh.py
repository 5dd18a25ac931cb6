"""Back-projection of 2D detections onto a mesh by ray casting (the coral paper, 3.4-4).

Each detection's pixels are turned into world rays and cast with Open3D's RaycastingScene,
all detections of a scene in one batch. Grid rays go through pixel centres, so their
undistorted directions come from a per-camera-model table (``camera.pixel_centre_rays``,
exact to float32); the sub-pixel corners of ``core`` are undistorted one by one. A box
(axis-aligned in the world, as the paper's min / max of x, y, z) is built from the hits:

- ``core``: the rays of the 2D box's 4 corners, the extents of their hits (the paper);
- ``dense``: a grid of rays inside the 2D box (``lattice_pixels``), the extents of the hit
  points (``dense_extent="hits"``) or of the vertices of the faces hit (``"faces"``);
- ``faces``: the mesh faces whose centres lie inside the dense box, min / max of those
  centres (the paper's first refinement);
- ``faces_cc``: only faces labelled with the detection's class (the scene's per-face labels,
  e.g. a segmenter's), split into connected components over shared vertices; the component
  the rays hit most gives the box (the second refinement); ``cc_within_box`` restricts it to
  the faces inside the dense box.

Rays that miss the mesh are counted per detection (``n_miss``), never dropped silently;
every detection without a box says why (``status``). The per-detection loops (grid and
corner rays, hit extents, component votes) are numba kernels in ``lift.kernels``.
"""

from __future__ import annotations

import threading
import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd

from workbench.structs import Camera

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
    # faces_cc: components also join same-class surfaces that come within this distance
    # (metres; a vertex of one within it of the other's surface). 0 keeps the paper's rule,
    # shared vertices only; a few millimetres joins objects built of unwelded parts.
    component_gap: float = 0.0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"LiftConfig.method must be one of {METHODS}, got {self.method!r}")
        if not self.dense_step_px > 0:
            raise ValueError("LiftConfig.dense_step_px must be positive")
        if int(self.max_rays_per_detection) < 1:
            raise ValueError("LiftConfig.max_rays_per_detection must be at least 1")
        if not (np.isfinite(self.component_gap) and self.component_gap >= 0):
            raise ValueError(
                f"LiftConfig.component_gap must be a distance >= 0, got {self.component_gap!r}"
            )
        if self.dense_extent not in ("hits", "faces"):
            raise ValueError(
                f"LiftConfig.dense_extent must be 'hits' or 'faces', got {self.dense_extent!r}"
            )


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

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) rays -> (t (N,), face id (N,), -1 = miss)."""
        return self.cast_packed(np.concatenate([origins, directions], axis=1).astype(np.float32))

    def cast_packed(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, 6) float32 contiguous rays [origin, direction] -> (t (M,), face id (M,),
        -1 = miss); Open3D reads the buffer in place."""
        import open3d as o3d

        if len(rays) == 0:
            return np.zeros(0, np.float32), np.zeros(0, np.int32)
        answer = self.scene.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays)))
        return answer["t_hit"].numpy(), answer["primitive_ids"].numpy().view(np.int32)

    def components(self, face_ids: np.ndarray, gap: float = 0.0) -> np.ndarray:
        """Connected-component label of each given face, over shared vertices; with
        ``gap`` > 0 components also join where a vertex of one lies within ``gap`` of the
        other's surface (``join_within_gap``)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        face_ids = np.asarray(face_ids, np.int64)
        local = np.arange(len(face_ids))
        used, vertex_index = np.unique(self.faces[face_ids].ravel(), return_inverse=True)
        # Bipartite face-vertex graph: faces sharing a vertex end up in one component.
        rows = np.repeat(local, 3)
        cols = vertex_index + len(face_ids)
        size = len(face_ids) + len(used)
        graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(size, size))
        _, labels = connected_components(graph, directed=False)
        labels = labels[: len(face_ids)]
        if gap > 0 and len(face_ids):
            labels = join_within_gap(self.vertices, self.faces[face_ids], labels, gap)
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
    import open3d as o3d
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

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
    scenes: dict[int, o3d.t.geometry.RaycastingScene] = {}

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
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(
                o3d.core.Tensor((vertices[used] - lo[target]).astype(np.float32)),
                o3d.core.Tensor(local.astype(np.uint32)),
            )
            scenes[target] = scene
        query = o3d.core.Tensor((pts - lo[target]).astype(np.float32))
        return float(scenes[target].compute_distance(query).numpy().min())

    joined = [
        (i, j) for i, j in pairs.tolist() if distance_to(j, i) <= gap or distance_to(i, j) <= gap
    ]
    edges = np.array(joined, np.int64).reshape(-1, 2)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, merged = connected_components(graph, directed=False)
    return merged[labels]


def _corner_pixels(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``core``: the 4 corners of each (N, 4) box -> (4N, 2) sub-pixel points, (N,) counts."""
    corners = np.stack(
        [boxes[:, [0, 1]], boxes[:, [2, 1]], boxes[:, [2, 3]], boxes[:, [0, 3]]], axis=1
    )
    return corners.reshape(-1, 2), np.full(len(boxes), 4, np.int64)


def lattice_layout(
    boxes: np.ndarray, step: float, max_rays: int, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The grid of each box (see ``lattice_pixels``): (N, 2) first pixel (u, v), (N, 2)
    columns and rows, (N,) spacing in pixels, (N,) ray counts (0 outside the image)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    limits = np.array([width - 1, height - 1], np.float64)
    lo = np.maximum(np.ceil(boxes[:, :2]), 0)
    hi = np.minimum(np.floor(boxes[:, 2:]), limits)
    centre = np.clip(np.round((boxes[:, :2] + boxes[:, 2:]) / 2), 0, limits)
    thin = lo > hi
    lo = np.where(thin, centre, lo)
    hi = np.where(thin, centre, hi)
    inside = np.all((boxes[:, 2:] >= -0.5) & (boxes[:, :2] <= limits + 0.5), axis=1) & np.all(
        np.isfinite(boxes), axis=1
    )
    lo = np.where(inside[:, None], lo, 0).astype(np.int64)
    hi = np.where(inside[:, None], hi, 0).astype(np.int64)
    span = hi - lo
    cells = (span[:, 0] + 1) * (span[:, 1] + 1)
    spacing = np.maximum(
        max(1, int(round(step))), np.ceil(np.sqrt(cells / max(max_rays, 1))).astype(np.int64)
    )
    while True:
        n_xy = span // spacing[:, None] + 1
        over = n_xy[:, 0] * n_xy[:, 1] > max_rays
        if not over.any():
            break
        spacing[over] += 1
    first = lo + (span - (n_xy - 1) * spacing[:, None]) // 2
    counts = np.where(inside, n_xy[:, 0] * n_xy[:, 1], 0)
    return first, n_xy, spacing, counts


def lattice_pixels(
    boxes: np.ndarray, step: float, max_rays: int, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Grid rays of many detections at once, on the image's pixel centres.

    Args:
        boxes: (N, 4) x1, y1, x2, y2 in pixels ((0, 0) the centre of the top-left pixel).
        step: grid spacing in pixels, rounded to a whole number >= 1; raised per box so that
            the grid has at most ``max_rays`` points.
    Returns:
        (M,) int32 (int64 for images over 2**31 pixels) indices v * width + u, detection after detection, and (N,) counts.
        The grid covers the pixel centres inside the box and the image, centred in the box;
        a box narrower than a pixel gets the pixel nearest its centre; a box outside the
        image gets no rays (count 0).
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    n = len(boxes)
    first, n_xy, spacing, counts = lattice_layout(boxes, step, max_rays, width, height)
    inside = counts > 0
    # Row by row: each detection has n_y rows of n_x pixels, spaced by `spacing`.
    rows_per_det = np.where(inside, n_xy[:, 1], 0)
    row_det = np.repeat(np.arange(n), rows_per_det)
    row_k = np.arange(len(row_det)) - np.repeat(
        np.cumsum(rows_per_det) - rows_per_det, rows_per_det
    )
    row_start = (first[row_det, 1] + row_k * spacing[row_det]) * width + first[row_det, 0]
    row_len = n_xy[row_det, 0]
    # Pixel j of the flat list, in row r: row_start[r] + (j - first index of r) * spacing.
    # int32 halves the memory traffic of these per-ray passes.
    row_spacing = spacing[row_det]
    total = int(counts.sum())
    small = width * height + total * int(row_spacing.max(initial=1)) < 2**31
    index_type = np.int32 if small else np.int64
    base = (row_start - (np.cumsum(row_len) - row_len) * row_spacing).astype(index_type)
    flat = np.arange(total, dtype=index_type)
    if len(row_spacing) and (row_spacing == row_spacing[0]).all():
        flat *= index_type(row_spacing[0])
    else:
        flat *= np.repeat(row_spacing.astype(index_type), row_len)
    pixels = np.repeat(base, row_len)
    pixels += flat
    return pixels, counts


def detection_pixels(det: dict, config: LiftConfig, width: int, height: int) -> np.ndarray:
    """(K, 2) pixels (u, v) the stage casts for one detection."""
    box = np.array([[det["x1"], det["y1"], det["x2"], det["y2"]]], dtype=np.float64)
    if config.method == "core":
        return _corner_pixels(box)[0]
    index, _ = lattice_pixels(
        box, config.dense_step_px, config.max_rays_per_detection, width, height
    )
    return np.stack([index % width, index // width], axis=1).astype(np.float64)


@dataclass
class DetectionRays:
    """The rays of a batch of detections, detection after detection (``order`` gives the
    detection row of each block; ``counts`` its number of rays)."""

    rays: np.ndarray  # (M, 6) float32 world origin, direction (camera z = 1)
    order: np.ndarray  # (N,) detection rows in ray order (grouped by frame)
    counts: np.ndarray  # (N,) rays per detection, in ``order``
    n_unprojectable: np.ndarray  # (N,) pixels without a pre-image under the lens, in ``order``


@dataclass(frozen=True)
class _FrameTable:
    """What ray generation needs of a scene's valid frames, gathered once per frame tuple."""

    frames: tuple  # the valid frames
    sorted_ids: np.ndarray  # their frame ids, sorted
    sorted_index: np.ndarray  # index into frames of each sorted id
    models: dict  # (intrinsics, distortion) -> frame indices
    model_of_frame: np.ndarray  # (F,) index into models
    lift: np.ndarray  # (F, 3, 6) float32: [x, y, 1] @ lift[k] = [origin, world direction]

    def positions_of(self, frame_ids: np.ndarray) -> np.ndarray:
        """Index into ``frames`` of each frame id; -1 for unknown or invalid frames."""
        frame_ids = np.asarray(frame_ids).astype(np.int64, copy=False)
        if len(self.sorted_ids) == 0:
            return np.full(len(frame_ids), -1, np.int64)
        at = np.minimum(np.searchsorted(self.sorted_ids, frame_ids), len(self.sorted_ids) - 1)
        return np.where(self.sorted_ids[at] == frame_ids, self.sorted_index[at], -1)


_FRAME_TABLES: dict = {}


def _frame_table(frames) -> _FrameTable:
    frames = tuple(frames)
    cached = _FRAME_TABLES.get(id(frames))
    if cached is not None and cached[0] is frames:
        return cached[1]
    valid = tuple(f for f in frames if f.valid)
    models: dict = {}
    key, group = None, None
    for k, f in enumerate(valid):
        # Frames of a scene usually share one model: compare with the last before hashing.
        same = key is not None and (
            (f.camera.intrinsics is key[0] or f.camera.intrinsics == key[0])
            and (f.camera.distortion is key[1] or f.camera.distortion == key[1])
        )
        if not same:
            key = (f.camera.intrinsics, f.camera.distortion)
            group = models.setdefault(key, [])
        group.append(k)
    model_of_frame = np.empty(len(valid), np.int64)
    for m, ks in enumerate(models.values()):
        model_of_frame[ks] = m
    # The camera-frame directions have z = 1, so row 2 of each matrix carries the origin.
    lift = np.zeros((len(valid), 3, 6), np.float32)
    if valid:
        poses = np.stack([f.camera.T_world_from_cam for f in valid])
        lift[:, :, 3:] = poses[:, :3, :3].transpose(0, 2, 1)
        lift[:, 2, :3] = poses[:, :3, 3]
    ids = np.array([f.frame_id for f in valid], np.int64)
    order = np.argsort(ids, kind="stable")
    table = _FrameTable(valid, ids[order], order, models, model_of_frame, lift)
    if len(_FRAME_TABLES) >= 4:
        _FRAME_TABLES.pop(next(iter(_FRAME_TABLES)))
    _FRAME_TABLES[id(frames)] = (frames, table)
    return table


def detection_rays(
    detections, frames, config: LiftConfig, scratch: np.ndarray | None = None
) -> DetectionRays:
    """World rays of every detection (``frames``: the scene's frames). Grid pixels are looked
    up in the camera model's table of pixel-centre rays (undistorted once per model,
    ``camera.pixel_centre_rays``); corners (``core``) are undistorted exactly. Detections of
    one frame share one transform; detections of unknown or invalid frames get no rays.
    ``scratch``: a flat float32 buffer to write the rays into when it is large enough
    (fresh pages cost about 1 ms per 6 MB here); the rays then live in it.
    ``detections``: a detections table, or the arrays ``check_detections`` returned for it."""
    from workbench.camera import pixel_centre_rays_complete, pixel_centre_xy, undistort_pixels
    from workbench.detect import DetectionArrays, check_detections
    from workbench.lift import kernels

    arrays = detections if isinstance(detections, DetectionArrays) else check_detections(detections)
    table = _frame_table(frames)
    models = table.models
    boxes = arrays.boxes
    frame_of = table.positions_of(arrays.frame_id)
    order = np.argsort(frame_of, kind="stable")
    order = order[frame_of[order] >= 0]
    frame_of = frame_of[order]
    boxes = boxes[order]
    n = len(order)
    model_of_det = table.model_of_frame[frame_of] if n else frame_of
    gaps = False  # any pixel without a pre-image under its lens?
    if config.method == "core":
        counts = np.full(n, 4, np.int64)
        starts = np.cumsum(counts) - counts
        directions = np.empty((4 * n, 3), np.float32)
        for m, (intrinsics, distortion) in enumerate(models):
            rows = np.flatnonzero(model_of_det == m)
            uv, _ = _corner_pixels(boxes[rows])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                xy = undistort_pixels(Camera(intrinsics, distortion), uv)
            at = (starts[rows][:, None] + np.arange(4)).ravel()
            directions[at, :2], directions[at, 2] = xy, 1.0
        rays = np.empty((len(directions), 6), np.float32)
        kernels.run(kernels.direction_rays, directions, starts, counts, frame_of, table.lift, rays)
        gaps = True
    else:
        first = np.zeros((n, 2), np.int64)
        n_xy = np.zeros((n, 2), np.int64)
        spacing = np.ones(n, np.int64)
        counts = np.zeros(n, np.int64)
        groups = []
        for m, (intrinsics, distortion) in enumerate(models):
            rows = np.flatnonzero(model_of_det == m)
            first[rows], n_xy[rows], spacing[rows], counts[rows] = lattice_layout(
                boxes[rows],
                config.dense_step_px,
                config.max_rays_per_detection,
                intrinsics.width,
                intrinsics.height,
            )
            groups.append((rows, intrinsics, distortion))
            gaps |= not pixel_centre_rays_complete(intrinsics, distortion)
        starts = np.cumsum(counts) - counts
        n_rays = int(counts.sum())
        if scratch is not None and scratch.size >= 6 * n_rays:
            rays = scratch[: 6 * n_rays].reshape(n_rays, 6)
        else:
            rays = np.empty((n_rays, 6), np.float32)
        for rows, intrinsics, distortion in groups:
            kernels.run(
                kernels.grid_rays, first[rows], n_xy[rows], spacing[rows], counts[rows], starts[rows],
                frame_of[rows], table.lift, pixel_centre_xy(intrinsics, distortion),
                intrinsics.width, rays,
            )  # fmt: skip
    n_unprojectable = np.zeros(len(order), np.int64)
    unprojectable = ~np.isfinite(rays[:, 3]) if gaps else None
    if gaps and unprojectable.any():
        owner = np.repeat(np.arange(len(order)), counts)
        n_unprojectable = np.bincount(owner[unprojectable], minlength=len(order))
        rays = rays[~unprojectable]
        counts = counts - n_unprojectable
    return DetectionRays(rays, order, counts, n_unprojectable)


def backproject(
    scene,
    detections: pd.DataFrame,
    mesh: MeshIndex,
    config: LiftConfig,
    class_ids: dict[str, int] | None = None,
) -> tuple[pd.DataFrame, dict]:
    """Per-view 3D boxes for every detection, and ray statistics.

    Returns a table with det_id, frame_id, class, score, method, the box (centre, size; R is
    the identity), n_rays, n_hits, n_miss, n_unprojectable, n_faces, the faces used
    (``faces``, for the merge step) and ``status``: ``ok``, or why there is no box
    (``no_frame``, ``no_rays`` (box outside the image), ``no_hits``, ``too_few_hits``,
    ``unknown_class``, ``no_class_component_hit``, ``no_faces_in_box``; see ``STATUS``).

    Rays are cast in one batch; the per-detection loops (extents, votes, face-in-box
    queries) are numba kernels over the detection-ordered ray blocks (``lift.kernels``);
    only ``faces_cc`` with ``cc_within_box`` labels components box by box in Python.
    """
    from workbench.detect import check_detections

    arrays = check_detections(detections)
    class_ids = class_ids or {name: k for k, name in enumerate(scene.classes)}
    # One ray buffer per mesh, reused by calls that find it free.
    lock = mesh.__dict__.setdefault("_scratch_lock", threading.Lock())
    own_scratch = lock.acquire(blocking=False)
    try:
        scratch = mesh.__dict__.get("_scratch") if own_scratch else None
        batch = detection_rays(arrays, scene.frames, config, scratch)
        if own_scratch and (scratch is None or batch.rays.base is not scratch):
            mesh.__dict__["_scratch"] = batch.rays.reshape(-1)  # keep the larger buffer
        return _backproject_rays(detections, arrays, mesh, config, class_ids, batch)
    finally:
        if own_scratch:
            lock.release()


def _backproject_rays(detections, arrays, mesh, config, class_ids, batch):
    """backproject, from the detections' rays on."""
    from workbench.lift import kernels

    n_det = len(arrays.det_id)
    t, face = mesh.cast_packed(batch.rays)
    counts = batch.counts
    starts = np.cumsum(counts) - counts
    nonempty = counts > 0
    cut = starts[nonempty]
    n_hits = np.zeros(len(counts), np.int64)
    lo = np.full((len(counts), 3), np.nan)
    hi = np.full((len(counts), 3), np.nan)
    extent_of_faces = config.method != "core" and config.dense_extent == "faces"
    whole_components = config.method == "faces_cc" and not config.cc_within_box
    # Classes matter only to faces_cc; other methods take every face.
    if config.method == "faces_cc":
        det_class = _detection_class_ids(detections, batch.order, class_ids, mesh)
    else:
        det_class = np.zeros(len(counts), np.int64)
    if whole_components:
        best, n_hits = _vote_components(mesh, face, counts, det_class, config.component_gap)
    elif extent_of_faces:
        kernels.run(kernels.hit_counts, face, starts, counts, n_hits)
    else:
        kernels.run(kernels.hit_extents, batch.rays, t, face, starts, counts, lo, hi, n_hits)
    has = n_hits >= max(config.min_hits, 1)
    lo[~has] = hi[~has] = np.nan
    used = [_NO_FACES] * len(counts)
    n_faces = np.zeros(len(counts), np.int64)

    def reduce_extent(points_lo: np.ndarray, points_hi: np.ndarray) -> None:
        # fmin / fmax skip the NaN rows of rays that missed.
        if len(cut):
            lo[nonempty] = np.fmin.reduceat(points_lo, cut, axis=0)
            hi[nonempty] = np.fmax.reduceat(points_hi, cut, axis=0)
        lo[~has] = hi[~has] = np.nan

    if whole_components:
        parts = _component_parts(mesh, config.component_gap)
        best[~has] = -1
        chosen = best >= 0
        lo[chosen] = parts.lo[best[chosen]]
        hi[chosen] = parts.hi[best[chosen]]
        n_faces[chosen] = parts.size[best[chosen]]
        used = parts.member_array[best]  # best -1 takes the last entry: no faces
    else:
        if extent_of_faces:
            face_lo, face_hi = _face_vertex_extents(mesh)
            reduce_extent(np.take(face_lo, face, axis=0), np.take(face_hi, face, axis=0))
        if config.method in ("faces", "faces_cc"):
            grid = _centre_grid(mesh, np.nanmedian(hi - lo) if has.any() else 1.0)
            inside, n_inside, lo_in, hi_in = grid.query_many(lo, hi)
            if config.method == "faces":
                lo[:], hi[:], n_faces[:] = lo_in, hi_in, n_inside
                used = inside
            else:
                lo[:] = hi[:] = np.nan
                for i in np.flatnonzero(n_inside).tolist():
                    a = starts[i]
                    chosen = _best_component(
                        mesh, np.sort(inside[i]), face[a : a + counts[i]], det_class[i],
                        config.component_gap,
                    )  # fmt: skip
                    if len(chosen):
                        pts = mesh.vertices[mesh.faces[chosen]].reshape(-1, 3)
                        used[i], n_faces[i] = chosen, len(chosen)
                        lo[i], hi[i] = pts.min(axis=0), pts.max(axis=0)
    # Back from ray order to the detections' order.
    order = batch.order
    n_rays_all = np.zeros(n_det, np.int64)
    n_hits_all = np.zeros(n_det, np.int64)
    n_unproj_all = np.zeros(n_det, np.int64)
    lo_all = np.full((n_det, 3), np.nan)
    hi_all = np.full((n_det, 3), np.nan)
    n_faces_all = np.zeros(n_det, np.int64)
    n_rays_all[order] = counts + batch.n_unprojectable
    n_hits_all[order] = n_hits
    n_unproj_all[order] = batch.n_unprojectable
    lo_all[order], hi_all[order] = lo, hi
    n_faces_all[order] = n_faces
    used_all = np.empty(n_det, dtype=object)
    used_all[:] = [_NO_FACES] * n_det
    if config.method != "core" and config.method != "dense":
        used_in_order = np.empty(len(used), dtype=object)
        used_in_order[:] = used
        used_all[order] = used_in_order
    centre, size = (lo_all + hi_all) / 2, hi_all - lo_all
    status = _box_status(batch, n_hits, lo, config, det_class, n_det)
    table = pd.DataFrame(
        {
            "det_id": arrays.det_id,
            "frame_id": arrays.frame_id,
            "class": detections["class"].array,  # as given: no string conversions
            "score": arrays.score,
            "method": pd.Categorical.from_codes(
                np.zeros(n_det, np.int8), dtype=_METHOD_TYPES[config.method], validate=False
            ),
            "n_rays": n_rays_all,
            "n_hits": n_hits_all,
            "n_miss": n_rays_all - n_hits_all,
            "n_unprojectable": n_unproj_all,
            "n_faces": n_faces_all,
            "status": pd.Categorical.from_codes(status, dtype=_STATUS_TYPE, validate=False),
            "faces": used_all,
            "cx": centre[:, 0], "cy": centre[:, 1], "cz": centre[:, 2],
            "sx": size[:, 0], "sy": size[:, 1], "sz": size[:, 2],
        }
    )  # fmt: skip
    stats = {
        "n_detections": int(n_det),
        "n_rays": int(n_rays_all.sum()),
        "n_hits": int(n_hits_all.sum()),
        "n_miss": int((n_rays_all - n_hits_all).sum()),
        "n_unprojectable": int(n_unproj_all.sum()),
        "n_detections_without_frame": int(n_det - len(order)),
        "n_detections_without_box": int(np.isnan(centre[:, 0]).sum()),
        "status": {
            STATUS[k]: int(v) for k, v in enumerate(np.bincount(status, minlength=len(STATUS))) if v
        },
    }
    return table, stats


STATUS = (
    "ok",
    "no_frame",
    "no_rays",
    "no_hits",
    "too_few_hits",
    "unknown_class",
    "no_class_component_hit",
    "no_faces_in_box",
    "no_box",
)
_STATUS_TYPE = pd.CategoricalDtype(STATUS)
_METHOD_TYPES = {m: pd.CategoricalDtype([m]) for m in METHODS}


def _box_status(batch, n_hits, lo, config, det_class, n_det) -> np.ndarray:
    """Why each detection has (``ok``) or lacks a box, in the detections' order: (N,)
    indices into ``STATUS``."""
    code = {name: k for k, name in enumerate(STATUS)}
    status = np.full(n_det, code["no_frame"], np.int64)  # unknown or invalid frame
    total = batch.counts + batch.n_unprojectable
    boxed = np.isfinite(lo[:, 0])
    if config.method in ("faces", "faces_cc"):
        no_faces = "no_class_component_hit" if config.method == "faces_cc" else "no_faces_in_box"
    else:
        no_faces = "no_box"
    reason = np.select(
        [total == 0, n_hits == 0, n_hits < config.min_hits, boxed],
        [code["no_rays"], code["no_hits"], code["too_few_hits"], code["ok"]],
        code[no_faces],
    )
    if config.method == "faces_cc":
        reason[(det_class == -2) & ~boxed] = code["unknown_class"]
    status[batch.order] = reason
    return status


_NO_FACES = np.zeros(0, np.int64)
_NO_FACES.flags.writeable = False


def _detection_class_ids(
    detections: pd.DataFrame, order: np.ndarray, class_ids: dict[str, int], mesh: MeshIndex
) -> np.ndarray:
    """Class id of each detection in ray order; -2 for classes the scene lacks. With no
    per-face labels every face counts as the detection's class (id 0)."""
    if mesh.face_class is None:
        return np.zeros(len(order), np.int64)
    codes, names = pd.factorize(detections["class"])
    lookup = np.array([class_ids.get(name, -2) for name in names] + [-2], np.int64)
    return lookup[codes[order]]  # code -1 (a missing class) takes the last entry


@dataclass(frozen=True)
class _ComponentParts:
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


def _component_parts(mesh: MeshIndex, gap: float = 0.0) -> _ComponentParts:
    """Connected components over shared vertices of each class's faces (of all faces when
    the mesh has no per-face labels), joined across gaps up to ``gap``; computed once per
    mesh and gap."""
    key = "_component_parts" if gap == 0 else f"_component_parts_gap_{gap!r}"
    cached = mesh.__dict__.get(key)
    if cached is not None:
        return cached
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
    face_lo, face_hi = _face_vertex_extents(mesh)
    lo = np.minimum.reduceat(face_lo[by_comp], cuts, axis=0) if offset else np.zeros((0, 3))
    hi = np.maximum.reduceat(face_hi[by_comp], cuts, axis=0) if offset else np.zeros((0, 3))
    members = np.split(by_comp, cuts[1:]) if offset else []
    for m in members:
        m.flags.writeable = False
    member_array = np.empty(len(members) + 1, dtype=object)
    member_array[:] = [*members, _NO_FACES]
    face_class32 = np.where(of_face >= 0, cls[of_face], -3)[:n_faces].astype(np.int32)
    parts = _ComponentParts(
        of_face, cls, lo, hi, size, members, member_array,
        of_face[:n_faces].astype(np.int32), face_class32,
    )  # fmt: skip
    mesh.__dict__[key] = parts
    return parts


def _vote_components(
    mesh: MeshIndex,
    face: np.ndarray,
    counts: np.ndarray,
    det_class: np.ndarray,
    gap: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """For each detection (a block of ``counts`` rays), the component of its class that its
    rays hit most (ties: the lowest component id; -1 where none is hit), and the number of
    its rays that hit anything."""
    from workbench.lift import kernels

    parts = _component_parts(mesh, gap)
    starts = np.cumsum(counts) - counts
    best = np.full(len(counts), -1, np.int64)
    n_hits = np.zeros(len(counts), np.int64)
    kernels.run(
        kernels.vote_components,
        np.asarray(face, np.int32), starts, np.asarray(counts, np.int64), parts.of_face32,
        parts.face_class32, np.asarray(det_class, np.int32), best, n_hits,
    )  # fmt: skip
    return best, n_hits


def _face_vertex_extents(mesh: MeshIndex) -> tuple[np.ndarray, np.ndarray]:
    """(F + 1, 3) min and max of each face's vertices; the last row (NaN) is for misses."""
    cached = mesh.__dict__.get("_face_vertex_extents")
    if cached is None:
        corners = mesh.vertices[mesh.faces]
        nan = np.full((1, 3), np.nan)
        cached = (
            np.vstack([corners.min(axis=1), nan]),
            np.vstack([corners.max(axis=1), nan]),
        )
        mesh.__dict__["_face_vertex_extents"] = cached
    return cached


def _best_component(
    mesh: MeshIndex,
    candidate_faces: np.ndarray,
    hit_faces: np.ndarray,
    class_id: int,
    gap: float = 0.0,
) -> np.ndarray:
    if mesh.face_class is not None:
        candidate_faces = candidate_faces[mesh.face_class[candidate_faces] == class_id]
    if len(candidate_faces) == 0:
        return candidate_faces
    labels = mesh.components(candidate_faces, gap)
    position = {int(f): k for k, f in enumerate(candidate_faces)}
    votes = np.zeros(labels.max() + 1, np.int64)
    for f in hit_faces:
        k = position.get(int(f))
        if k is not None:
            votes[labels[k]] += 1
    if votes.max() == 0:
        return np.zeros(0, np.int64)
    return candidate_faces[labels == int(np.argmax(votes))]


_CELLS_PER_BOX = 2  # grid cells per typical box side
_MAX_GRID_CELLS = 2**24  # 64 MB of cell map


class _CentreGrid:
    """Face centres bucketed in a uniform grid of cubic cells: a box query visits the cells
    it overlaps instead of all faces."""

    def __init__(self, centres: np.ndarray, cell: float):
        self.centres, self.cell = centres, cell
        self.origin = centres.min(axis=0) if len(centres) else np.zeros(3)
        cells = np.floor((centres - self.origin) / cell).astype(np.int64)
        self.dims = cells.max(axis=0) + 1 if len(centres) else np.ones(3, np.int64)
        if np.prod(self.dims.astype(np.float64)) > _MAX_GRID_CELLS:
            raise ValueError(f"_CentreGrid: cell {cell} gives {self.dims} cells, too many")
        flat = (cells[:, 0] * self.dims[1] + cells[:, 1]) * self.dims[2] + cells[:, 2]
        self.order = np.argsort(flat, kind="stable")
        self.keys, self.starts = np.unique(flat[self.order], return_index=True)
        self.ends = np.append(self.starts[1:], len(flat))
        # A dense cell -> slot map: the queries look cells up in O(1).
        self.slot = np.full(int(np.prod(self.dims)), -1, np.int32)
        self.slot[self.keys] = np.arange(len(self.keys), dtype=np.int32)
        self.sorted_centres = centres[self.order]  # cell after cell: candidates are runs
        if len(self.keys):
            self.cell_min = np.minimum.reduceat(self.sorted_centres, self.starts, axis=0)
            self.cell_max = np.maximum.reduceat(self.sorted_centres, self.starts, axis=0)
        else:
            self.cell_min = self.cell_max = np.zeros((0, 3))

    def query_many(
        self, lo: np.ndarray, hi: np.ndarray, slack: float = 1e-9, max_cells: int = 4096
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """All box queries at once (a numba kernel, parallel over boxes).

        Args:
            lo, hi: (N, 3) box corners; rows with NaN get no faces.
        Returns:
            a list of N arrays: each box's face ids (cell order; its faces whose centres lie
            in [lo - slack, hi + slack]; views into one buffer), (N,) counts, and (N, 3)
            min / max of those centres (NaN for empty boxes). Cells whose centres all lie
            inside a box are taken whole, with their stored bounds; boxes over more than
            ``max_cells`` cells are scanned face by face instead.
        """
        from workbench.lift import kernels

        n = len(lo)
        lo = np.ascontiguousarray(lo, np.float64) - slack
        hi = np.ascontiguousarray(hi, np.float64) + slack
        counts = np.zeros(n, np.int64)
        out_lo = np.full((n, 3), np.nan)
        out_hi = np.full((n, 3), np.nan)
        if n == 0 or len(self.keys) == 0:
            return [_NO_FACES] * n, counts, out_lo, out_hi
        usable = np.all(np.isfinite(lo) & np.isfinite(hi), axis=1)
        with np.errstate(invalid="ignore"):
            a = np.floor((np.where(usable[:, None], lo, 0) - self.origin) / self.cell)
            b = np.floor((np.where(usable[:, None], hi, 0) - self.origin) / self.cell)
        span = np.clip(b, 0, self.dims - 1) - np.clip(a, 0, self.dims - 1) + 1
        huge = usable & (np.prod(np.maximum(span, 0), axis=1) > max_cells)
        capacity = np.where(huge, -1, 0)  # the kernels skip these
        grid = (self.origin, float(self.cell), self.dims, self.slot, self.starts, self.ends)
        kernels.run(kernels.face_capacity, lo, hi, *grid, capacity)
        offsets = np.cumsum(capacity) - capacity
        # Each box writes into its own upper-bound slots, so one pass suffices; the pages
        # of slots left unused are never touched.
        out = np.empty(int(capacity.sum()), np.int64)
        kernels.run(
            kernels.faces_in_boxes, lo, hi, *grid, self.sorted_centres, self.cell_min,
            self.cell_max, self.order, offsets, capacity, out, counts, out_lo, out_hi,
        )  # fmt: skip
        ids = [out[a : a + k] for a, k in zip(offsets.tolist(), counts.tolist(), strict=True)]
        for i in np.flatnonzero(huge).tolist():
            inside = np.all((self.centres >= lo[i]) & (self.centres <= hi[i]), axis=1)
            ids[i] = np.flatnonzero(inside)
            counts[i] = len(ids[i])
            if counts[i]:
                pts = self.centres[ids[i]]
                out_lo[i], out_hi[i] = pts.min(axis=0), pts.max(axis=0)
        return ids, counts, out_lo, out_hi


def _centre_grid(mesh: MeshIndex, typical_size: float) -> _CentreGrid:
    """The face-centre grid with cells near half the typical box size (a power of two in
    metres, so calls with similar boxes share one grid), cached on the mesh."""
    size = typical_size if np.isfinite(typical_size) and typical_size > 0 else 1.0
    cell = float(2.0 ** np.round(np.log2(max(size / _CELLS_PER_BOX, 1e-3))))
    grids = mesh.__dict__.setdefault("_centre_grids", {})
    if "extent" not in grids:
        centres = mesh.centres
        grids["extent"] = centres.max(axis=0) - centres.min(axis=0) if len(centres) else 0.0
    while np.prod(np.floor(grids["extent"] / cell) + 1) > _MAX_GRID_CELLS:
        cell *= 2  # the dense cell map must fit in memory
    if cell not in grids:
        grids[cell] = _CentreGrid(mesh.centres, cell)
    return grids[cell]
