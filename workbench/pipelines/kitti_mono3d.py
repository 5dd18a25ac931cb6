"""The ship thesis' KITTI checks as drivers: translation from ground-truth 2D boxes,
dimensions and yaw (Table 4.2's MSE_t column, how often the choice is the candidate nearest
the truth), and the camera + lidar fusion with the thesis' simulated sensors on a tracking
sequence (Table 4.3's shape), associated by the sequence's true track ids."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd

from workbench.evaluate.mono3d import SimulatedSensors, simulate_camera, simulate_lidar
from workbench.fuse.camera_lidar import FusionConfig, fuse_sequence
from workbench.lift.monocular import MonocularConfig, solve_translation
from workbench.transforms import wrap_angle

CLASSES = ("Car", "Van", "Pedestrian", "Cyclist")


def clean_labels(labels: pd.DataFrame, classes=CLASSES) -> pd.DataFrame:
    """Fully visible (occluded 0) and untruncated (truncated 0) labels of the given classes."""
    keep = labels["type"].isin(classes) & (labels["occluded"] == 0) & (labels["truncated"] == 0)
    return labels[keep].reset_index(drop=True)


def translation_check(
    labels: pd.DataFrame,
    P: np.ndarray,
    config: MonocularConfig | None = None,
    image_size: tuple[int, int] | None = None,
    reference: np.ndarray | None = None,
) -> pd.DataFrame:
    """Per label: the solved location from its 2D box, true h w l and rotation_y; its error,
    the error of the candidate nearest the truth, and whether the choice was that one.
    ``reference`` (N, 3): the lidar positions for the "lidar" criterion."""
    config = config or MonocularConfig()
    boxes = labels[["x1", "y1", "x2", "y2"]].to_numpy(float)
    hwl = labels[["h", "w", "l"]].to_numpy(float)
    truth = labels[["x", "y", "z"]].to_numpy(float)
    result = solve_translation(boxes, hwl, labels["rotation_y"].to_numpy(float), P, config, image_size, reference)  # fmt: skip
    error = np.linalg.norm(result.location - truth, axis=1)
    candidate_error = np.linalg.norm(result.candidates - truth[:, None], axis=-1)
    candidate_error[~result.in_front] = np.inf
    nearest = candidate_error.min(axis=1)
    return pd.DataFrame(
        {
            "class": labels["type"].to_numpy(object),
            "error_m": error,
            "nearest_m": nearest,
            "picked_nearest": error <= nearest + 1e-9,
            "reason": result.reason,
        }
    )


def translation_summary(check: pd.DataFrame) -> pd.DataFrame:
    """Per class: n, median and 90th-percentile location error (m), the same for the
    nearest candidate, and the share of choices that were the nearest (within 1 cm, since
    several configurations give near-equal translations)."""
    rows = []
    for name, g in check.groupby("class", sort=True):
        ok = g[np.isfinite(g["error_m"])]
        rows.append(
            {
                "class": name,
                "n": len(g),
                "median_m": ok["error_m"].median(),
                "p90_m": ok["error_m"].quantile(0.9),
                "nearest_median_m": ok["nearest_m"].median(),
                "picked_nearest": ok["picked_nearest"].mean(),
                "within_1cm_of_nearest": (ok["error_m"] <= ok["nearest_m"] + 0.01).mean(),
            }
        )
    return pd.DataFrame(rows)


def thesis_fusion_config(dt: float = 0.1) -> FusionConfig:
    """Section 4.3.3's parameters; pedestrians get the cyclists' R (the camera is as poor
    for them: Table 4.2's 18 deg), a choice the thesis did not have to make."""
    cfg = FusionConfig(dt=dt)
    return replace(cfg, noise={**cfg.noise, "Pedestrian": cfg.noise["Cyclist"]})


def simulated_measurements(
    labels: pd.DataFrame,
    P: np.ndarray,
    image_size: tuple[int, int],
    seed: int = 0,
    sensors: SimulatedSensors | None = None,
    config: MonocularConfig | None = None,
) -> pd.DataFrame:
    """Tracking labels (frame, track_id, ...) -> per label the camera measurement (noisy yaw
    and dimensions, translation from the 2D box: NaN where refused) and the lidar one."""
    config, sensors = config or MonocularConfig(), sensors or SimulatedSensors()
    rng = np.random.default_rng(seed)
    labels = labels[labels["type"].isin(CLASSES) & (labels["track_id"] >= 0)].reset_index(drop=True)
    classes = labels["type"].to_numpy(object)
    true_yaw = labels["rotation_y"].to_numpy(float)
    yaw, hwl = simulate_camera(classes, true_yaw, labels[["h", "w", "l"]].to_numpy(float), rng, sensors.camera_scale)  # fmt: skip
    boxes = labels[["x1", "y1", "x2", "y2"]].to_numpy(float)
    location = solve_translation(boxes, hwl, yaw, P, config, image_size).location
    lidar_yaw, lidar_xz = simulate_lidar(true_yaw, labels[["x", "z"]].to_numpy(float), rng, sensors)
    return pd.DataFrame(
        {
            "frame_id": labels["frame"].to_numpy(np.int64),
            "track_id": labels["track_id"].to_numpy(np.int64),
            "class": classes,
            "camera_yaw": np.where(np.isfinite(location[:, 0]), yaw, np.nan),
            "camera_x": location[:, 0],
            "camera_z": location[:, 2],
            "lidar_yaw": lidar_yaw,
            "lidar_x": lidar_xz[:, 0],
            "lidar_z": lidar_xz[:, 1],
            "true_yaw": true_yaw,
            "true_x": labels["x"].to_numpy(float),
            "true_z": labels["z"].to_numpy(float),
        }
    )


def fusion_check(measurements: pd.DataFrame, config: FusionConfig) -> pd.DataFrame:
    """Camera-only measurements and fused states against the truth, one row per (label,
    source) where the camera measured: columns class, source, yaw, x, z, true_*."""
    states = fuse_sequence(measurements, config)
    keys = ["frame_id", "track_id"]
    truth = measurements[keys + ["class", "true_yaw", "true_x", "true_z", "camera_yaw", "camera_x", "camera_z"]]  # fmt: skip
    truth = truth[truth["camera_x"].notna()]
    fused = truth.merge(states[keys + ["yaw", "x", "z"]], on=keys, how="inner")
    camera = truth.rename(columns={"camera_yaw": "yaw", "camera_x": "x", "camera_z": "z"})
    columns = ["class", "source", "yaw", "x", "z", "true_yaw", "true_x", "true_z"]
    return pd.concat(
        [camera.assign(source="camera")[columns], fused.assign(source="fusion")[columns]],
        ignore_index=True,
    )


def acceleration_std_from_tracks(
    labels: pd.DataFrame, dt: float = 0.1
) -> tuple[float, float, float]:
    """RMS second differences / dt^2 of (rotation_y, x, z) over consecutive frames of each
    true track: a process noise matched to a sequence's dynamics in the camera frame (the
    thesis' 0.1 fits a straight drive; an ego turn sweeps objects sideways at metres per
    second squared)."""
    rows = labels[labels["track_id"] >= 0].sort_values(["track_id", "frame"])
    second = []
    for _, g in rows.groupby("track_id"):
        g = g[g["frame"].diff().fillna(1).to_numpy() == 1]
        if len(g) >= 3:
            d = np.diff(g[["rotation_y", "x", "z"]].to_numpy(float), 2, axis=0)
            d[:, 0] = wrap_angle(d[:, 0])
            second.append(d / dt**2)
    if not second:
        raise ValueError("acceleration_std_from_tracks: no track with 3 consecutive frames")
    rms = np.sqrt(np.mean(np.vstack(second) ** 2, axis=0))
    return float(rms[0]), float(rms[1]), float(rms[2])


def simulated_lidar_positions(
    labels: pd.DataFrame, seed: int = 0, error_m: float = 0.3
) -> np.ndarray:
    """(N, 3) the labels' bottom centres plus the thesis' uniform lidar error on x and z (the
    lidar's reference for the "lidar" criterion; y, the height, is the camera's business)."""
    rng = np.random.default_rng(seed)
    out = labels[["x", "y", "z"]].to_numpy(float).copy()
    out[:, [0, 2]] += rng.uniform(-error_m, error_m, (len(out), 2))
    return out
