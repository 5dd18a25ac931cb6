"""Which known box is which predicted object: association by pose consensus, then one PnP.

A room holds four chairs of one class, and a 2-fold symmetric cabinet shows the same image
from two corner orders, so a predicted object's class does not say which of the scene's
boxes it is. Each (prediction, candidate box, equivalent corner order) gives a camera pose
from that object alone (EPnP + LM on its 9 points); a pose is scored by how many
predictions then lie, one to one per class (Hungarian, scipy), within ``gate_px`` of a box's
projected control points in one of its orders. The best pose's associations go into one
PnP with RANSAC (``pose.pnp.localize_camera``) and are re-associated once under it.

A pose is refused, with the reason, when nothing is predicted, when no single object gives
a pose, or when another association agrees with as many objects at a mean cost per object
within ``ambiguity_margin`` times the gate of the best's ("ambiguous": one chair of four,
or a lone symmetric cabinet, fits several camera poses equally well).

Written here: the consensus over associations is the localisation's own logic (a RANSAC
over correspondences of objects rather than points); OpenCV solves each PnP.

Shapes: keypoints (K, 9, 2) pixels in the predicted order; boxes M world Box3D.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from workbench.boxes import symmetric_orders
from workbench.camera import project
from workbench.pose.pnp import CameraPose, PnPConfig, localize_camera, solve_pnp
from workbench.structs import Box3D, Camera
from workbench.transforms import invert_pose

NOTHING_PREDICTED = "no object predicted"
NO_OBJECT_POSE = "no single object gives a pose"
AMBIGUOUS = "ambiguous"

# The label stage's symmetry names -> the keypoint network's.
DEFAULT_GATE_PX = 20.0  # for predictors that state no measured error (an oracle, old models)

LABEL_SYMMETRY = {"1": "none", "2": "2-fold", "4": "4-fold", "continuous": "continuous"}


@dataclass(frozen=True)
class LocalizeConfig:
    """``gate_px``: a prediction agrees with a pose when its 9 points lie, on average, this
    close to a box's projection (None: the predictor's measured error, ``DEFAULT_GATE_PX``
    when it states none); ``ambiguity_margin``: a different association that agrees with
    as many objects leaves the frame ambiguous unless its mean cost per object exceeds the
    best's by this fraction of the gate (0: only exact ties; the default chosen on the
    validation room, ``docs/results.md``); ``ransac_px``: the final PnP's RANSAC threshold
    (None: ``pnp.reprojection_px``; the localisation workflow sets the predictor's measured
    mean error); ``pnp``: the final PnP's other settings."""

    gate_px: float | None = None
    ambiguity_margin: float = 0.3
    ransac_px: float | None = None
    pnp: PnPConfig = field(default_factory=PnPConfig)

    def __post_init__(self) -> None:
        for name in ("gate_px", "ransac_px"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"LocalizeConfig.{name} must be a finite number > 0, got {value}")
        if not (np.isfinite(self.ambiguity_margin) and self.ambiguity_margin >= 0):
            raise ValueError(
                f"LocalizeConfig.ambiguity_margin must be a finite number >= 0, "
                f"got {self.ambiguity_margin}"
            )


@dataclass(frozen=True, eq=False)
class Localization:
    """The camera pose (``pose.status`` says why when refused), and per prediction the box
    it was associated with (-1: none) and its corner order (9,) (the identity when none)."""

    pose: CameraPose
    box_index: np.ndarray  # (K,) int
    orders: np.ndarray  # (K, 9) int
    n_hypotheses: int


@functools.cache
def _orders(symmetry: str) -> np.ndarray:
    """``symmetric_orders`` as a read-only numpy array, built once per symmetry name (the
    association asks for it at every hypothesis)."""
    orders = symmetric_orders(symmetry)
    orders.flags.writeable = False
    return orders


def _candidates(k_class: int, box_classes, box_symmetry) -> list[tuple[int, np.ndarray]]:
    out = []
    for m in np.flatnonzero(box_classes == k_class):
        for order in _orders(box_symmetry[m]):
            out.append((int(m), order))
    return out


