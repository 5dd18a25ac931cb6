"""What the image of a generated scene really shows, for measuring a localisation against
it: the true boxes' control points under the true cameras (``TrueProjections``), and the
same as a predictor (``TruePointsPredictor``), a perfect network's output.

A generated room's labels are made from its degraded reconstruction with the stored, noisy
poses, so they are not exactly where the image shows the objects; measured against the
labels, the true points give the floor every network's errors stand on and the ceiling of
its accuracies (``benchmarks/localisation_table.py --true-points``).
"""

from __future__ import annotations

import numpy as np

from workbench.box_table import boxes_from_table
from workbench.camera import project
from workbench.dataio.truth import read_truth_poses
from workbench.pipelines.keypoints import label_points
from workbench.structs import Camera, Scene


class TrueProjections:
    """The true boxes' control points in each frame's image, for a generated scene whose
    truth says where the objects and cameras really are (``truth/objects.parquet`` and, when
    the stored poses are noisy, ``truth/poses.parquet``): what the image shows, against
    which both the labels (made from the degraded reconstruction with the stored poses) and
    the predictions are measured. ``points(frame, object_id)`` is (9, 2) or None."""

    def __init__(self, scene: Scene):
        self.boxes, self.poses = {}, {}
        if scene.truth is not None and len(scene.truth):
            ids = scene.truth["object_id"].astype(int)
            self.boxes = dict(
                zip(ids, boxes_from_table(scene.truth, "truth/objects.parquet"), strict=True)
            )
            self.poses = (read_truth_poses(scene.root) if scene.root is not None else None) or {}

    def points(self, frame, object_id: int) -> np.ndarray | None:
        """(9, 2) pixels of the object's true box seen from the frame's true camera; None
        without truth for it or when a control point is behind the camera."""
        box = self.boxes.get(int(object_id))
        if box is None:
            return None
        T = self.poses.get(frame.frame_id, frame.camera.T_world_from_cam)
        uv, valid = project(
            Camera(frame.camera.intrinsics, frame.camera.distortion, T), box.control_points()
        )
        return uv if valid.all() else None


class TruePointsPredictor:
    """A perfect network as the localisation's predictor: per frame, every object the labels
    keep there, at its true box's projection under the true camera (``TrueProjections``),
    score 1; objects of a class outside ``class_names`` or with a control point behind the
    camera are left out. It states no measured error, so the localisation's default gate
    and RANSAC threshold apply."""

    gate_px = ransac_px = None

    def __init__(self, scene: Scene, labels, class_names: tuple[str, ...]):
        self.truth, self.labels = TrueProjections(scene), labels
        self.class_names = tuple(class_names)

    def __call__(self, frames, images) -> list[list[dict]]:
        out = []
        for frame in frames:
            _, ids, names = label_points(self.labels.frame_labels, frame.frame_id)
            found = []
            for object_id, name in zip(ids, names, strict=True):
                points = self.truth.points(frame, object_id)
                if points is not None and name in self.class_names:
                    found.append({"class": self.class_names.index(name), "score": 1.0,
                                  "points": points})  # fmt: skip
            out.append(found)
        return out
