"""Back-projection of 2D detections onto a mesh by ray casting (the coral paper, 3.4-4).

Each detection's pixels become world rays (``lift.rays``), all detections of a scene are
cast in one Open3D call, and a box (axis-aligned in the world, the paper's min / max of
x, y, z) is built from the hits by the method's box step (``lift.config.METHODS``):

- ``core``: the rays of the 2D box's 4 corners, the extents of their hits: the paper's
  mapped box;
- ``faces``: the mesh faces whose centres lie inside the mapped box, min / max of those
  centres (the paper's first refinement);
- ``faces_cc``: of the faces inside the mapped box, those labelled with the detection's
  class (the scene's per-face labels, e.g. a segmenter's), split into connected components
  over shared vertices; the largest component's vertices give the box (the second
  refinement);
- ``dense``, ``dense_faces``, ``dense_faces_cc``: the same steps from the dense box of a
  grid of rays inside the 2D box (its hit points' extents, ``dense_extent="hits"``, or its
  faces' vertices', ``"faces"``); ``dense_faces_cc`` keeps the component the rays hit most;
- ``faces_cc_whole``: the whole connected component of the detection's class that the grid
  rays hit most, wherever it reaches, so a view that sees part of an object yields all of
  it (and of any same-class neighbour it touches).

Rays that miss the mesh are counted per detection (``n_miss``), never dropped silently;
every detection without a box says why (``status``). The per-detection loops (extents,
votes, face-in-box queries, the class components inside each box) are numba kernels
(``lift.kernels``) over the detection-ordered ray blocks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from workbench.detection_table import check_detections
from workbench.lift import kernels
from workbench.lift.components import NO_FACES
from workbench.lift.config import METHOD_NAMES, STATUS, LiftConfig
from workbench.lift.mesh_index import MeshIndex
from workbench.lift.rays import DetectionRays, detection_rays

_STATUS_TYPE = pd.CategoricalDtype(STATUS)
_METHOD_TYPES = {m: pd.CategoricalDtype([m]) for m in METHOD_NAMES}


def backproject(
    scene,
    detections: pd.DataFrame,
    mesh: MeshIndex,
    config: LiftConfig,
    class_ids: dict[str, int] | None = None,
) -> tuple[pd.DataFrame, dict]:
    """Per-view 3D boxes for every detection, and ray statistics.

    Args:
        scene: the Scene whose frames the detections refer to (``frame_id``).
        detections: (N rows) det_id, frame_id, class, score, x1, y1, x2, y2 (pixels).
        mesh: the scene's mesh prepared once (``MeshIndex``).
        class_ids: class name -> id of the mesh's face labels (default: scene.classes).
    Returns:
        a table with det_id, frame_id, class, score, method, the box (centre cx, cy, cz and
        size sx, sy, sz in metres; R is the identity), n_rays, n_hits, n_miss,
        n_unprojectable, n_faces, the faces used (``faces``, for the merge step) and
        ``status``: ``ok``, or why there is no box (``no_frame``, ``no_rays`` (box outside
        the image), ``no_hits``, ``too_few_hits``, ``unknown_class``,
        ``no_class_component_hit``, ``no_faces_in_box``; see ``STATUS``); and the ray
        statistics (counts, status counts).
    """
    arrays = check_detections(detections)
    class_ids = class_ids or {name: k for k, name in enumerate(scene.classes)}
    with mesh.ray_buffer() as (buffer, keep):
        batch = detection_rays(arrays, scene.frames, config, buffer, mesh.frame_table(scene.frames))
        keep(batch.rays)
        return _boxes_of_rays(detections, arrays, mesh, config, class_ids, batch)


@dataclass
class _Hits:
    """What the box steps share: the cast rays of all detections, in ray order."""

    batch: DetectionRays
    t: np.ndarray  # (M,) hit distance
    face: np.ndarray  # (M,) face hit, -1 miss
    starts: np.ndarray  # (N,) first ray of each detection
    det_class: np.ndarray  # (N,) class id (the class methods), -2 unknown
    mesh: MeshIndex
    config: LiftConfig

    @property
    def counts(self) -> np.ndarray:
        return self.batch.counts


@dataclass
class _Boxes:
    """A box step's answer, in ray order: extents (NaN: no box), hits, faces used."""

    lo: np.ndarray  # (N, 3)
    hi: np.ndarray  # (N, 3)
    n_hits: np.ndarray  # (N,)
    n_faces: np.ndarray  # (N,)
    used: list  # N arrays of face ids


