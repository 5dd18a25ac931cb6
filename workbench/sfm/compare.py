"""The SfM paper's Table I, generalised: features detected, matched, inliers and % inliers
per pipeline setting on one image pair, and, when the true relative pose is known, the
pose errors that say which setting gives the better pose, not only more inliers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd

from workbench.evaluate.poses import relative_pose_error
from workbench.sfm.two_view import TwoViewConfig, reconstruct_two_view
from workbench.structs import Camera

TABLE_COLUMNS = (
    "setting", "features1", "features2", "matched", "inliers", "inlier_pct", "points",
    "rotation_error_deg", "translation_error_deg", "status",
)  # fmt: skip


def filter_settings(base: TwoViewConfig, median: int = 9, gaussian: int = 5) -> dict:
    """The paper's four filter rows on ``base``: original, median + Gaussian, each alone."""
    return {
        "original": replace(base, median_kernel=0, gaussian_kernel=0),
        f"median {median} + Gaussian {gaussian}": replace(
            base, median_kernel=median, gaussian_kernel=gaussian
        ),
        f"median {median}": replace(base, median_kernel=median, gaussian_kernel=0),
        f"Gaussian {gaussian}": replace(base, median_kernel=0, gaussian_kernel=gaussian),
    }


def compare_settings(
    image1: np.ndarray,
    image2: np.ndarray,
    camera1: Camera,
    camera2: Camera,
    settings: dict[str, TwoViewConfig],
    T_cam2_from_cam1: np.ndarray | None = None,
) -> pd.DataFrame:
    """One row per setting (TABLE_COLUMNS): the counts of the paper's Table I, the kept
    points, and the rotation / translation-direction errors in degrees against
    ``T_cam2_from_cam1`` when given (NaN otherwise). A setting that finds no pose keeps its
    row, with the reason in ``status``."""
    rows = []
    for name, config in settings.items():
        row = dict.fromkeys(TABLE_COLUMNS, np.nan)
        row.update(setting=name, status="")
        try:
            result = reconstruct_two_view(image1, image2, camera1, camera2, config)
        except ValueError as err:
            row["status"] = str(err)
            rows.append(row)
            continue
        row.update(
            {
                k: result.counts[k]
                for k in ("features1", "features2", "matched", "inliers", "points")
            }
        )
        row["inlier_pct"] = float(result.counts["inlier_pct"])
        if T_cam2_from_cam1 is not None:
            rotation, direction = relative_pose_error(result.T_cam2_from_cam1, T_cam2_from_cam1)
            row.update(rotation_error_deg=rotation, translation_error_deg=direction)
        rows.append(row)
    return pd.DataFrame(rows, columns=list(TABLE_COLUMNS))
