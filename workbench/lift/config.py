"""Back-projection settings: the methods as a table, the config dataclass, the statuses.

Each method of the coral paper (3.4-4) is one row of ``METHODS``: which rays it casts and
how it turns their hits into a box. The stage (``lift.backproject``) reads these fields
instead of comparing method names.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Method:
    """How one back-projection method works.

    rays: "corners" (the 2D box's 4 sub-pixel corners, undistorted exactly: the paper's
        mapped box) or "grid" (a lattice of pixel centres inside the box,
        ``lift.rays.lattice_pixels``).
    boxes: "hits" (min / max of the hit points, or of the faces hit), "faces_in_box" (the
        faces whose centres lie inside that box), "class_faces_in_box" (of those, the faces
        of the detection's class, split into connected components, one component kept) or
        "class_component" (the whole connected component of the detection's class that the
        rays hit most, wherever it reaches).
    keeps_faces: per-view boxes list the faces they use (the merge refits from them).
    no_box: the status of a detection whose rays hit but give no box.
    component: which component "class_faces_in_box" keeps: "largest" (most faces; corner
        rays rarely land on the object, so they cannot vote) or "most_hit" (the one most
        grid rays hit).
    """

    name: str
    rays: str
    boxes: str
    keeps_faces: bool
    no_box: str
    component: str = ""

    @property
    def uses_classes(self) -> bool:
        """Whether the method follows the mesh's per-face classes."""
        return self.boxes in ("class_faces_in_box", "class_component")


def _class_method(name: str, rays: str, boxes: str, component: str = "") -> Method:
    return Method(name, rays, boxes, True, "no_class_component_hit", component)


METHODS = {
    # The coral paper (4): the mapped box from the corner rays, then its two refinements.
    "core": Method("core", rays="corners", boxes="hits", keeps_faces=False, no_box="no_box"),
    "faces": Method(
        "faces", rays="corners", boxes="faces_in_box", keeps_faces=True, no_box="no_faces_in_box"
    ),
    "faces_cc": _class_method("faces_cc", "corners", "class_faces_in_box", "largest"),
    # The same steps from the dense box of a ray grid, and the whole-component variant.
    "dense": Method("dense", rays="grid", boxes="hits", keeps_faces=False, no_box="no_box"),
    "dense_faces": Method(
        "dense_faces",
        rays="grid",
        boxes="faces_in_box",
        keeps_faces=True,
        no_box="no_faces_in_box",
    ),  # fmt: skip
    "dense_faces_cc": _class_method("dense_faces_cc", "grid", "class_faces_in_box", "most_hit"),
    "faces_cc_whole": _class_method("faces_cc_whole", "grid", "class_component"),
}
METHOD_NAMES = tuple(METHODS)
# The columns of the paper's Table 2, in its order.
PAPER_METHODS = ("core", "faces", "faces_cc")

# Why a detection has (``ok``) or lacks a box; the ``status`` column of the view boxes.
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


@dataclass(frozen=True)
class LiftConfig:
    """The back-projection settings: the method (``METHODS``), the dense ray spacing in pixels and
    its cap per detection, the fewest hits for a box, how dense boxes span their hits, and the
    component rule of the class methods."""

    # The default: on the welded, crowded reef the whole class component gives the best 3D
    # boxes by far (docs/results.md, back-projection); the paper's methods are a flag away.
    method: str = "faces_cc_whole"
    dense_step_px: float = 8.0
    max_rays_per_detection: int = 4096
    min_hits: int = 1
    # dense: the box spans the hit points ("hits") or the vertices of the faces hit ("faces",
    # larger on coarse meshes whose triangles reach beyond the visible part).
    dense_extent: str = "hits"
    # The class methods: components also join same-class surfaces that come within this distance
    # (metres; a vertex of one within it of the other's surface). 0 keeps the paper's rule,
    # shared vertices only; a few millimetres joins objects built of unwelded parts.
    component_gap: float = 0.0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(
                f"LiftConfig.method must be one of {METHOD_NAMES}, got {self.method!r}"
            )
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

    @property
    def spec(self) -> Method:
        """The method's row of ``METHODS``."""
        return METHODS[self.method]
