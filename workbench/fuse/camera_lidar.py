"""Camera + lidar fusion of an object's yaw and ground position (the ship thesis, Section
3.5, Eq. 3.26-3.40, with the parameters of Section 4.3.3).

State per track (yaw, x, z, yaw rate, u, v): the constant-velocity model of Eq. 3.32-3.33,
which is ``fuse.kalman``'s constant-velocity model in three dimensions (yaw, x, z), so the
same batched ``predict`` / ``update`` run both this filter and the worksite tracker.
Q is Eq. 3.36-3.37, G diag(sigma_a^2) G^T with one acceleration standard deviation per axis
(the thesis sets all three to 0.1; it calls them variances but squares them in Eq. 3.36, so
here they are standard deviations); the initial P is Eq. 3.38 with Eq. 4.10's values. Each
sensor measures (yaw, x, z) with C_i = [I 0] (Eq. 3.39); the measurements present in a frame
are stacked, C = [C_1; C_2] with the block-diagonal R = diag(R_1, R_2) (Eq. 3.40, 4.12). A
measurement may lack components (NaN: a sensor that did not see the object, or a lidar
cluster too short to give a yaw): the update uses the rows of C and R of the components
present, which is the same filter with that sensor's noise taken as infinite.

Yaw is an angle: each measured yaw is unwrapped to within pi of the track's predicted yaw
before the update (the thesis does not say; without it a track crossing +-pi jumps by
2 pi), and the filtered yaw is reported wrapped to [-pi, pi).

Association is not part of this module: ``FusionFilter.step`` takes measurements keyed by
track id (the tracker's ids, or truth ids in the KITTI check).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from workbench.fuse import kalman
from workbench.transforms import wrap_angle

SENSORS = ("camera", "lidar")
MEASURED = ("yaw", "x", "z")


@dataclass(frozen=True)
class SensorNoise:
    """Diagonal measurement variances (yaw rad^2, x m^2, z m^2) of the camera (R_1) and the
    lidar (R_2)."""

    camera: tuple[float, float, float] = (1.0, 1.0, 1.0)
    lidar: tuple[float, float, float] = (1.0, 1.0, 1.0)


def _thesis_noise() -> dict[str, SensorNoise]:
    # Eq. 4.11: the camera is trusted less for cyclists.
    return {"default": SensorNoise(), "Cyclist": SensorNoise(camera=(10.0, 10.0, 10.0))}


@dataclass(frozen=True)
class FusionConfig:
    """dt (s) between frames; acceleration_std (yaw rad/s^2, x and z m/s^2) for Q;
    initial_variance: Eq. 3.38's diagonal of P; noise: SensorNoise per class, "default" for
    the rest; max_misses: frames without a measurement before a track is dropped;
    yaw_period: 2 pi for a heading, pi when the sensors cannot tell front from back (a box's
    yaw from its silhouette or its footprint): measured yaws are then taken modulo pi."""

    dt: float = 0.1
    acceleration_std: tuple[float, float, float] = (0.1, 0.1, 0.1)
    initial_variance: tuple[float, ...] = (1.0, 1.0, 1.0, 100.0, 100.0, 100.0)
    noise: dict[str, SensorNoise] = field(default_factory=_thesis_noise)
    max_misses: int = 3
    yaw_period: float = 2 * math.pi

    def __post_init__(self):
        if self.dt <= 0:
            raise ValueError(f"FusionConfig.dt must be positive, got {self.dt}")
        if len(self.initial_variance) != 6 or min(self.initial_variance) <= 0:
            raise ValueError("FusionConfig.initial_variance must be 6 positive variances")
        if "default" not in self.noise:
            raise ValueError("FusionConfig.noise needs a 'default' entry")

    def sensor_noise(self, class_name: str) -> SensorNoise:
        """The class's SensorNoise, or the "default" one."""
        return self.noise.get(class_name, self.noise["default"])


def process_noise(dt: float, acceleration_std) -> np.ndarray:
    """Eq. 3.37: Q (6, 6) for the state (yaw, x, z, yaw rate, u, v)."""
    G = np.vstack([0.5 * dt**2 * np.eye(3), dt * np.eye(3)])  # Eq. 3.34
    return G @ np.diag(np.asarray(acceleration_std, dtype=np.float64) ** 2) @ G.T


