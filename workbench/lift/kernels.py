"""Compiled per-detection loops of the back-projection (numba), parallel over detections.

Each detection's rays form one contiguous block, so every loop below writes only its own
detection's outputs: results do not depend on the number of threads. numpy versions of the
same rules (``lift.rays.lattice_pixels``, ``lift.rays.detection_pixels``) define them and
the tests check these loops against independent per-detection computations.

Written with numba because numpy needs several full passes over all rays (and a Python
loop over frames) for what is here one pass: that was 35-45 % on top of the ray cast.
"""

from __future__ import annotations

import os
import threading

import numba as nb
import numpy as np

# OpenMP's worker threads spin after a parallel loop and took the cores from Embree's ray
# casting (casts measured 5-10 % slower right after); TBB here is too old for numba. The
# workqueue layer sleeps, but must not be entered by two threads at once: ``run`` locks.
if "NUMBA_THREADING_LAYER" not in os.environ:
    nb.config.THREADING_LAYER = "workqueue"
_LOCK = threading.Lock()


def run(kernel, *args):
    """Call a parallel kernel, one caller thread at a time."""
    with _LOCK:
        return kernel(*args)


@nb.njit(parallel=True, cache=True)
def grid_rays(first, n_xy, spacing, counts, starts, frame_of, lift, table, width, rays):
    """Fill ``rays`` (M, 6) float32 for the grid of every detection.

    Args:
        first, n_xy, spacing, counts: the grids (``lift.rays.lattice_layout``).
        starts: (N,) first ray of each detection; frame_of: (N,) frame index.
        lift: (F, 3, 6) float32, [x, y, 1] @ lift[f] = [origin, direction] in the world.
        table: (H * W, 2) float32 camera-frame x, y of the pixel centres' rays (z = 1).
    """
    for i in nb.prange(len(starts)):
        if counts[i] == 0:
            continue
        k = starts[i]
        f = frame_of[i]
        s = spacing[i]
        # z = 1: the origin is row 2 of the lift, and row 2 adds to the direction as is.
        o0, o1, o2 = lift[f, 2, 0], lift[f, 2, 1], lift[f, 2, 2]
        for row in range(n_xy[i, 1]):
            v = first[i, 1] + row * s
            for col in range(n_xy[i, 0]):
                p = v * width + first[i, 0] + col * s
                x, y = table[p, 0], table[p, 1]
                rays[k, 0], rays[k, 1], rays[k, 2] = o0, o1, o2
                for j in range(3, 6):
                    rays[k, j] = x * lift[f, 0, j] + y * lift[f, 1, j] + lift[f, 2, j]
                k += 1


@nb.njit(parallel=True, cache=True)
def direction_rays(directions, starts, counts, frame_of, lift, rays):
    """Fill ``rays`` from given (M, 3) camera-frame directions (x, y, 1), block by block."""
    for i in nb.prange(len(starts)):
        f = frame_of[i]
        for k in range(starts[i], starts[i] + counts[i]):
            x, y, z = directions[k, 0], directions[k, 1], directions[k, 2]
            for j in range(6):
                rays[k, j] = x * lift[f, 0, j] + y * lift[f, 1, j] + z * lift[f, 2, j]