def _boxes_from_hits(h: _Hits) -> _Boxes:
    """core / dense: min / max of the hit points, or of the vertices of the faces hit."""
    n = len(h.counts)
    n_hits = np.zeros(n, np.int64)
    lo = np.full((n, 3), np.nan)
    hi = np.full((n, 3), np.nan)
    if h.config.spec.rays == "grid" and h.config.dense_extent == "faces":
        kernels.run(kernels.hit_counts, h.face, h.starts, h.counts, n_hits)
        has = n_hits >= max(h.config.min_hits, 1)
        nonempty = h.counts > 0
        cut = h.starts[nonempty]
        face_lo, face_hi = h.mesh.face_vertex_extents()
        if len(cut):  # fmin / fmax skip the NaN rows of rays that missed
            lo[nonempty] = np.fmin.reduceat(np.take(face_lo, h.face, axis=0), cut, axis=0)
            hi[nonempty] = np.fmax.reduceat(np.take(face_hi, h.face, axis=0), cut, axis=0)
    else:
        rays = h.batch.rays
        kernels.run(kernels.hit_extents, rays, h.t, h.face, h.starts, h.counts, lo, hi, n_hits)
        has = n_hits >= max(h.config.min_hits, 1)
    lo[~has] = hi[~has] = np.nan
    return _Boxes(lo, hi, n_hits, np.zeros(n, np.int64), [NO_FACES] * n)


def hit_slack(mesh: MeshIndex) -> float:
    """How far outside a box of hit points a face centre may lie and still count as inside
    it: Embree's hits are float32, a few ulps off their face's plane at the mesh's scale (a
    mapped box on a flat floor is flat: its hits and the floor's centres differ by that)."""
    extent = np.ptp(mesh.vertices, axis=0).max() if len(mesh.vertices) else 1.0
    return float(8 * np.finfo(np.float32).eps * max(extent, 1.0))


def _boxes_from_faces_in_box(h: _Hits) -> _Boxes:
    """faces: the faces whose centres lie inside the hit box, min / max of those centres."""
    boxes = _boxes_from_hits(h)
    lo, hi = boxes.lo, boxes.hi
    has = boxes.n_hits >= max(h.config.min_hits, 1)
    grid = h.mesh.centre_grid(np.nanmedian(hi - lo) if has.any() else 1.0)
    inside, n_inside, lo_in, hi_in = grid.query_many(lo, hi, hit_slack(h.mesh))
    return _Boxes(lo_in, hi_in, boxes.n_hits, n_inside, inside)


def _whole_class_components(h: _Hits) -> _Boxes:
    """faces_cc_whole: the connected component of the detection's class its rays hit most,
    whole."""
    config, mesh = h.config, h.mesh
    n = len(h.counts)
    parts = mesh.component_parts(config.component_gap)
    best, n_hits = vote_components(mesh, h.face, h.counts, h.det_class, config.component_gap)
    best[n_hits < max(config.min_hits, 1)] = -1
    chosen = best >= 0
    lo = np.full((n, 3), np.nan)
    hi = np.full((n, 3), np.nan)
    n_faces = np.zeros(n, np.int64)
    lo[chosen] = parts.lo[best[chosen]]
    hi[chosen] = parts.hi[best[chosen]]
    n_faces[chosen] = parts.size[best[chosen]]
    return _Boxes(lo, hi, n_hits, n_faces, parts.member_array[best])  # -1: no faces


