"""The worksite's truth and its measurement: which objects a sequence shows and an RGB-D
lifting can measure (``measurable_truth_2d``, ``measurable``), which of them the building model
is scored on (``seen_truth``) and which are ignored (``ignored_truth``), and the per-frame
truth and lifted boxes of Table 3's analogue (``truth_boxes_per_frame``,
``lifted_as_detections``). ``pipelines.worksite`` re-exports them; ``config`` is its
``WorksiteConfig`` (this module does not import it, which imports this one)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from workbench.box_table import boxes_to_table
from workbench.dataio.frame_images import read_frame_images
from workbench.dataio.truth import read_truth_poses, with_moving_objects
from workbench.detect.oracle import truth_boxes_2d
from workbench.pipelines.progress import frames_progress
from workbench.pipelines.scene_inputs import TruthBoxes
from workbench.structs import Box3D, Scene


def measurable_truth_2d(scene: Scene, min_pixels: int = 50, progress: bool = False) -> pd.DataFrame:
    """``detect.oracle.truth_boxes_2d`` plus ``n_depth_pixels``: how many of the object's
    pixels in the frame have a depth measurement (objects beyond the sensor's range have
    none), read from the frames' instance masks and depth images in one pass."""
    counts: dict[tuple[int, int], int] = {}

    def instance(frame):
        depth, mask = read_frame_images(scene, frame)
        if mask is None:
            return None
        if depth is not None:
            ids = mask[(mask >= 0) & (depth > 0)]
            for object_id, n in zip(*np.unique(ids, return_counts=True), strict=True):
                counts[(frame.frame_id, int(object_id))] = int(n)
        return mask

    read = frames_progress(instance, len(scene.frames), "instance masks and depth", progress)
    truth_2d = truth_boxes_2d(with_moving_objects(scene), read, min_pixels)
    truth_2d["n_depth_pixels"] = [
        counts.get((f, o), 0)
        for f, o in zip(truth_2d["frame_id"], truth_2d["object_id"], strict=True)
    ]
    return truth_2d


def measurable(truth_2d: pd.DataFrame, scene: Scene, config) -> pd.DataFrame:
    """The rows of ``measurable_truth_2d`` an RGB-D lifting can measure: at least
    ``min_truth_pixels`` pixels, half of them with depth, and not cut by the image border
    (``measurable_by``'s rule with ``config``'s border and pixel count)."""
    return measurable_by(truth_2d, scene, config.lift.border_px, config.min_truth_pixels)


def measurable_by(truth_2d: pd.DataFrame, scene: Scene, border_px: float, min_pixels: int) -> pd.DataFrame:  # fmt: skip
    """The rows of ``measurable_truth_2d`` with at least ``min_pixels`` pixels, half of them
    with depth, and a 2D box more than ``border_px`` inside the image."""
    sizes = {
        f.frame_id: (f.camera.intrinsics.width, f.camera.intrinsics.height) for f in scene.frames
    }
    w = np.array([sizes[f][0] for f in truth_2d["frame_id"]])
    h = np.array([sizes[f][1] for f in truth_2d["frame_id"]])
    b = border_px
    inside = (
        (truth_2d["x1"] > -0.5 + b) & (truth_2d["y1"] > -0.5 + b)
        & (truth_2d["x2"] < w - 0.5 - b) & (truth_2d["y2"] < h - 0.5 - b)
    )  # fmt: skip
    keep = (
        (truth_2d["n_pixels"] >= min_pixels)
        & (truth_2d["n_depth_pixels"] >= 0.5 * truth_2d["n_pixels"])
        & inside
    )
    return truth_2d[keep].reset_index(drop=True)


