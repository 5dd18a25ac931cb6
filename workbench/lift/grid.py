"""Face centres in a uniform grid of cubic cells: which faces lie inside each of many boxes
(the ``faces`` and class-in-box methods), one numba pass over all boxes.

Written by hand because the queries run per detection inside the stage's time budget
(about 4 ms for 1.3 million face ids on the reef scene); scipy's cKDTree answers balls, not
boxes, and Open3D has no batched box query over points.
"""

from __future__ import annotations

import numpy as np

from workbench.lift import kernels
from workbench.lift.components import NO_FACES

_CELLS_PER_BOX = 2  # grid cells per typical box side
_MAX_GRID_CELLS = 2**24  # 64 MB of cell map


class CentreGrid:
    """Face centres bucketed in a uniform grid of cubic cells: a box query visits the cells
    it overlaps instead of all faces."""

    def __init__(self, centres: np.ndarray, cell: float):
        self.centres, self.cell = centres, cell
        self.origin = centres.min(axis=0) if len(centres) else np.zeros(3)
        cells = np.floor((centres - self.origin) / cell).astype(np.int64)
        self.dims = cells.max(axis=0) + 1 if len(centres) else np.ones(3, np.int64)
        if np.prod(self.dims.astype(np.float64)) > _MAX_GRID_CELLS:
            raise ValueError(f"CentreGrid: cell {cell} gives {self.dims} cells, too many")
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
        n = len(lo)
        lo = np.ascontiguousarray(lo, np.float64) - slack
        hi = np.ascontiguousarray(hi, np.float64) + slack
        counts = np.zeros(n, np.int64)
        out_lo = np.full((n, 3), np.nan)
        out_hi = np.full((n, 3), np.nan)
        if n == 0 or len(self.keys) == 0:
            return [NO_FACES] * n, counts, out_lo, out_hi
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


def grid_cell(typical_size: float, extent) -> float:
    """The cell size for boxes of ``typical_size``: near half of it, a power of two in metres
    (so calls with similar boxes share one grid), doubled until the dense cell map of a
    mesh of ``extent`` (3,) fits in memory."""
    size = typical_size if np.isfinite(typical_size) and typical_size > 0 else 1.0
    cell = float(2.0 ** np.round(np.log2(max(size / _CELLS_PER_BOX, 1e-3))))
    while np.prod(np.floor(extent / cell) + 1) > _MAX_GRID_CELLS:
        cell *= 2  # the dense cell map must fit in memory
    return cell
