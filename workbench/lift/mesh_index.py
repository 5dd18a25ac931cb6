"""A mesh prepared for back-projection, and everything derived from it once.

``MeshIndex`` owns its caches as named attributes (built on first use, kept for the mesh's
life): the per-face vertex extents, the per-class connected components for each gap, the
face-centre grids for each cell size, the frame tables of the frame tuples it was asked
about, and one reusable ray buffer. A MeshIndex serves one scene; the stage
(``lift.backproject``) takes it so that repeated calls (methods, merge thresholds,
benchmarks) share that work.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

import numpy as np

from workbench.lift.components import ComponentParts, component_parts, face_components
from workbench.lift.grid import CentreGrid, grid_cell
from workbench.lift.rays import FrameTable, frame_table
from workbench.render import raycasting_scene

_FRAME_TABLES_KEPT = 4


class MeshIndex:
    """Ray-casting scene, face centres and per-face labels of one triangle mesh.

    vertices (V, 3) float64 metres, faces (F, 3) vertex indices, face_class (F,) class ids
    (-1 none) or None (every face counts for every class)."""

    def __init__(
        self, vertices: np.ndarray, faces: np.ndarray, face_class: np.ndarray | None = None
    ):
        self.vertices = np.asarray(vertices, np.float64)
        self.faces = np.asarray(faces, np.int64)
        self.face_class = None if face_class is None else np.asarray(face_class, np.int64)
        self.centres = self.vertices[self.faces].mean(axis=1)
        self.scene = raycasting_scene(self.vertices, self.faces)
        self._face_extents: tuple[np.ndarray, np.ndarray] | None = None
        self._parts: dict[float, ComponentParts] = {}
        self._grids: dict[float, CentreGrid] = {}
        self._centre_extent: np.ndarray | None = None
        self._frame_tables: list[tuple[tuple, FrameTable]] = []
        self._buffer: np.ndarray | None = None
        self._buffer_lock = threading.Lock()

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) rays -> (t (N,), face id (N,), -1 = miss)."""
        return self.cast_packed(np.concatenate([origins, directions], axis=1).astype(np.float32))

    def cast_packed(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, 6) float32 contiguous rays [origin, direction] -> (t (M,), face id (M,),
        -1 = miss); Open3D reads the buffer in place."""
        import open3d as o3d  # the raycasting scene's own package, loaded with it

        if len(rays) == 0:
            return np.zeros(0, np.float32), np.zeros(0, np.int32)
        answer = self.scene.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays)))
        return answer["t_hit"].numpy(), answer["primitive_ids"].numpy().view(np.int32)

    def components(self, face_ids: np.ndarray, gap: float = 0.0) -> np.ndarray:
        """Connected-component label of each given face (``components.face_components``)."""
        return face_components(self.vertices, self.faces, face_ids, gap)

    def face_vertex_extents(self) -> tuple[np.ndarray, np.ndarray]:
        """(F + 1, 3) min and max of each face's vertices; the last row (NaN) is for misses."""
        if self._face_extents is None:
            corners = self.vertices[self.faces]
            nan = np.full((1, 3), np.nan)
            self._face_extents = (
                np.vstack([corners.min(axis=1), nan]),
                np.vstack([corners.max(axis=1), nan]),
            )
        return self._face_extents

    def component_parts(self, gap: float = 0.0) -> ComponentParts:
        """The per-class connected components (``components.component_parts``), per gap."""
        if gap not in self._parts:
            self._parts[gap] = component_parts(self, gap)
        return self._parts[gap]

    def centre_grid(self, typical_size: float) -> CentreGrid:
        """The face-centre grid for boxes of ``typical_size`` (``grid.grid_cell``)."""
        if self._centre_extent is None:
            c = self.centres
            self._centre_extent = c.max(axis=0) - c.min(axis=0) if len(c) else np.zeros(3)
        cell = grid_cell(typical_size, self._centre_extent)
        if cell not in self._grids:
            self._grids[cell] = CentreGrid(self.centres, cell)
        return self._grids[cell]

    def frame_table(self, frames) -> FrameTable:
        """``rays.frame_table(frames)``, kept for the last few frame tuples (by identity)."""
        frames = tuple(frames)  # a scene's frames are a tuple already: the same object
        for kept, table in self._frame_tables:
            if kept is frames:
                return table
        table = frame_table(frames)
        self._frame_tables = [*self._frame_tables[-(_FRAME_TABLES_KEPT - 1) :], (frames, table)]
        return table

    @contextlib.contextmanager
    def ray_buffer(self) -> Iterator[tuple[np.ndarray | None, callable]]:
        """The reusable ray buffer, for one caller at a time: yields (buffer or None, keep),
        where ``keep(rays)`` stores a larger buffer for the next call. A second thread gets
        None (and allocates its own) instead of waiting."""
        own = self._buffer_lock.acquire(blocking=False)
        try:

            def keep(rays: np.ndarray) -> None:
                if own and (self._buffer is None or rays.base is not self._buffer):
                    self._buffer = rays.reshape(-1)

            yield (self._buffer if own else None), keep
        finally:
            if own:
                self._buffer_lock.release()