def observation(n_sensors: int) -> np.ndarray:
    """Eq. 3.39-3.40: C (3 n, 6), one [I 0] block per sensor."""
    return np.vstack([kalman.position_observation(3)] * n_sensors)


def unwrap_to(angle: np.ndarray, reference: np.ndarray, period: float = 2 * np.pi) -> np.ndarray:
    """Each angle plus the multiple of ``period`` that brings it within half a period of its
    reference."""
    return reference + (angle - reference + period / 2) % period - period / 2


def _sensor_names(present: np.ndarray) -> str:
    """ "camera+lidar", "camera", "lidar" or "" from a (6,) mask of measured components."""
    return "+".join(s for k, s in enumerate(SENSORS) if present[3 * k : 3 * k + 3].any())


MEASUREMENT_COLUMNS = [f"{s}_{m}" for s in SENSORS for m in MEASURED]


def measurement_arrays(rows: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check a measurement table (track_id, class, camera_yaw, camera_x, camera_z, lidar_yaw,
    lidar_x, lidar_z; NaN: not measured this frame) -> (track ids (N,), classes (N,),
    values (N, 6))."""
    missing = [c for c in ["track_id", "class", *MEASUREMENT_COLUMNS] if c not in rows.columns]
    if missing:
        raise ValueError(f"fusion measurements: missing columns {missing}")
    track_ids = rows["track_id"].to_numpy(np.int64)
    if len(np.unique(track_ids)) != len(track_ids):
        raise ValueError("fusion measurements: a track id appears twice in one frame")
    values = rows[MEASUREMENT_COLUMNS].to_numpy(np.float64).reshape(-1, 6)
    if np.isinf(values).any():
        raise ValueError("fusion measurements: infinite values")
    return track_ids, rows["class"].to_numpy(object), values


class FusionFilter:
    """One thesis filter per track id, all predicted and updated as one batch."""

    def __init__(self, config: FusionConfig = FusionConfig()):
        self.config = config
        self.ids = np.zeros(0, dtype=np.int64)
        self.classes = np.zeros(0, dtype=object)
        self.x = np.zeros((0, 6))
        self.P = np.zeros((0, 6, 6))
        self.misses = np.zeros(0, dtype=np.int64)
        self._F = kalman.constant_velocity_transition(config.dt, 3)
        self._Q = process_noise(config.dt, config.acceleration_std)

    def _noise(self, classes, mask: np.ndarray) -> np.ndarray:
        """(T, m, m) diagonal R of the measured components (Eq. 4.12's blocks, cut to the
        components present)."""
        names, inverse = np.unique(np.asarray(classes, dtype=str), return_inverse=True)
        per_class = np.array([np.concatenate([self.config.sensor_noise(n).camera, self.config.sensor_noise(n).lidar])[mask] for n in names])  # fmt: skip
        variances = per_class[inverse]
        out = np.zeros((len(variances), mask.sum(), mask.sum()))
        idx = np.arange(mask.sum())
        out[:, idx, idx] = variances
        return out

    def step(self, measurements: pd.DataFrame) -> pd.DataFrame:
        """Predict every track one frame, update those measured, start tracks for new ids,
        drop tracks unmeasured for more than max_misses frames. Returns the state table:
        track_id, class, yaw, x, z, yaw_rate, u, v, sensors ("camera+lidar" | ... | "")."""
        return self.state_table(self.step_arrays(*measurement_arrays(measurements)))

    def step_arrays(self, track_ids: np.ndarray, classes: np.ndarray, values: np.ndarray) -> np.ndarray:  # fmt: skip
        """``step`` on arrays: track ids (N,), classes (N,), values (N, 6) in MEASUREMENT_COLUMNS'
        order (NaN: not measured). Returns the sensors that updated each track now held."""
        if len(self.ids):
            self.x, self.P = kalman.predict(self.x, self.P, self._F, self._Q)
        values = np.asarray(values, dtype=np.float64).reshape(-1, 6)
        track_ids = np.asarray(track_ids, dtype=np.int64)
        present = np.isfinite(values)
        some = present.any(axis=1)
        k_of = pd.Index(self.ids).get_indexer(track_ids)  # -1: a new track
        old = some & (k_of >= 0)
        used = np.full(len(self.ids), "", dtype=object)
        measured = np.zeros(len(self.ids), dtype=bool)
        measured[k_of[old]] = True
        codes = present.astype(np.int64) @ (1 << np.arange(6))  # the measured components
        for code in np.unique(codes[old]):
            i = np.flatnonzero(old & (codes == code))
            mask, rows = present[i[0]], k_of[i]
            used[rows] = _sensor_names(mask)
            z = values[i][:, mask]
            for col in np.flatnonzero(np.isin(np.flatnonzero(mask), (0, 3))):  # the yaws
                z[:, col] = unwrap_to(z[:, col], self.x[rows, 0], self.config.yaw_period)
            R = self._noise(self.classes[rows], mask)
            self.x[rows], self.P[rows] = kalman.update(self.x[rows], self.P[rows], z, observation(2)[mask], R)  # fmt: skip
        new = np.flatnonzero(some & (k_of < 0))
        new_rows = [(int(track_ids[i]), classes[i], values[i], present[i]) for i in new]
        self.misses = np.where(measured, 0, self.misses + 1)
        keep = self.misses <= self.config.max_misses
        self.ids, self.classes, self.x, self.P = self.ids[keep], self.classes[keep], self.x[keep], self.P[keep]  # fmt: skip
        self.misses, used = self.misses[keep], used[keep]
        if new_rows:
            self._start(new_rows)
            used = np.concatenate([used, [_sensor_names(r[3]) for r in new_rows]])
        return used

    def _start(self, rows) -> None:
        """New tracks: each measured component from the first measurement (the lidar's where
        both sensors have it, being the more precise by default), zero velocities, Eq.
        3.38's P; a component neither sensor measured starts at 0 with P's variance."""
        x = np.zeros((len(rows), 6))
        for i, (_, _, values, present) in enumerate(rows):
            first = np.where(present[3:], values[3:], np.where(present[:3], values[:3], 0.0))
            x[i, :3] = first
        P = np.broadcast_to(np.diag(self.config.initial_variance), (len(rows), 6, 6)).copy()
        self.ids = np.concatenate([self.ids, [r[0] for r in rows]]).astype(np.int64)
        self.classes = np.concatenate([self.classes, np.array([r[1] for r in rows], dtype=object)])
        self.x, self.P = np.concatenate([self.x, x]), np.concatenate([self.P, P])
        self.misses = np.concatenate([self.misses, np.zeros(len(rows), dtype=np.int64)])

    def state_table(self, sensors=None) -> pd.DataFrame:
        """The tracks' current states (yaw wrapped to [-pi, pi))."""
        table = pd.DataFrame(
            {
                "track_id": self.ids,
                "class": self.classes,
                "yaw": wrap_angle(self.x[:, 0]),
                "x": self.x[:, 1],
                "z": self.x[:, 2],
                "yaw_rate": self.x[:, 3],
                "u": self.x[:, 4],
                "v": self.x[:, 5],
            }
        )
        table["sensors"] = sensors if sensors is not None else ""
        return table


def fuse_sequence(
    measurements: pd.DataFrame, config: FusionConfig = FusionConfig()
) -> pd.DataFrame:
    """Run the filter over a table with a frame_id column (and the measurement columns),
    frame by frame in order; returns the states with frame_id, one row per live track."""
    if "frame_id" not in measurements.columns:
        raise ValueError("fusion measurements: missing column 'frame_id'")
    fusion = FusionFilter(config)
    out = []
    frames = np.sort(measurements["frame_id"].unique())
    by_frame = dict(tuple(measurements.groupby("frame_id", sort=True)))
    for frame in range(int(frames[0]), int(frames[-1]) + 1) if len(frames) else ():
        rows = by_frame.get(frame, measurements.iloc[:0])
        states = fusion.step(rows)
        states.insert(0, "frame_id", frame)
        out.append(states)
    if not out:
        return FusionFilter(config).state_table().assign(frame_id=np.zeros(0, np.int64))
    return pd.concat(out, ignore_index=True)
