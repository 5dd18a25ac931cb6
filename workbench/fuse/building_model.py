"""Building-model update (the worksite paper, section 5.1): objects enter the model when their
track is confirmed; a new object merges with an existing one of its class when their IoU_vol
exceeds 0.5, otherwise it is added; later detections of a spawned track update its object.

An object's box is the running mean of every box that reached it (the spawning track's box,
each update, each merged-in box): centre and size averaged, yaw of the first box. Moving
classes (people) are tracked but never enter the model, as in the paper.

Every change is an event: ``spawned`` (a new object), ``merged`` (a spawn joined an existing
object), ``updated`` (a tracked object's box moved), ``dropped`` (its track ended; the
object stays in the model), ``fitted`` (the object's box replaced by one fitted to the fused
points of its tracks, ``fuse.accumulate``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from workbench.boxes import iou_3d_upright
from workbench.structs import Box3D

EVENTS = ("spawned", "merged", "updated", "dropped", "fitted")


@dataclass(frozen=True)
class ModelUpdateConfig:
    """Merging (on, with IoU_vol > ``merge_iou``; the paper: 0.5) and the classes kept out of
    the model because they move."""

    merging: bool = True
    merge_iou: float = 0.5
    moving_classes: tuple[str, ...] = ("person",)

    def __post_init__(self) -> None:
        if not 0 <= self.merge_iou < 1:
            raise ValueError(f"ModelUpdateConfig.merge_iou must lie in [0, 1), got {self.merge_iou}")  # fmt: skip


class BuildingModel:
    """The model's objects and its event log; feed it boxes with ``spawn`` and ``update``."""

    def __init__(self, scene: str, config: ModelUpdateConfig | None = None):
        self.scene = scene
        self.config = config or ModelUpdateConfig()
        self.label: list[str] = []
        self.center_sum: list[np.ndarray] = []
        self.size_sum: list[np.ndarray] = []
        self.yaw: list[float] = []
        self.n_boxes: list[int] = []
        self.first_frame: list[int] = []
        self.last_frame: list[int] = []
        self.n_detections: list[int] = []
        self.track_ids: list[list[int]] = []
        self.object_of_track: dict[int, int] = {}
        self.events: list[dict] = []
        self.removed: set[int] = set()  # objects merged into another after fitting

    def __len__(self) -> int:
        return len(self.label)

    def _box(self, k: int) -> tuple[np.ndarray, np.ndarray, float]:
        return self.center_sum[k] / self.n_boxes[k], self.size_sum[k] / self.n_boxes[k], self.yaw[k]  # fmt: skip

    def _event(self, frame_id: int, event: str, k: int, track_id: int, iou: float = np.nan):
        centre, size, yaw = self._box(k)
        self.events.append(
            {
                "frame_id": int(frame_id), "event": event, "object_id": int(k),
                "track_id": int(track_id), "class": self.label[k], "iou": float(iou),
                "cx": centre[0], "cy": centre[1], "cz": centre[2],
                "sx": size[0], "sy": size[1], "sz": size[2], "yaw": yaw,
            }
        )  # fmt: skip

    def _add_box(self, k: int, frame_id: int, center, size, n_detections: int) -> None:
        self.center_sum[k] = self.center_sum[k] + center
        self.size_sum[k] = self.size_sum[k] + size
        self.n_boxes[k] += 1
        self.last_frame[k] = max(self.last_frame[k], int(frame_id))
        self.n_detections[k] += int(n_detections)

    def spawn(
        self,
        frame_id: int,
        track_id: int,
        label: str,
        center,
        size,
        yaw: float,
        n_detections: int = 1,
        first_frame: int | None = None,
    ) -> int | None:
        """A confirmed track (or, without tracking, a detection) enters the model: merged into
        the best same-class object with IoU_vol > merge_iou, else added. Returns the object
        id, or None for moving classes."""
        if label in self.config.moving_classes:
            return None
        center = np.asarray(center, np.float64)
        size = np.asarray(size, np.float64)
        first = int(frame_id if first_frame is None else first_frame)
        if self.config.merging and len(self):
            same = [k for k in self.live_objects() if self.label[k] == label]
            if same:
                boxes = [self._box(k) for k in same]
                iou = iou_3d_upright(
                    np.repeat(center[None], len(same), 0), np.repeat(size[None], len(same), 0),
                    np.full(len(same), yaw), np.stack([b[0] for b in boxes]),
                    np.stack([b[1] for b in boxes]), np.array([b[2] for b in boxes]),
                )  # fmt: skip
                best = int(np.argmax(iou))
                if iou[best] > self.config.merge_iou:
                    k = same[best]
                    self._add_box(k, frame_id, center, size, n_detections)
                    self.first_frame[k] = min(self.first_frame[k], first)
                    self.track_ids[k].append(int(track_id))
                    self.object_of_track[int(track_id)] = k
                    self._event(frame_id, "merged", k, track_id, iou[best])
                    return k
        k = len(self)
        self.label.append(str(label))
        self.center_sum.append(center.copy())
        self.size_sum.append(size.copy())
        self.yaw.append(float(yaw))
        self.n_boxes.append(1)
        self.first_frame.append(first)
        self.last_frame.append(int(frame_id))
        self.n_detections.append(int(n_detections))
        self.track_ids.append([int(track_id)])
        self.object_of_track[int(track_id)] = k
        self._event(frame_id, "spawned", k, track_id)
        return k

    def update(self, frame_id: int, track_id: int, center, size) -> int | None:
        """A spawned track's new (filtered) box, one more detection. Returns the object id,
        or None when the track has no object (not confirmed yet, or a moving class)."""
        k = self.object_of_track.get(int(track_id))
        if k is None:
            return None
        self._add_box(k, frame_id, np.asarray(center, float), np.asarray(size, float), 1)
        self._event(frame_id, "updated", k, track_id)
        return k

    def refit(self, frame_id: int, k: int, center, size, yaw: float) -> None:
        """Object ``k``'s box replaced by one fitted to its fused points; later updates
        average with it as with any box."""
        self.center_sum[k] = np.asarray(center, np.float64) * self.n_boxes[k]
        self.size_sum[k] = np.asarray(size, np.float64) * self.n_boxes[k]
        self.yaw[k] = float(yaw)
        self._event(frame_id, "fitted", k, self.track_ids[k][0])

    def live_objects(self) -> list[int]:
        """The ids of the objects in the model (not merged into another)."""
        return [k for k in range(len(self)) if k not in self.removed]

    def best_overlap(self) -> tuple[int, int] | None:
        """The pair (kept, merged) of same-class objects whose boxes overlap most, if by more
        than merge_iou; the older object is kept."""
        live = self.live_objects()
        best = None
        for a_i, a in enumerate(live):
            for b in live[a_i + 1 :]:
                if self.label[a] != self.label[b]:
                    continue
                (ca, sa, ya), (cb, sb, yb) = self._box(a), self._box(b)
                iou = float(iou_3d_upright(ca[None], sa[None], np.array([ya]), cb[None], sb[None], np.array([yb]))[0])  # fmt: skip
                if iou > self.config.merge_iou and (best is None or iou > best[0]):
                    best = (iou, a, b)
        return None if best is None else (best[1], best[2])

    def merge_objects(self, frame_id: int, keep: int, gone: int) -> None:
        """Object ``gone`` joins ``keep`` (its tracks, detections and frames; its box is
        averaged in) and leaves the model: a ``merged`` event on ``keep``."""
        (ca, sa, ya), (cb, sb, yb) = self._box(keep), self._box(gone)
        iou = float(iou_3d_upright(ca[None], sa[None], np.array([ya]), cb[None], sb[None], np.array([yb]))[0])  # fmt: skip
        self.center_sum[keep] = self.center_sum[keep] + self.center_sum[gone]
        self.size_sum[keep] = self.size_sum[keep] + self.size_sum[gone]
        self.n_boxes[keep] += self.n_boxes[gone]
        self.n_detections[keep] += self.n_detections[gone]
        self.first_frame[keep] = min(self.first_frame[keep], self.first_frame[gone])
        self.last_frame[keep] = max(self.last_frame[keep], self.last_frame[gone])
        self.track_ids[keep] += self.track_ids[gone]
        for track_id in self.track_ids[gone]:
            if self.object_of_track.get(track_id) == gone:
                self.object_of_track[track_id] = keep
        self.removed.add(gone)
        self._event(frame_id, "merged", keep, self.track_ids[gone][0], iou)

    def drop(self, frame_id: int, track_id: int) -> None:
        """A track ended; its object (if any) stays in the model."""
        k = self.object_of_track.pop(int(track_id), None)
        if k is not None:
            self._event(frame_id, "dropped", k, track_id)

    def table(self) -> pd.DataFrame:
        """The model as a box table (scene, object_id, class, cx..sz, yaw, R) plus
        first_frame, last_frame, n_detections, track_ids."""
        rows = []
        for k in self.live_objects():
            centre, size, yaw = self._box(k)
            rows.append(
                {
                    "scene": self.scene, "object_id": k, "class": self.label[k],
                    "cx": centre[0], "cy": centre[1], "cz": centre[2],
                    "sx": size[0], "sy": size[1], "sz": size[2], "yaw": yaw,
                    "R": Box3D.from_upright(centre, size, yaw).R.reshape(9).tolist(),
                    "first_frame": self.first_frame[k], "last_frame": self.last_frame[k],
                    "n_detections": self.n_detections[k], "track_ids": list(self.track_ids[k]),
                }
            )  # fmt: skip
        columns = ["scene", "object_id", "class", "cx", "cy", "cz", "sx", "sy", "sz", "yaw", "R",
                   "first_frame", "last_frame", "n_detections", "track_ids"]  # fmt: skip
        return pd.DataFrame(rows, columns=columns)

    def event_table(self) -> pd.DataFrame:
        """The event log: frame_id, event, object_id, track_id, class, iou (of a merge), and
        the object's box after the event."""
        columns = ["frame_id", "event", "object_id", "track_id", "class", "iou",
                   "cx", "cy", "cz", "sx", "sy", "sz", "yaw"]  # fmt: skip
        return pd.DataFrame(self.events, columns=columns)