def _class_components_in_box(h: _Hits) -> _Boxes:
    """faces_cc / dense_faces_cc: of the faces inside the hit box, the detection's class,
    one connected component (``Method.component``), min / max of its vertices."""
    config, mesh = h.config, h.mesh
    n = len(h.counts)
    boxes = _boxes_from_hits(h)
    has = boxes.n_hits >= max(config.min_hits, 1)
    grid = mesh.centre_grid(np.nanmedian(boxes.hi - boxes.lo) if has.any() else 1.0)
    inside, n_inside, _, _ = grid.query_many(boxes.lo, boxes.hi, hit_slack(mesh))
    lo = np.full((n, 3), np.nan)
    hi = np.full((n, 3), np.nan)
    used = [NO_FACES] * n
    n_faces = np.zeros(n, np.int64)
    largest = config.spec.component == "largest"
    if config.component_gap == 0:  # shared vertices only: one compiled pass over all boxes
        flat = np.concatenate(inside) if n else NO_FACES.copy()
        offsets = np.cumsum(n_inside) - n_inside
        chosen = np.zeros(len(flat), bool)
        has_class = mesh.face_class is not None
        face_class = mesh.face_class if has_class else np.zeros(0, np.int64)
        kernels.class_components_in_boxes(
            mesh.vertices, mesh.faces, face_class, has_class, h.det_class, flat, offsets,
            n_inside, h.face, h.starts, h.counts, largest, chosen, n_faces, lo, hi,
        )  # fmt: skip
        for i in np.flatnonzero(n_faces).tolist():
            a = offsets[i]
            used[i] = flat[a : a + n_inside[i]][chosen[a : a + n_inside[i]]]
        lo[n_faces == 0] = hi[n_faces == 0] = np.nan
        return _Boxes(lo, hi, boxes.n_hits, n_faces, used)
    for i in np.flatnonzero(n_inside).tolist():
        a = h.starts[i]
        chosen = _best_component(
            mesh, np.sort(inside[i]), None if largest else h.face[a : a + h.counts[i]],
            h.det_class[i], config.component_gap,
        )  # fmt: skip
        if len(chosen):
            pts = mesh.vertices[mesh.faces[chosen]].reshape(-1, 3)
            used[i], n_faces[i] = chosen, len(chosen)
            lo[i], hi[i] = pts.min(axis=0), pts.max(axis=0)
    return _Boxes(lo, hi, boxes.n_hits, n_faces, used)