def seen_truth(scene: Scene, truth_2d: pd.DataFrame, config) -> pd.DataFrame:
    """The truth objects the sequence shows: measurable (``measurable``, when truth_2d has
    ``n_depth_pixels``; else by pixel count alone) in ``min_truth_frames`` frames; moving
    classes left out as in the paper."""
    if "n_depth_pixels" in truth_2d.columns:
        visible = measurable(truth_2d, scene, config)
    else:
        visible = truth_2d[truth_2d["n_pixels"] >= config.min_truth_pixels]
    counts = visible.groupby("object_id")["frame_id"].nunique()
    seen = set(counts[counts >= config.min_truth_frames].index.tolist())
    truth = scene.truth
    keep = truth["object_id"].isin(seen) & ~truth["class"].isin(config.model.moving_classes)
    return truth[keep].reset_index(drop=True)


def ignored_truth(scene: Scene, truth_2d: pd.DataFrame, config) -> pd.DataFrame:
    """The static truth objects the sequence shows (in ``truth_2d``) but too little to be
    required (not in ``seen_truth``): a model object on one of them is not a false positive
    (``evaluate.metrics3d.scene_precision_recall``'s ``ignore``)."""
    seen = set(seen_truth(scene, truth_2d, config)["object_id"].tolist())
    shown = set(truth_2d["object_id"].tolist()) - seen
    truth = scene.truth
    keep = truth["object_id"].isin(shown) & ~truth["class"].isin(config.model.moving_classes)
    return truth[keep].reset_index(drop=True)


def truth_boxes_per_frame(scene: Scene, truth_2d: pd.DataFrame, sensor_frame: bool = True) -> pd.DataFrame:  # fmt: skip
    """Per frame, the true world boxes of the objects it shows (truth_2d's objects, by
    ``TruthBoxes``). Columns: the box table's, with ``scene`` = "<scene>/<frame_id>" so that
    matching stays per frame.

    ``sensor_frame``: where the stored poses drift (odometry; the true ones in
    truth/poses.parquet), each box is moved by T_stored T_true^-1 of its frame, so that it
    stands where the frame's sensor sees it in the stored world frame. A lifting is then
    measured on what it does with one depth image, as per-frame 3D detection is, and not
    on the drift of the odometry it was given (which the building model's evaluation keeps).
    """
    lookup = TruthBoxes(scene)
    true_poses = read_truth_poses(scene.root) if sensor_frame and scene.root is not None else None
    stored = {f.frame_id: f.camera.T_world_from_cam for f in scene.frames}
    rows = []
    for f, o in zip(truth_2d["frame_id"], truth_2d["object_id"], strict=True):
        hit = lookup(f, o)
        if hit is None:
            continue
        box, name = hit
        if true_poses is not None and f in true_poses:
            move = stored[f] @ np.linalg.inv(true_poses[f])
            box = Box3D(move[:3, :3] @ box.center + move[:3, 3], box.size, move[:3, :3] @ box.R)
        rows.append((f, o, box, name))
    table = boxes_to_table([r[2] for r in rows], scene.name, [r[1] for r in rows], [r[3] for r in rows])  # fmt: skip
    table["scene"] = [f"{scene.name}/{r[0]}" for r in rows]
    return table


def lifted_as_detections(scene: Scene, lifted: pd.DataFrame) -> pd.DataFrame:
    """The lifted boxes as a 3D detection table for ``evaluate.metrics3d.evaluate_3d`` (per
    frame scenes, as ``truth_boxes_per_frame``); refused detections are left out. Their
    score is the learned box quality (``score_3d``) where the lifting gave one, else the
    detection's."""
    kept = lifted[lifted["reason"] == ""].reset_index(drop=True)
    boxes = [
        Box3D.from_upright([r.cx, r.cy, r.cz], [r.sx, r.sy, r.sz], r.yaw)
        for r in kept.itertuples(index=False)
    ]
    score = kept["score_3d"] if "score_3d" in kept.columns else kept["score"]
    table = boxes_to_table(boxes, scene.name, kept["det_id"].tolist(), kept["class"].tolist(),
                           score=score.tolist())  # fmt: skip
    table["scene"] = [f"{scene.name}/{f}" for f in kept["frame_id"]]
    return table
