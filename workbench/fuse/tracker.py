"""Multi-object 3D tracking (the worksite paper, section 4): one constant-velocity Kalman
filter per track (Eq. 8-16, ``fuse.kalman``), per-class Hungarian assignment on IoU_vol
(``fuse.association``; or, as options, on GIoU as AB3DMOT, which matches boxes that moved
further than their size, or on gated Mahalanobis distances of the centres), track sizes
averaged over the assigned detections, a track confirmed after ``min_hits`` detections and
dropped after ``max_misses`` frames without one. Optionally (``young_max_speed``) a track
seen once is also matched by centre distance and starts its velocity from its first two
detections (two-point initialisation, Bar-Shalom), for objects that move further than
their size between frames.

All tracks live in arrays (states (T, 6), covariances (T, 6, 6), sizes, counters), so one
frame is a few batched operations whatever the number of tracks. A track's yaw is that of
its latest detection (the paper's system predicts no orientation; the filter tracks the
centre only).

Process and measurement noise are per class (``TrackerConfig.acceleration_std`` and
``measurement_std``, with a "default" entry), as the paper varies them between people and
static objects.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from workbench.boxes import iou_3d_upright
from workbench.fuse import kalman
from workbench.fuse.association import assign_mahalanobis, assign_per_class, assign_per_class_giou

ASSOCIATIONS = ("iou", "giou", "mahalanobis")
CHI2_3DOF_99 = 11.345  # the 0.99 quantile of chi-square with 3 degrees of freedom


def _default_acceleration() -> dict[str, float]:
    return {"default": 0.05, "person": 2.0}


def _default_measurement() -> dict[str, float]:
    return {"default": 0.08, "person": 0.15}


def _default_velocity() -> dict[str, float]:
    return {"default": 0.05, "person": 1.5}


def _default_min_giou() -> dict[str, float]:
    return {"default": -0.2}


@dataclass(frozen=True)
class TrackerConfig:
    """The tracker: detections to confirm a track (the paper: 3), frames without a detection
    before it is dropped (3), the least IoU_vol of a match, and per-class noise: acceleration
    std (m/s^2, the process noise), measurement std (m, per axis) and the initial velocity
    std (m/s) of a new track. ``association``: "iou" (the paper's, pairs from ``min_iou``),
    "giou" (AB3DMOT's, pairs from the per-class ``min_giou`` in (-1, 1]) or "mahalanobis"
    (the centres' squared Mahalanobis distance under the innovation covariance, gated at
    ``gate``). ``young_max_speed`` (m/s per class, with a "default" entry; empty: off): a
    track seen once has no velocity yet, so its second detection may lie beyond any box
    overlap; such tracks are also matched to a left-over detection of their class within
    this speed times the time since, by centre distance, and a track's second detection
    starts its velocity from the two positions (two-point initialisation).
    ``coasting_frames``: the tracker's output also holds confirmed tracks that
    missed up to this many frames in a row, at their predicted boxes (AB3DMOT reports them
    until it drops them; the paper's tracker reports matched tracks only: 0)."""

    min_hits: int = 3
    max_misses: int = 3
    min_iou: float = 0.01
    association: str = "iou"
    gate: float = CHI2_3DOF_99
    min_giou: dict[str, float] = field(default_factory=_default_min_giou)
    coasting_frames: int = 0
    young_max_speed: dict[str, float] = field(default_factory=dict)
    acceleration_std: dict[str, float] = field(default_factory=_default_acceleration)
    measurement_std: dict[str, float] = field(default_factory=_default_measurement)
    initial_velocity_std: dict[str, float] = field(default_factory=_default_velocity)

    def __post_init__(self) -> None:
        if self.min_hits < 1 or self.max_misses < 1:
            raise ValueError("TrackerConfig: min_hits and max_misses must be >= 1")
        if self.young_max_speed and ("default" not in self.young_max_speed or not all(np.isfinite(v) and v > 0 for v in self.young_max_speed.values())):  # fmt: skip
            raise ValueError(f"TrackerConfig.young_max_speed needs a 'default' entry and positive values, got {self.young_max_speed}")  # fmt: skip
        if self.coasting_frames < 0:
            raise ValueError(
                f"TrackerConfig.coasting_frames must be >= 0, got {self.coasting_frames}"
            )
        if not 0 <= self.min_iou <= 1:
            raise ValueError(f"TrackerConfig.min_iou must lie in [0, 1], got {self.min_iou}")
        if self.association not in ASSOCIATIONS:
            raise ValueError(f"TrackerConfig.association must be one of {ASSOCIATIONS}, got {self.association!r}")  # fmt: skip
        if not self.gate > 0:
            raise ValueError(f"TrackerConfig.gate must be positive, got {self.gate}")
        if "default" not in self.min_giou:
            raise ValueError(f"TrackerConfig.min_giou needs a 'default' entry, got {self.min_giou}")
        bad = {k: v for k, v in self.min_giou.items() if not (np.isfinite(v) and -1 < v <= 1)}
        if bad:
            raise ValueError(f"TrackerConfig.min_giou: values must lie in (-1, 1], got {bad}")
        for name in ("acceleration_std", "measurement_std", "initial_velocity_std"):
            table = getattr(self, name)
            if "default" not in table:
                raise ValueError(f"TrackerConfig.{name} needs a 'default' entry, got {table}")
            bad = {k: v for k, v in table.items() if not (np.isfinite(v) and v >= 0)}
            if bad or (name == "measurement_std" and min(table.values()) <= 0):
                raise ValueError(f"TrackerConfig.{name}: values must be positive, got {table}")

    def noise(self, name: str, classes: np.ndarray) -> np.ndarray:
        """(N,) the named noise std for each class label."""
        table = getattr(self, name)
        return np.array([table.get(str(c), table["default"]) for c in classes], dtype=float)


@dataclass(frozen=True)
class Detections3D:
    """N upright 3D detections of one frame: centre (N, 3), size (N, 3), yaw (N,), class
    (N,), and any per-detection ``index`` the caller wants back (defaults to 0..N-1)."""

    center: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    label: np.ndarray
    index: np.ndarray | None = None

    def __post_init__(self) -> None:
        center = np.asarray(self.center, np.float64).reshape(-1, 3)
        n = len(center)
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "size", np.asarray(self.size, np.float64).reshape(n, 3))
        object.__setattr__(self, "yaw", np.asarray(self.yaw, np.float64).reshape(n))
        object.__setattr__(self, "label", np.asarray(self.label, dtype=object).reshape(n))
        index = np.arange(n) if self.index is None else np.asarray(self.index).reshape(n)
        object.__setattr__(self, "index", index)
        for name in ("center", "size", "yaw"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"Detections3D.{name} is not finite")

    def __len__(self) -> int:
        return len(self.center)

    @classmethod
    def from_table(cls, table: pd.DataFrame) -> Detections3D:
        """From a box table (cx, cy, cz, sx, sy, sz, yaw, class); index = the row labels."""
        return cls(
            table[["cx", "cy", "cz"]].to_numpy(float),
            table[["sx", "sy", "sz"]].to_numpy(float),
            table["yaw"].to_numpy(float),
            table["class"].to_numpy(object),
            table.index.to_numpy(),
        )


@dataclass(frozen=True)
class StepResult:
    """One frame's outcome: det_track (N,) the track id each detection went to (a new track
    for unmatched ones), det_matched (N,) whether it joined an existing track, the tracks
    that were confirmed or dropped in this frame, and the IoU of each match."""

    det_track: np.ndarray
    det_matched: np.ndarray
    det_iou: np.ndarray
    confirmed: np.ndarray
    dropped: np.ndarray


class Tracker:
    """The worksite tracker; ``step`` once per frame with that frame's detections."""

    def __init__(self, config: TrackerConfig | None = None):
        self.config = config or TrackerConfig()
        self.ids = np.zeros(0, np.int64)
        self.label = np.zeros(0, dtype=object)
        self.x = np.zeros((0, 6))
        self.P = np.zeros((0, 6, 6))
        self.size_sum = np.zeros((0, 3))
        self.yaw = np.zeros(0)
        self.hits = np.zeros(0, np.int64)
        self.misses = np.zeros(0, np.int64)
        self.matched = np.zeros(0, bool)
        self.updated = np.zeros(0)  # the time of each track's latest detection
        self.next_id = 0
        self.time: float | None = None

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def size(self) -> np.ndarray:
        """(T, 3) each track's mean detection size."""
        return self.size_sum / np.maximum(self.hits, 1)[:, None]

    @property
    def confirmed(self) -> np.ndarray:
        return self.hits >= self.config.min_hits

    def predict(self, timestamp: float) -> None:
        """Advance every track to ``timestamp`` (Eq. 12-13, per-class process noise)."""
        dt = 0.0 if self.time is None else float(timestamp) - self.time
        if dt < 0:
            raise ValueError(f"Tracker: time went backwards ({self.time} -> {timestamp})")
        self.time = float(timestamp)
        if not len(self) or dt == 0:
            return
        F = kalman.constant_velocity_transition(dt)
        accel = self.config.noise("acceleration_std", self.label)
        Q = kalman.constant_velocity_process_noise(dt, 1.0)[None] * (accel**2)[:, None, None]
        self.x, self.P = kalman.predict(self.x, self.P, F, Q)

    def step(self, timestamp: float, detections: Detections3D) -> StepResult:
        """Predict to ``timestamp``, assign, update, start and drop tracks (one frame)."""
        c = self.config
        self.predict(timestamp)
        n_det = len(detections)
        det_track = np.full(n_det, -1, np.int64)
        det_iou = np.zeros(n_det)
        if not len(self) and not n_det:  # nothing to track: the clock moves on
            return StepResult(det_track, np.zeros(0, bool), det_iou, np.zeros(0, np.int64), np.zeros(0, np.int64))  # fmt: skip
        if not len(self) or not n_det:
            matches, ious = np.zeros((0, 2), np.int64), np.zeros(0)
        elif c.association == "iou":
            matches, ious = assign_per_class(
                self.x[:, :3], self.size, self.yaw, self.label,
                detections.center, detections.size, detections.yaw, detections.label, c.min_iou,
            )  # fmt: skip
        elif c.association == "giou":
            matches, _, ious = assign_per_class_giou(
                self.x[:, :3], self.size, self.yaw, self.label,
                detections.center, detections.size, detections.yaw, detections.label, c.min_giou,
            )  # fmt: skip
        else:
            sigma = c.noise("measurement_std", self.label)
            S = self.P[:, :3, :3] + np.eye(3)[None] * (sigma**2)[:, None, None]
            matches, _ = assign_mahalanobis(self.x[:, :3], S, self.label, detections.center, detections.label, c.gate)  # fmt: skip
            ious = self._match_ious(detections, matches)
        if c.young_max_speed and len(self) and n_det:
            matches, ious = self._match_young(detections, matches, ious)
        t_idx, d_idx = matches[:, 0], matches[:, 1]
        was_confirmed = self.confirmed.copy()
        if len(matches):
            sigma = c.noise("measurement_std", self.label[t_idx])
            R = np.eye(3)[None] * (sigma**2)[:, None, None]
            second = self.hits[t_idx] == 1
            # A track seen once has no velocity, so its predicted position is its first one.
            first_position = self.x[t_idx[second], :3].copy()
            self.x[t_idx], self.P[t_idx] = kalman.update(
                self.x[t_idx], self.P[t_idx], detections.center[d_idx],
                kalman.position_observation(), R,
            )  # fmt: skip
            if c.young_max_speed and second.any():
                self._two_point_start(t_idx[second], first_position, detections.center[d_idx[second]], sigma[second])  # fmt: skip
            self.updated[t_idx] = self.time
            self.size_sum[t_idx] += detections.size[d_idx]
            self.yaw[t_idx] = detections.yaw[d_idx]
            self.hits[t_idx] += 1
            det_track[d_idx] = self.ids[t_idx]
            det_iou[d_idx] = ious
        self.matched = np.zeros(len(self), bool)
        self.matched[t_idx] = True
        self.misses[self.matched] = 0
        self.misses[~self.matched] += 1
        newly_confirmed = self.ids[self.confirmed & ~was_confirmed]
        gone = self.misses >= c.max_misses
        dropped = self.ids[gone]
        self._keep(~gone)
        new = np.flatnonzero(det_track < 0)
        if len(new):
            det_track[new] = self._start(detections, new)
            newly_confirmed = np.concatenate([newly_confirmed, self.ids[-len(new) :][self.confirmed[-len(new) :]]])  # fmt: skip
        joined = np.ones(n_det, bool)
        joined[new] = False
        return StepResult(det_track, joined, det_iou, newly_confirmed, dropped)

    def _match_young(self, detections: Detections3D, matches: np.ndarray, ious: np.ndarray):
        """Add matches of unmatched tracks seen once to unmatched detections of their class,
        by centre distance within ``young_max_speed`` times the time since (Hungarian)."""
        young_mask = self.hits == 1
        young_mask[matches[:, 0]] = False
        young = np.flatnonzero(young_mask)
        free_mask = np.ones(len(detections), bool)
        free_mask[matches[:, 1]] = False
        free = np.flatnonzero(free_mask)
        if not len(young) or not len(free):
            return matches, ious
        reach = self.config.noise("young_max_speed", self.label[young]) * (self.time - self.updated[young])  # fmt: skip
        distance = np.linalg.norm(self.x[young, None, :3] - detections.center[None, free], axis=2)
        allowed = (self.label[young, None] == detections.label[None, free]) & (distance <= reach[:, None])  # fmt: skip
        if not allowed.any():
            return matches, ious
        rows, cols = linear_sum_assignment(np.where(allowed, distance, 1e12))
        keep = allowed[rows, cols]
        extra = np.column_stack([young[rows[keep]], free[cols[keep]]]).astype(np.int64)
        matches = np.vstack([matches, extra])
        ious = np.concatenate([ious, self._match_ious(detections, extra)])
        order = np.argsort(matches[:, 0], kind="stable")
        return matches[order], ious[order]

    def _match_ious(self, detections: Detections3D, matches: np.ndarray) -> np.ndarray:
        """(K,) IoU_vol of each matched (track, detection) pair."""
        a, b = matches[:, 0], matches[:, 1]
        if not len(a):
            return np.zeros(0)
        return iou_3d_upright(self.x[a, :3], self.size[a], self.yaw[a], detections.center[b], detections.size[b], detections.yaw[b])  # fmt: skip

    def _two_point_start(self, tracks: np.ndarray, first: np.ndarray, second: np.ndarray, sigma: np.ndarray) -> None:  # fmt: skip
        """A track's second detection: position from it, velocity from the two positions over
        the time between, and their covariance (each position with variance sigma^2)."""
        dt = self.time - self.updated[tracks]
        ok = dt > 0
        tracks, first, second, sigma, dt = tracks[ok], first[ok], second[ok], sigma[ok], dt[ok]
        previous = first
        var = sigma**2
        self.x[tracks, :3] = second
        self.x[tracks, 3:] = (second - previous) / dt[:, None]
        P = np.zeros((len(tracks), 6, 6))
        i3 = np.arange(3)
        P[:, i3, i3] = var[:, None]
        P[:, i3, i3 + 3] = P[:, i3 + 3, i3] = (var / dt)[:, None]
        P[:, i3 + 3, i3 + 3] = (2 * var / dt**2)[:, None]
        self.P[tracks] = P

    def _keep(self, keep: np.ndarray) -> None:
        for name in (
            "ids",
            "label",
            "x",
            "P",
            "size_sum",
            "yaw",
            "hits",
            "misses",
            "matched",
            "updated",
        ):
            setattr(self, name, getattr(self, name)[keep])

    def _start(self, detections: Detections3D, new: np.ndarray) -> np.ndarray:
        c = self.config
        k = len(new)
        ids = np.arange(self.next_id, self.next_id + k)
        self.next_id += k
        labels = detections.label[new]
        x = np.zeros((k, 6))
        x[:, :3] = detections.center[new]
        pos_var = c.noise("measurement_std", labels) ** 2
        vel_var = c.noise("initial_velocity_std", labels) ** 2
        P = np.zeros((k, 6, 6))
        P[:, [0, 1, 2], [0, 1, 2]] = pos_var[:, None]
        P[:, [3, 4, 5], [3, 4, 5]] = vel_var[:, None]
        self.ids = np.concatenate([self.ids, ids])
        self.label = np.concatenate([self.label, labels])
        self.x = np.concatenate([self.x, x])
        self.P = np.concatenate([self.P, P])
        self.size_sum = np.concatenate([self.size_sum, detections.size[new]])
        self.yaw = np.concatenate([self.yaw, detections.yaw[new]])
        self.hits = np.concatenate([self.hits, np.ones(k, np.int64)])
        self.misses = np.concatenate([self.misses, np.zeros(k, np.int64)])
        self.matched = np.concatenate([self.matched, np.ones(k, bool)])
        self.updated = np.concatenate([self.updated, np.full(k, self.time)])  # set by predict
        return ids

    def state_table(self, frame_id: int) -> pd.DataFrame:
        """The live tracks after a step: frame_id, track_id, class, cx..sz, yaw, vx, vy, vz,
        hits, misses, matched (had a detection this frame), confirmed."""
        return pd.DataFrame(
            {
                "frame_id": np.full(len(self), frame_id, np.int64),
                "track_id": self.ids,
                "class": self.label.astype(str),
                "cx": self.x[:, 0], "cy": self.x[:, 1], "cz": self.x[:, 2],
                "sx": self.size[:, 0], "sy": self.size[:, 1], "sz": self.size[:, 2],
                "yaw": self.yaw,
                "vx": self.x[:, 3], "vy": self.x[:, 4], "vz": self.x[:, 5],
                "hits": self.hits, "misses": self.misses,
                "matched": self.matched, "confirmed": self.confirmed,
            }
        )  # fmt: skip


PRESETS = {
    # The worksite: static objects (small process noise) and walking people.
    "worksite": TrackerConfig(),
    # Road scenes in a moving car's camera frame (KITTI): every object moves relative to the
    # camera at up to ~15 m/s, so the filter expects large accelerations and a fast start.
    # Association by GIoU (AB3DMOT's thresholds): seen from a car moving ~1 m a frame, a
    # pedestrian's box rarely overlaps its own previous one, so IoU would lose it.
    # A new track's second box is matched within 30 m/s (108 km/h) of relative speed and
    # starts its velocity: a car crossing the view moves 2.5 m a frame.
    "kitti": TrackerConfig(
        association="giou",
        min_giou={"default": -0.2, "Pedestrian": -0.4, "Cyclist": -0.4},
        young_max_speed={"default": 30.0},
        acceleration_std={"default": 4.0},
        measurement_std={"default": 0.3},
        initial_velocity_std={"default": 5.0},
    ),
    # Ships in the world frame, measured by a monocular camera at tens to hundreds of metres:
    # slow manoeuvres, metres of measurement error, and no fast start.
    # Association by gated Mahalanobis distance: the camera's boxes miss by more than a
    # ship's length at range, so they rarely overlap their track's.
    "harbour": TrackerConfig(
        association="mahalanobis",
        acceleration_std={"default": 0.5},
        measurement_std={"default": 10.0, "small_craft": 6.0, "buoy": 6.0},
        initial_velocity_std={"default": 4.0, "buoy": 0.5},
    ),
}