def vote_components(
    mesh: MeshIndex,
    face: np.ndarray,
    counts: np.ndarray,
    det_class: np.ndarray,
    gap: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """For each detection (a block of ``counts`` rays hitting (M,) ``face``, -1 miss), the
    component (``MeshIndex.component_parts(gap)``) of its class ``det_class`` (N,) that its
    rays hit most (ties: the lowest component id; -1 where none is hit), and the number of
    its rays that hit anything: two (N,) int64 arrays."""
    parts = mesh.component_parts(gap)
    starts = np.cumsum(counts) - counts
    best = np.full(len(counts), -1, np.int64)
    n_hits = np.zeros(len(counts), np.int64)
    kernels.run(
        kernels.vote_components,
        np.asarray(face, np.int32), starts, np.asarray(counts, np.int64), parts.of_face32,
        parts.face_class32, np.asarray(det_class, np.int32), best, n_hits,
    )  # fmt: skip
    return best, n_hits


# The box step of each kind of method (``Method.boxes``).
BOX_STEPS = {
    "hits": _boxes_from_hits,
    "faces_in_box": _boxes_from_faces_in_box,
    "class_faces_in_box": _class_components_in_box,
    "class_component": _whole_class_components,
}


def _boxes_of_rays(detections, arrays, mesh, config, class_ids, batch):
    """backproject, from the detections' rays on."""
    spec = config.spec
    n_det = len(arrays.det_id)
    t, face = mesh.cast_packed(batch.rays)
    counts = batch.counts
    if spec.uses_classes:
        det_class = _detection_class_ids(detections, batch.order, class_ids, mesh)
    else:  # classes matter only to the class methods; the others take every face
        det_class = np.zeros(len(counts), np.int64)
    hits = _Hits(batch, t, face, np.cumsum(counts) - counts, det_class, mesh, config)
    boxes = BOX_STEPS[spec.boxes](hits)
    # Back from ray order to the detections' order.
    order = batch.order
    n_rays_all = np.zeros(n_det, np.int64)
    n_hits_all = np.zeros(n_det, np.int64)
    n_unproj_all = np.zeros(n_det, np.int64)
    lo_all = np.full((n_det, 3), np.nan)
    hi_all = np.full((n_det, 3), np.nan)
    n_faces_all = np.zeros(n_det, np.int64)
    n_rays_all[order] = counts + batch.n_unprojectable
    n_hits_all[order] = boxes.n_hits
    n_unproj_all[order] = batch.n_unprojectable
    lo_all[order], hi_all[order] = boxes.lo, boxes.hi
    n_faces_all[order] = boxes.n_faces
    used_all = np.empty(n_det, dtype=object)
    used_all[:] = [NO_FACES] * n_det
    if spec.keeps_faces:
        used_in_order = np.empty(len(boxes.used), dtype=object)
        used_in_order[:] = boxes.used
        used_all[order] = used_in_order
    centre, size = (lo_all + hi_all) / 2, hi_all - lo_all
    status = _box_status(batch, boxes.n_hits, boxes.lo, config, det_class, n_det)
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


def _box_status(batch, n_hits, lo, config, det_class, n_det) -> np.ndarray:
    """Why each detection has (``ok``) or lacks a box, in the detections' order: (N,)
    indices into ``STATUS``."""
    code = {name: k for k, name in enumerate(STATUS)}
    status = np.full(n_det, code["no_frame"], np.int64)  # unknown or invalid frame
    total = batch.counts + batch.n_unprojectable
    boxed = np.isfinite(lo[:, 0])
    reason = np.select(
        [total == 0, n_hits == 0, n_hits < config.min_hits, boxed],
        [code["no_rays"], code["no_hits"], code["too_few_hits"], code["ok"]],
        code[config.spec.no_box],
    )
    if config.spec.uses_classes:
        reason[(det_class == -2) & ~boxed] = code["unknown_class"]
    status[batch.order] = reason
    return status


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


def _best_component(
    mesh: MeshIndex,
    candidate_faces: np.ndarray,
    hit_faces: np.ndarray | None,
    class_id: int,
    gap: float = 0.0,
) -> np.ndarray:
    """Of ``candidate_faces``, those of ``class_id`` in the connected component that most of
    ``hit_faces`` fall in (empty when none does), or with ``hit_faces`` None the component
    with the most faces (ties: the one with the lowest face id)."""
    if mesh.face_class is not None:
        candidate_faces = candidate_faces[mesh.face_class[candidate_faces] == class_id]
    if len(candidate_faces) == 0:
        return candidate_faces
    labels = mesh.components(candidate_faces, gap)
    if hit_faces is None:  # candidate_faces are sorted: the first of the largest has the lowest id
        sizes = np.bincount(labels)
        return candidate_faces[labels == labels[np.argmax(sizes[labels] == sizes.max())]]
    position = {int(f): k for k, f in enumerate(candidate_faces)}
    votes = np.zeros(labels.max() + 1, np.int64)
    for f in hit_faces:
        k = position.get(int(f))
        if k is not None:
            votes[labels[k]] += 1
    if votes.max() == 0:
        return np.zeros(0, np.int64)
    return candidate_faces[labels == int(np.argmax(votes))]