@nb.njit(parallel=True, cache=True)
def hit_extents(rays, t, face, starts, counts, lo, hi, n_hits):
    """Per detection: the number of rays that hit and the min / max of their hit points
    origin + t * direction (in float64); lo / hi stay NaN without hits.

    A detection's rays share one origin, and rounding is monotonic, so origin + min(t * d)
    equals min(origin + t * d) exactly; float32 t * d is exact in float64."""
    for i in nb.prange(len(starts)):
        c = 0
        l0 = l1 = l2 = np.inf
        h0 = h1 = h2 = -np.inf
        for k in range(starts[i], starts[i] + counts[i]):
            hit = face[k] >= 0
            c += hit
            tk = np.float64(t[k]) if hit else 0.0
            x = tk * np.float64(rays[k, 3])
            y = tk * np.float64(rays[k, 4])
            z = tk * np.float64(rays[k, 5])
            if hit:
                l0, l1, l2 = min(l0, x), min(l1, y), min(l2, z)
                h0, h1, h2 = max(h0, x), max(h1, y), max(h2, z)
        n_hits[i] = c
        if c > 0:
            a = starts[i]
            o0, o1, o2 = np.float64(rays[a, 0]), np.float64(rays[a, 1]), np.float64(rays[a, 2])
            lo[i, 0], lo[i, 1], lo[i, 2] = o0 + l0, o1 + l1, o2 + l2
            hi[i, 0], hi[i, 1], hi[i, 2] = o0 + h0, o1 + h1, o2 + h2


@nb.njit(parallel=True, cache=True)
def hit_counts(face, starts, counts, n_hits):
    """Per detection (a block of ``counts`` rays from ``starts``), how many of its rays hit a face
    (face id >= 0), into ``n_hits``."""
    for i in nb.prange(len(starts)):
        c = 0
        for k in range(starts[i], starts[i] + counts[i]):
            if face[k] >= 0:
                c += 1
        n_hits[i] = c


@nb.njit(cache=True)
def _block_vote(face, start, n, of_face, face_class, cls, capacity):
    """The most-hit component of class ``cls`` among rays start..start+n (ties: lowest id),
    -1 for none, whether more than ``capacity`` distinct components were hit, and the
    number of rays that hit anything."""
    ids = np.empty(capacity, np.int32)
    tally = np.empty(capacity, np.int64)
    m = 0
    hits = 0
    last = -1
    last_slot = -1
    for k in range(start, start + n):
        fk = face[k]
        if fk < 0:
            continue
        hits += 1
        if face_class[fk] != cls:
            continue
        c = of_face[fk]
        if c == last:  # neighbouring rays mostly hit the same component
            tally[last_slot] += 1
            continue
        slot = -1
        for j in range(m):
            if ids[j] == c:
                slot = j
                break
        if slot < 0:
            if m == capacity:
                return -1, True, hits
            slot = m
            ids[m] = c
            tally[m] = 0
            m += 1
        tally[slot] += 1
        last, last_slot = c, slot
    winner = -1
    most = 0
    for j in range(m):
        if tally[j] > most or (tally[j] == most and ids[j] < winner):
            winner, most = ids[j], tally[j]
    return winner, False, hits


@nb.njit(parallel=True, cache=True)
def vote_components(face, starts, counts, of_face, face_class, det_class, best, n_hits):
    """Per detection, the component of its class that its rays hit most (ties: the lowest
    id), or -1, and the number of its rays that hit anything. ``of_face``: (F,) int32
    component of each face (-1 none); ``face_class``: (F,) int32 class of that component
    (-3 none)."""
    for i in nb.prange(len(starts)):
        winner, overflow, hits = _block_vote(
            face, starts[i], counts[i], of_face, face_class, det_class[i], 32
        )
        if overflow:  # many distinct components: room for one per ray
            winner, overflow, hits = _block_vote(
                face, starts[i], counts[i], of_face, face_class, det_class[i],
                max(counts[i], 1),
            )  # fmt: skip
        best[i] = winner
        n_hits[i] = hits


@nb.njit(cache=True)
def _cell_range(i, lo, hi, origin, cell, dims, first, last):
    """The grid cells box i overlaps, into first / last (3,); False when it misses the grid."""
    for a in range(3):
        f = np.floor((lo[i, a] - origin[a]) / cell)
        g = np.floor((hi[i, a] - origin[a]) / cell)
        if g < 0 or f > dims[a] - 1:
            return False
        first[a] = max(np.int64(f), 0)
        last[a] = min(np.int64(g), dims[a] - 1)
    return True


