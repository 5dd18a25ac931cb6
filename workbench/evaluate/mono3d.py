"""Monocular 3D box metrics of the ship thesis (Section 4.2.2, Table 4.2-4.3) and its
simulated sensors (Section 4.1.4).

- orientation score OS = mean (1 + cos d_theta) / 2 (Eq. 4.8) and the orientation error it
  implies, OE = arccos(2 OS - 1) (Section 4.4.2);
- MSE_d = mean (dw^2 + dh^2 + dl^2) / 3 and MSE_t = mean (dTx^2 + dTy^2 + dTz^2) / 3 (Eq. 4.9);
- Table 4.3's per-track columns: mean absolute angle error, MSE_x, MSE_z.

The simulated camera perturbs the true yaw and dimensions with the errors the thesis
measured for MultiBin (Table 4.2: Gaussian yaw noise whose OE equals the table's, since
E[cos d] = exp(-sigma^2 / 2) gives sigma = sqrt(-2 ln cos OE); dimension noise with the
table's MSE_d) and solves the translation from the 2D box with them; the simulated lidar is
the truth plus uniform errors of +-2 deg and +-30 cm (Section 4.1.4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

# Table 4.2 (KITTI): orientation error (deg) and MSE of dimensions (m^2) per class.
TABLE_42 = {
    "Car": {"oe_deg": 2.7, "mse_d": 0.0078},
    "Cyclist": {"oe_deg": 10.0, "mse_d": 0.0066},
    "Pedestrian": {"oe_deg": 18.0, "mse_d": 0.0103},
}
KITTI_CLASS_OF = {"Car": "Car", "Van": "Car", "Cyclist": "Cyclist", "Pedestrian": "Pedestrian"}


def angle_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b wrapped to [-pi, pi)."""
    return (np.asarray(a, float) - np.asarray(b, float) + np.pi) % (2 * np.pi) - np.pi


def orientation_score(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Eq. 4.8: mean (1 + cos(predicted - truth)) / 2."""
    return float(np.mean((1.0 + np.cos(np.asarray(predicted) - np.asarray(truth))) / 2.0))


def orientation_error_deg(score: float) -> float:
    """The thesis' OE = arccos(2 OS - 1) in degrees."""
    return math.degrees(math.acos(min(1.0, max(-1.0, 2.0 * score - 1.0))))


def mse_per_axis(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Eq. 4.9: mean over objects of the mean squared error over the 3 axes."""
    d = np.asarray(predicted, float) - np.asarray(truth, float)
    return float(np.mean(np.sum(d**2, axis=1) / 3.0))


def detection_table(rows: pd.DataFrame, by: str = "class") -> pd.DataFrame:
    """Table 4.2 per group: rows with yaw, true_yaw, h w l, true_h true_w true_l, x y z,
    true_x true_y true_z (NaN locations: refused, counted in n_refused) -> n, OS, OE (deg),
    MSE_d, MSE_t, median and 90th-percentile location error (m)."""
    out = []
    for name, group in rows.groupby(by, sort=True):
        ok = group[["x", "y", "z"]].notna().all(axis=1)
        g = group[ok]
        os_ = orientation_score(group["yaw"], group["true_yaw"])
        loc = g[["x", "y", "z"]].to_numpy(float)
        true_loc = g[["true_x", "true_y", "true_z"]].to_numpy(float)
        err = np.linalg.norm(loc - true_loc, axis=1)
        out.append(
            {
                by: name,
                "n": len(group),
                "n_refused": int((~ok).sum()),
                "OS": os_,
                "OE_deg": orientation_error_deg(os_),
                "MSE_d": mse_per_axis(
                    group[["h", "w", "l"]], group[["true_h", "true_w", "true_l"]]
                ),
                "MSE_t": mse_per_axis(loc, true_loc) if len(g) else math.nan,
                "median_m": float(np.median(err)) if len(g) else math.nan,
                "p90_m": float(np.percentile(err, 90)) if len(g) else math.nan,
            }
        )
    return pd.DataFrame(out)


def fusion_table(states: pd.DataFrame, by: str = "class") -> pd.DataFrame:
    """Table 4.3 per group and source: rows with source ("camera" | "fusion" | ...), yaw, x,
    z, true_yaw, true_x, true_z -> n, angle error (mean |d yaw|, deg), MSE_x, MSE_z."""
    out = []
    for (name, source), g in states.groupby([by, "source"], sort=True):
        out.append(
            {
                by: name,
                "source": source,
                "n": len(g),
                "angle_error_deg": float(
                    np.degrees(np.abs(angle_difference(g["yaw"], g["true_yaw"])).mean())
                ),  # fmt: skip
                "MSE_x": float(np.mean((g["x"] - g["true_x"]) ** 2)),
                "MSE_z": float(np.mean((g["z"] - g["true_z"]) ** 2)),
            }
        )
    return pd.DataFrame(out)


@dataclass(frozen=True)
class SimulatedSensors:
    """The thesis' imaginary sensors: the camera with Table 4.2's errors per class (scaled by
    camera_scale), the lidar with uniform +-lidar_angle_deg and +-lidar_position_m errors."""

    camera_scale: float = 1.0
    lidar_angle_deg: float = 2.0
    lidar_position_m: float = 0.3


def camera_noise(class_name: str, scale: float = 1.0) -> tuple[float, float]:
    """(yaw std rad, dimension std m) for a KITTI class from Table 4.2."""
    errors = TABLE_42[KITTI_CLASS_OF.get(class_name, "Car")]
    yaw_std = math.sqrt(-2.0 * math.log(math.cos(math.radians(errors["oe_deg"]))))
    return scale * yaw_std, scale * math.sqrt(errors["mse_d"])


def simulate_camera(
    classes: np.ndarray,
    yaw: np.ndarray,
    hwl: np.ndarray,
    rng: np.random.Generator,
    scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy (yaw (N,), hwl (N, 3)) as MultiBin would give them (Table 4.2's errors)."""
    noise = np.array([camera_noise(c, scale) for c in classes]).reshape(-1, 2)
    noisy_yaw = yaw + rng.standard_normal(len(yaw)) * noise[:, 0]
    noisy_hwl = np.maximum(hwl + rng.standard_normal(hwl.shape) * noise[:, 1:2], 0.1)
    return noisy_yaw, noisy_hwl


def simulate_lidar(
    yaw: np.ndarray,
    xz: np.ndarray,
    rng: np.random.Generator,
    sensors: SimulatedSensors = SimulatedSensors(),
) -> tuple[np.ndarray, np.ndarray]:
    """Section 4.1.4: (yaw, (x, z)) + uniform errors of +-2 deg and +-30 cm."""
    a = math.radians(sensors.lidar_angle_deg)
    noisy_yaw = yaw + rng.uniform(-a, a, len(yaw))
    noisy_xz = xz + rng.uniform(-sensors.lidar_position_m, sensors.lidar_position_m, xz.shape)
    return noisy_yaw, noisy_xz