def associate(
    keypoints: np.ndarray,
    classes: np.ndarray,
    projected: np.ndarray,
    box_classes: np.ndarray,
    box_symmetry: Sequence[str],
    gate_px: float,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Predictions to boxes under one pose. ``projected`` (M, 9, 2) the boxes' control points
    (NaN where behind the camera). Returns box_index (K,), orders (K, 9) and the summed
    mean-pixel cost of the associated; per class one to one, cost under ``gate_px``."""
    n = len(keypoints)
    box_index = np.full(n, -1, np.int64)
    orders = np.tile(np.arange(9), (n, 1))
    total = 0.0
    for c in np.unique(classes):
        rows = np.flatnonzero(classes == c)
        boxes = np.flatnonzero(box_classes == c)
        if not len(boxes):
            continue
        cost = np.full((len(rows), len(boxes)), np.inf)
        best_order = np.zeros((len(rows), len(boxes), 9), np.int64)
        for j, m in enumerate(boxes):
            options = _orders(box_symmetry[m])  # (P, 9)
            # prediction point i <-> control point order[i]
            candidates = projected[m][options]  # (P, 9, 2)
            d = np.linalg.norm(keypoints[rows][:, None] - candidates[None], axis=-1).mean(-1)
            d = np.where(np.isfinite(d), d, np.inf)  # (R, P)
            pick = np.argmin(d, axis=1)
            cost[:, j] = d[np.arange(len(rows)), pick]
            best_order[:, j] = options[pick]
        finite = np.where(np.isfinite(cost), cost, 1e12)
        for r, j in zip(*linear_sum_assignment(finite), strict=True):
            if cost[r, j] < gate_px:
                box_index[rows[r]] = boxes[j]
                orders[rows[r]] = best_order[r, j]
                total += float(cost[r, j])
    return box_index, orders, total


def _project_points(world: np.ndarray, T_world_from_cam: np.ndarray, camera: Camera):
    """(M, 9, 3) control points -> (M, 9, 2) pixels from the camera at T (NaN behind it)."""
    cam = Camera(camera.intrinsics, camera.distortion, T_world_from_cam)
    uv, valid = project(cam, world.reshape(-1, 3))
    return np.where(valid[:, None], uv, np.nan).reshape(len(world), 9, 2)


def _final_pose(keypoints, box_index, orders, boxes, camera, config) -> CameraPose:
    chosen = np.flatnonzero(box_index >= 0)
    ordered = np.empty((len(chosen), 9, 2))
    for row, k in enumerate(chosen):
        ordered[row, orders[k]] = keypoints[k]  # back into the box's corner order
    pnp = config.pnp
    if config.ransac_px is not None:
        pnp = replace(pnp, reprojection_px=config.ransac_px)
    return localize_camera([boxes[box_index[k]] for k in chosen], ordered, camera, pnp)


def localize_from_objects(
    keypoints: np.ndarray,
    classes: np.ndarray,
    boxes: Sequence[Box3D],
    box_classes: np.ndarray,
    box_symmetry: Sequence[str],
    camera: Camera,
    config: LocalizeConfig | None = None,
) -> Localization:
    """The camera's world pose from predicted objects (``keypoints`` (K, 9, 2) with class
    indices ``classes`` (K,)) and the scene's boxes (their classes (M,) and symmetries, the
    names of ``models.keypoints.SYMMETRIES``)."""
    config = config or LocalizeConfig()
    gate_px = DEFAULT_GATE_PX if config.gate_px is None else config.gate_px
    keypoints = np.asarray(keypoints, np.float64).reshape(-1, 9, 2)
    classes = np.asarray(classes, np.int64).reshape(-1)
    box_classes = np.asarray(box_classes, np.int64).reshape(-1)
    if len(classes) != len(keypoints) or len(box_classes) != len(boxes):
        raise ValueError("localize_from_objects: one class per prediction and per box")
    n = len(keypoints)
    none = (np.full(n, -1, np.int64), np.tile(np.arange(9), (n, 1)))
    if n == 0:
        return Localization(CameraPose(None, 0, 0, 0, NOTHING_PREDICTED, np.nan), *none, 0)
    single = PnPConfig(min_points=6, ransac=False, min_inliers=4)
    world = np.array([b.control_points() for b in boxes], np.float64).reshape(len(boxes), 9, 3)
    hypotheses = []  # (agreeing, -cost, association key, box_index, orders)
    for k in range(n):
        for m, order in _candidates(classes[k], box_classes, box_symmetry):
            result = solve_pnp(world[m][order], keypoints[k], camera, single)
            if not result.ok:
                continue
            T = invert_pose(result.T_cam_from_points)
            index, orders, cost = associate(
                keypoints, classes, _project_points(world, T, camera), box_classes, box_symmetry,
                gate_px,
            )  # fmt: skip
            key = tuple((int(i), tuple(o)) for i, o in zip(index, orders, strict=True) if i >= 0)
            hypotheses.append((int((index >= 0).sum()), -cost, key, index, orders))
    if not hypotheses:
        return Localization(CameraPose(None, 0, 0, 0, NO_OBJECT_POSE, np.nan), *none, 0)
    hypotheses.sort(key=lambda h: (h[0], h[1]), reverse=True)
    best = hypotheses[0]
    # Costs are sums over the agreeing objects: a rival must cost more per object by the margin.
    within = best[0] * config.ambiguity_margin * gate_px
    rivals = {h[2] for h in hypotheses if h[0] == best[0] and best[1] - h[1] <= within}
    if best[0] == 0 or len(rivals) > 1:
        status = f"{AMBIGUOUS} ({len(rivals)} associations fit {best[0]} objects)"
        return Localization(CameraPose(None, 0, 0, 0, status, np.nan), *none, len(hypotheses))
    pose = _final_pose(keypoints, best[3], best[4], boxes, camera, config)
    index, orders = best[3], best[4]
    if pose.T_world_from_cam is not None:
        # Once more under the pose of all associated objects: it may admit more of them.
        again, again_orders, _ = associate(
            keypoints, classes, _project_points(world, pose.T_world_from_cam, camera),
            box_classes, box_symmetry, gate_px,
        )  # fmt: skip
        if (again >= 0).sum() > (index >= 0).sum():
            refined = _final_pose(keypoints, again, again_orders, boxes, camera, config)
            if refined.T_world_from_cam is not None:
                pose, index, orders = refined, again, again_orders
    return Localization(pose, index, orders, len(hypotheses))
