"""Canonical box orientation per class: a consistent front and corner order, and a declared
symmetry (the localisation thesis, section 4.2, "Order of corners").

A fitted upright box can be described with its yaw turned by any multiple of 90 degrees
(swapping sx and sy on odd turns). The canonical choice:

1. x is the longer footprint side (so the corner order is stable across instances);
2. the front faces the box's -y side. With ``front_cue="tall_side"`` (chairs, couches, beds:
   the back is the tall part) the side towards which the top quarter of the object sits is
   the back (+y), counted by occupied footprint cells so vertex density does not matter;
   x follows by the right-hand rule with z up. That may contradict rule 1, and the cue wins:
   a chair's back decides its front;
3. otherwise (``front_cue=None``) the remaining two-fold ambiguity is resolved by keeping
   the yaw in (-90, 90] degrees, and the class is declared 2-fold symmetric.

Symmetry: 1 (none), 2 (rectangular tables), 4 (square), "continuous" (round), or "auto"
(tables: square when the footprint sides differ by < ``square_tolerance``, round when
the footprint's hull fills pi/4 of its box within ``round_tolerance``). Continuous boxes
get yaw 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from workbench.boxes import Box3D


@dataclass(frozen=True)
class ClassSpec:
    """How a class is boxed and filtered: its template size (metres, for the size-ratio filter),
    how its front is found, its symmetry, and whether it stands on the floor (its box is then
    extended down to the floor, ``labels.floor``)."""

    name: str
    front_cue: str | None = None  # "tall_side" or None
    symmetry: str = "1"  # "1", "2", "4", "continuous" or "auto"
    template_size: tuple[float, float, float] | None = None  # for the size-ratio filter
    on_floor: bool = False


DEFAULT_CLASS_SPECS = (
    ClassSpec("chair", "tall_side", "1", (0.5, 0.5, 0.9), on_floor=True),
    ClassSpec("couch", "tall_side", "1", (1.95, 0.9, 0.82), on_floor=True),
    ClassSpec("bed", "tall_side", "1", (2.05, 1.6, 0.95), on_floor=True),
    ClassSpec("cabinet", None, "2", (0.8, 0.48, 1.4), on_floor=True),
    ClassSpec("table", None, "auto", (1.4, 0.8, 0.74), on_floor=True),
)


def spec_for(name: str, specs=DEFAULT_CLASS_SPECS) -> ClassSpec:
    """The ClassSpec of a class name (case-insensitive); unknown classes get the default spec."""
    for spec in specs:
        if spec.name == name:
            return spec
    return ClassSpec(name, None, "2", None)


def _turn(box: Box3D, quarter_turns: int) -> Box3D:
    """The same box described with its yaw turned by quarter_turns x 90 degrees."""
    k = quarter_turns % 4
    size = box.size.copy()
    if k % 2:
        size[[0, 1]] = size[[1, 0]]
    return Box3D.from_upright(box.center, size, box.yaw + k * math.pi / 2)


def _wrap(angle: float, period: float) -> float:
    """Into (-period / 2, period / 2]."""
    wrapped = (angle + period / 2) % period - period / 2
    return period / 2 if math.isclose(wrapped, -period / 2, abs_tol=1e-12) else wrapped


def detect_table_symmetry(
    box: Box3D, vertices: np.ndarray, square_tolerance=0.05, round_tolerance=0.08
) -> str:
    """A table's symmetry from its (N, 2) footprint points: continuous (round), 4-fold (square) or
    2-fold (rectangular)."""

    sx, sy = box.size[0], box.size[1]
    if max(sx, sy) <= 0:
        return "1"
    try:
        hull_area = ConvexHull(vertices[:, :2]).volume  # in 2D, .volume is the area
    except (QhullError, ValueError):
        return "2"
    fill = hull_area / (sx * sy)
    if abs(sx - sy) / max(sx, sy) < square_tolerance:
        return "continuous" if abs(fill - math.pi / 4) < round_tolerance else "4"
    return "2"


def _top_centroid(box: Box3D, vertices: np.ndarray, cells: int = 16) -> tuple[float, float]:
    """Where the top quarter of the object sits in its footprint, as fractions of the box
    sides. Each occupied footprint cell counts once, so uneven vertex density (a densely
    meshed armrest) does not pull the answer."""
    local = (vertices - box.center) @ box.R
    top = local[local[:, 2] > box.size[2] / 4]
    if len(top) == 0:
        return 0.0, 0.0
    scaled = top[:, :2] / np.maximum(box.size[:2], 1e-9)  # in [-0.5, 0.5]
    occupied = np.unique(
        np.clip(np.floor((scaled + 0.5) * cells), 0, cells - 1).astype(int), axis=0
    )
    centre = (occupied + 0.5) / cells - 0.5
    return float(centre[:, 0].mean()), float(centre[:, 1].mean())


def canonicalize(box: Box3D, vertices: np.ndarray, spec: ClassSpec) -> tuple[Box3D, str]:
    """Return the canonical description of an upright box and the symmetry used."""
    symmetry = spec.symmetry
    if symmetry == "auto":
        symmetry = detect_table_symmetry(box, vertices)
    if symmetry == "continuous":
        d = max(box.size[0], box.size[1])
        return Box3D.from_upright(box.center, [d, d, box.size[2]], 0.0), symmetry
    # Rule 1: x along the longer side.
    if box.size[1] > box.size[0]:
        box = _turn(box, 1)
    if spec.front_cue == "tall_side":
        mx, my = _top_centroid(box, vertices)
        if abs(mx) > abs(my):
            box = _turn(box, 1 if mx < 0 else 3)  # bring that side to +y
            mx, my = _top_centroid(box, vertices)
        if my < 0:
            box = _turn(box, 2)
        return Box3D.from_upright(box.center, box.size, _wrap(box.yaw, 2 * math.pi)), "1"
    period = {"1": 2 * math.pi, "2": math.pi, "4": math.pi / 2}[symmetry]
    yaw = _wrap(box.yaw, period)
    turns = round((yaw - box.yaw) / (math.pi / 2))
    turned = _turn(box, turns)
    return Box3D.from_upright(turned.center, turned.size, yaw), symmetry