@nb.njit(parallel=True, cache=True)
def face_capacity(lo, hi, origin, cell, dims, slot, starts, ends, capacity):
    """Per box, the number of faces in the cells it overlaps: an upper bound of its count
    (rows of lo that are NaN, or flagged by a capacity of -1 on entry, get 0)."""
    for i in nb.prange(len(lo)):
        if capacity[i] < 0 or np.isnan(lo[i, 0]):
            capacity[i] = 0
            continue
        first = np.empty(3, np.int64)
        last = np.empty(3, np.int64)
        total = 0
        if _cell_range(i, lo, hi, origin, cell, dims, first, last):
            for ix in range(first[0], last[0] + 1):
                for iy in range(first[1], last[1] + 1):
                    for iz in range(first[2], last[2] + 1):
                        c = slot[(ix * dims[1] + iy) * dims[2] + iz]
                        if c >= 0:
                            total += ends[c] - starts[c]
        capacity[i] = total


@nb.njit(parallel=True, cache=True)
def faces_in_boxes(lo, hi, origin, cell, dims, slot, starts, ends, centres, cell_min, cell_max,
                   order, offsets, capacity, out, counts, out_lo, out_hi):  # fmt: skip
    """The face-in-box queries in one pass: box i's faces whose centres lie in
    [lo[i], hi[i]] go to out[offsets[i]:] (at most ``capacity[i]``, from ``face_capacity``),
    with their count and the min / max of their centres (NaN when none).

    ``slot``: (cells,) index of each grid cell in starts / ends / cell_min / cell_max, -1
    for empty cells. Cells whose centres all lie inside the box are copied whole, with their
    stored bounds; the centres of the other cells are tested without branches: each
    candidate is written at the next free slot (the box's last slot once all are taken) and
    the count advances only when it is inside; the last slot is restored at the end."""
    for i in nb.prange(len(lo)):
        if capacity[i] == 0:
            continue
        first = np.empty(3, np.int64)
        last = np.empty(3, np.int64)
        if not _cell_range(i, lo, hi, origin, cell, dims, first, last):
            continue
        at = offsets[i]
        full = capacity[i] - 1
        l0, l1, l2 = lo[i, 0], lo[i, 1], lo[i, 2]
        h0, h1, h2 = hi[i, 0], hi[i, 1], hi[i, 2]
        b0 = b1 = b2 = np.inf
        e0 = e1 = e2 = -np.inf
        n = 0
        last_id = np.int64(-1)
        for ix in range(first[0], last[0] + 1):
            for iy in range(first[1], last[1] + 1):
                for iz in range(first[2], last[2] + 1):
                    c = slot[(ix * dims[1] + iy) * dims[2] + iz]
                    if c < 0:
                        continue
                    interior = (
                        (cell_min[c, 0] >= l0) & (cell_max[c, 0] <= h0)
                        & (cell_min[c, 1] >= l1) & (cell_max[c, 1] <= h1)
                        & (cell_min[c, 2] >= l2) & (cell_max[c, 2] <= h2)
                    )  # fmt: skip
                    if interior:
                        for k in range(starts[c], ends[c]):
                            out[at + n + k - starts[c]] = order[k]
                        n += ends[c] - starts[c]
                        last_id = order[ends[c] - 1]
                        b0, b1, b2 = (
                            min(b0, cell_min[c, 0]),
                            min(b1, cell_min[c, 1]),
                            min(b2, cell_min[c, 2]),
                        )
                        e0, e1, e2 = (
                            max(e0, cell_max[c, 0]),
                            max(e1, cell_max[c, 1]),
                            max(e2, cell_max[c, 2]),
                        )
                        continue
                    for k in range(starts[c], ends[c]):
                        x, y, z = centres[k, 0], centres[k, 1], centres[k, 2]
                        inside = (
                            (x >= l0) & (x <= h0) & (y >= l1) & (y <= h1) & (z >= l2) & (z <= h2)
                        )
                        out[at + min(n, full)] = order[k]
                        last_id = order[k] if inside else last_id
                        n += inside
                        b0 = min(b0, x if inside else np.inf)
                        b1 = min(b1, y if inside else np.inf)
                        b2 = min(b2, z if inside else np.inf)
                        e0 = max(e0, x if inside else -np.inf)
                        e1 = max(e1, y if inside else -np.inf)
                        e2 = max(e2, z if inside else -np.inf)
        counts[i] = n
        if n > 0:
            out[at + n - 1] = last_id
            out_lo[i, 0], out_lo[i, 1], out_lo[i, 2] = b0, b1, b2
            out_hi[i, 0], out_hi[i, 1], out_hi[i, 2] = e0, e1, e2


