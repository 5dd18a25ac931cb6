"""The ship thesis' Table 4.3 and its simulated sensors (Section 4.1.4). Table 4.2's OS, OE,
MSE_d and MSE_t are ``evaluate.metrics3d``'s (Eq. 4.8-4.9).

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

from workbench.evaluate.metrics3d import yaw_difference

# Table 4.2 (KITTI): orientation error (deg) and MSE of dimensions (m^2) per class.
TABLE_42 = {
    "Car": {"oe_deg": 2.7, "mse_d": 0.0078},
    "Cyclist": {"oe_deg": 10.0, "mse_d": 0.0066},
    "Pedestrian": {"oe_deg": 18.0, "mse_d": 0.0103},
}
KITTI_CLASS_OF = {"Car": "Car", "Van": "Car", "Cyclist": "Cyclist", "Pedestrian": "Pedestrian"}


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
                    np.degrees(yaw_difference(g["yaw"], g["true_yaw"]).mean())
                ),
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
