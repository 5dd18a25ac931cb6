"""Compiled assignment for ``fuse._sequence_kernel`` (numba): ``hungarian`` is the shortest
augmenting path algorithm that ``scipy.optimize.linear_sum_assignment`` solves
(Jonker-Volgenant / Crouse), and ``assign_max`` is ``association.assign_max_iou`` (the
maximum-weight assignment solved per connected component of the candidate pairs, the
components found by union-find). scipy's solver cannot be called from compiled code, hence
these.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def hungarian(cost):  # pragma: no cover - compiled
    """The least-cost assignment of a dense (n, m) cost matrix, every row of the smaller
    side assigned (``linear_sum_assignment``): (n,) the column of each row, -1 if none."""
    n, m = cost.shape
    transposed = n > m
    c = cost.T.copy() if transposed else cost
    rows, cols = c.shape
    # Shortest augmenting paths with potentials (u rows, v columns), 1-based as in Kuhn's
    # formulation: p[j] is the row on column j, way[j] the column before j on the path.
    u, v = np.zeros(rows + 1), np.zeros(cols + 1)
    p, way = np.zeros(cols + 1, np.int64), np.zeros(cols + 1, np.int64)
    for i in range(1, rows + 1):
        p[0] = i
        j0 = 0
        low = np.full(cols + 1, np.inf)
        used = np.zeros(cols + 1, np.bool_)
        while True:
            used[j0] = True
            i0, delta, j1 = p[j0], np.inf, 0
            for j in range(1, cols + 1):
                if not used[j]:
                    reduced = c[i0 - 1, j - 1] - u[i0] - v[j]
                    if reduced < low[j]:
                        low[j], way[j] = reduced, j0
                    if low[j] < delta:
                        delta, j1 = low[j], j
            for j in range(cols + 1):
                if used[j]:
                    u[p[j]] += delta
                    v[j] -= delta
                else:
                    low[j] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
    out = np.full(n, -1, np.int64)
    for j in range(1, cols + 1):
        if p[j]:
            if transposed:
                out[j - 1] = p[j] - 1
            else:
                out[p[j] - 1] = j - 1
    return out


@nb.njit(cache=True)
def _root(parent, a):  # pragma: no cover - compiled
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@nb.njit(cache=True)
def assign_max(n_a, n_b, i, j, w):  # pragma: no cover - compiled
    """``association.assign_max_iou`` on pairs (i, j) of weight w > 0 (the rest weigh 0):
    the one-to-one assignment maximising the summed weight, solved per connected component
    of the pairs. Returns (n_a,) the index of each a's matched pair (-1: none)."""
    n_pairs = i.shape[0]
    chosen = np.full(n_a, -1, np.int64)
    parent = np.arange(n_a + n_b)
    for k in range(n_pairs):
        ra, rb = _root(parent, i[k]), _root(parent, n_a + j[k])
        if ra != rb:
            parent[ra] = rb
    # The pairs grouped by component (a counting sort on the component's root).
    start = np.zeros(n_a + n_b + 1, np.int64)
    root = np.empty(n_pairs, np.int64)
    for k in range(n_pairs):
        root[k] = _root(parent, i[k])
        start[root[k] + 1] += 1
    for r in range(n_a + n_b):
        start[r + 1] += start[r]
    fill = start[:-1].copy()
    grouped = np.empty(n_pairs, np.int64)
    for k in range(n_pairs):
        grouped[fill[root[k]]] = k
        fill[root[k]] += 1
    row_of, col_of = np.full(n_a, -1, np.int64), np.full(n_b, -1, np.int64)
    for r in range(n_a + n_b):
        members = grouped[start[r] : start[r + 1]]
        if members.shape[0] == 1:
            chosen[i[members[0]]] = members[0]
        elif members.shape[0] > 1:
            rows, cols = np.empty(members.shape[0], np.int64), np.empty(members.shape[0], np.int64)
            n_rows, n_cols = 0, 0
            for k in members:  # local row and column numbers, in order of appearance
                if row_of[i[k]] < 0:
                    row_of[i[k]], rows[n_rows] = n_rows, i[k]
                    n_rows += 1
                if col_of[j[k]] < 0:
                    col_of[j[k]], cols[n_cols] = n_cols, j[k]
                    n_cols += 1
            cost = np.zeros((n_rows, n_cols))
            pair = np.full((n_rows, n_cols), -1, np.int64)
            for k in members:
                cost[row_of[i[k]], col_of[j[k]]], pair[row_of[i[k]], col_of[j[k]]] = -w[k], k
            assigned = hungarian(cost)
            for q in range(n_rows):
                col = assigned[q]
                if col >= 0 and pair[q, col] >= 0:
                    chosen[rows[q]] = pair[q, col]
            for q in range(n_rows):
                row_of[rows[q]] = -1
            for q in range(n_cols):
                col_of[cols[q]] = -1
    return chosen