@nb.njit(cache=True)
def _root(parent, j):
    while parent[j] != j:
        parent[j] = parent[parent[j]]
        j = parent[j]
    return j


@nb.njit(cache=True)
def class_components_in_boxes(
    vertices, faces, face_class, has_class, det_class, flat, offsets, counts, hit_face,
    ray_starts, ray_counts, largest, chosen, n_faces, lo, hi,
):  # fmt: skip
    """For each detection i, of its candidate faces ``flat[offsets[i]:][:counts[i]]`` (sorted
    here in place), those of class ``det_class[i]`` (every one when not ``has_class``) joined
    over shared vertices (union-find); one component is kept: the largest (``largest``) or
    the one most of the detection's hit faces fall in (none when no hit falls in any);
    ties go to the component with the lowest face id. Marks its faces in ``chosen`` (the
    layout of ``flat``) and writes their count and the min / max of their vertices.
    Sequential: two scratch maps over all vertices and faces are reused, reset per box."""
    owner = np.full(len(vertices), -1, np.int64)
    local_of = np.full(len(faces), -1, np.int64)
    for i in range(len(offsets)):
        a, k = offsets[i], counts[i]
        if k == 0:
            continue
        flat[a : a + k] = np.sort(flat[a : a + k])
        members = np.empty(k, np.int64)
        m = 0
        for j in range(k):
            f = flat[a + j]
            if not has_class or face_class[f] == det_class[i]:
                members[m] = j
                m += 1
        if m == 0:
            continue
        parent = np.arange(m)
        for q in range(m):
            f = flat[a + members[q]]
            for c in range(3):
                v = faces[f, c]
                if owner[v] < 0:
                    owner[v] = q
                else:
                    r1, r2 = _root(parent, q), _root(parent, owner[v])
                    if r1 != r2:
                        parent[max(r1, r2)] = min(r1, r2)
        score = np.zeros(m, np.int64)
        if largest:
            for q in range(m):
                score[_root(parent, q)] += 1
        else:
            for q in range(m):
                local_of[flat[a + members[q]]] = q
            for r in range(ray_starts[i], ray_starts[i] + ray_counts[i]):
                f = hit_face[r]
                if f >= 0 and local_of[f] >= 0:
                    score[_root(parent, local_of[f])] += 1
            for q in range(m):
                local_of[flat[a + members[q]]] = -1
        for q in range(m):
            f = flat[a + members[q]]
            for c in range(3):
                owner[faces[f, c]] = -1
        best, best_score = -1, 0
        for q in range(m):  # roots in order of their lowest face: ties go to the first
            r = _root(parent, q)
            if r == q and score[r] > best_score:
                best, best_score = r, score[r]
        if best < 0:
            continue
        for d in range(3):
            lo[i, d], hi[i, d] = np.inf, -np.inf
        for q in range(m):
            if _root(parent, q) == best:
                chosen[a + members[q]] = True
                n_faces[i] += 1
                f = flat[a + members[q]]
                for c in range(3):
                    for d in range(3):
                        x = vertices[faces[f, c], d]
                        lo[i, d] = min(lo[i, d], x)
                        hi[i, d] = max(hi[i, d], x)
