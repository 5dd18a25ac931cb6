"""A learned quality score for lifted 3D boxes: the probability that a box of the geometric
lifting overlaps its object by IoU_vol 0.5 or more, from what the lifting itself knows of
it: the detection's 2D score, its depth pixels (how many, and what share of the 2D box),
its range, its size against its class's mean, whether its 2D box touches the image border,
and the class (one-hot, and crossed with each of those, so that each class weighs them its
own way). A logistic regression (scikit-learn) on standardised features, fitted on training
sequences' lifted boxes against their objects' true boxes
(``pipelines.box_quality``); per-frame 3D AP ranks the boxes by it instead of the 2D score,
so boxes the depth cannot support (objects at the sensor's range, half hidden, cut by the
border) fall below the ones it measures. The idea is IoU-aware scoring (Jiang et al.,
"Acquisition of Localization Confidence", 2018), here on hand-made features: a few
thousand boxes train it in seconds.

    features = quality_features(lifted, quality.classes, quality.size_means)   # (N, F)
    quality = fit_box_quality(features, hits, classes, size_means, regularisation=0.1)
    score_3d = predict_quality(quality, lifted)                                # (N,)
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from workbench.structs import BoxQuality

BASE_FEATURES = (
    "score", "log_depth_pixels", "depth_fill", "log_anchor_side",
    "abs_log_short_side", "abs_log_long_side", "abs_log_height",
    "log_short_side", "log_long_side", "log_height",
    "at_border", "log_box_area", "range_m", "range_m_squared",
)  # fmt: skip
NEEDED = ("class", "score", "n_depth_pixels", "anchor_side", "x1", "y1", "x2", "y2", "sx", "sy", "sz", "range_m", "at_border")  # fmt: skip


def feature_names(classes: tuple[str, ...]) -> tuple[str, ...]:
    """The F = 14 + 15 C feature names: the base features, the class one-hot, then each base
    feature times each class's indicator."""
    hot = tuple(f"class={c}" for c in classes)
    crossed = tuple(f"{f}*class={c}" for f in BASE_FEATURES for c in classes)
    return (*BASE_FEATURES, *hot, *crossed)


def quality_features(lifted: pd.DataFrame, classes: tuple[str, ...], size_means: np.ndarray) -> np.ndarray:  # fmt: skip
    """(N, F) the features of N lifted boxes (rows of ``lift.rgbd.lift_detections``' table
    with a box: ``NEEDED`` columns), ``classes`` (C,) and their mean sizes (C, 3) (length,
    width, height). Raises ValueError for a missing column, a class not in ``classes`` or
    a row without a box."""
    missing = [c for c in NEEDED if c not in lifted.columns]
    if missing:
        raise ValueError(f"box quality: the lifted table lacks the columns {missing}")
    names = lifted["class"].astype(str).to_numpy()
    index = {c: k for k, c in enumerate(classes)}
    unknown = sorted(set(names) - set(index))
    if unknown:
        raise ValueError(f"box quality: classes {unknown} are not the model's {list(classes)}")
    code = np.array([index[n] for n in names], np.int64)
    size = lifted[["sx", "sy", "sz"]].to_numpy(float)
    if not np.all(np.isfinite(size)) or not np.all(size > 0):
        raise ValueError("box quality: a row without a box (refused detections have none)")
    mean = np.asarray(size_means, float)[code]
    footprint, mean_footprint = np.sort(size[:, :2], axis=1), np.sort(mean[:, :2], axis=1)
    ratio = np.log(np.column_stack([footprint, size[:, 2]]) / np.column_stack([mean_footprint, mean[:, 2]]))  # fmt: skip
    area = np.maximum((lifted["x2"] - lifted["x1"]).to_numpy(float) * (lifted["y2"] - lifted["y1"]).to_numpy(float), 1.0)  # fmt: skip
    pixels = lifted["n_depth_pixels"].to_numpy(float)
    range_m = lifted["range_m"].to_numpy(float)
    base = np.column_stack([
        lifted["score"].to_numpy(float), np.log1p(pixels), pixels / area,
        np.log(np.maximum(lifted["anchor_side"].to_numpy(float), 1e-6)),
        np.abs(ratio), ratio, lifted["at_border"].to_numpy(float), np.log(area), range_m, range_m**2,
    ])  # fmt: skip
    hot = np.zeros((len(lifted), len(classes)))
    hot[np.arange(len(lifted)), code] = 1.0
    crossed = (base[:, :, None] * hot[:, None, :]).reshape(len(lifted), -1)
    return np.column_stack([base, hot, crossed])


def fit_box_quality(
    features: np.ndarray,
    hits: np.ndarray,
    classes: tuple[str, ...],
    size_means: np.ndarray,
    regularisation: float = 0.1,
    iou: float = 0.5,
    sources: tuple[str, ...] = (),
) -> BoxQuality:
    """The logistic regression of ``hits`` (N,) bool (the box reached ``iou`` with its
    object) on ``features`` (N, F), standardised; ``regularisation`` is scikit-learn's C
    (the inverse of the L2 penalty's weight)."""
    from sklearn.linear_model import LogisticRegression  # heavy: only fitting needs it

    features, hits = np.asarray(features, float), np.asarray(hits, bool)
    if len(features) != len(hits) or features.ndim != 2:
        raise ValueError(f"box quality: features {features.shape} and hits {hits.shape} differ")
    if hits.all() or not hits.any():
        raise ValueError("box quality: the training boxes need both hits and misses")
    mean, std = features.mean(axis=0), features.std(axis=0)
    std = np.where(std > 1e-12, std, 1.0)  # a constant feature (a class absent) weighs nothing
    model = LogisticRegression(C=regularisation, max_iter=5000)
    model.fit((features - mean) / std, hits)
    return BoxQuality(tuple(classes), feature_names(tuple(classes)), mean, std, model.coef_[0], float(model.intercept_[0]),
                      np.asarray(size_means, float), float(iou), float(regularisation), tuple(sources))  # fmt: skip


def predict_quality(quality: BoxQuality, lifted: pd.DataFrame) -> np.ndarray:
    """(N,) the probability that each lifted box (rows with a box) reaches the model's IoU."""
    if quality.features != feature_names(quality.classes):
        raise ValueError("box quality: the model's features are not this workbench's (written by another version?)")  # fmt: skip
    features = quality_features(lifted, quality.classes, quality.size_means)
    z = ((features - quality.mean) / quality.std) @ quality.weights + quality.bias
    return 1.0 / (1.0 + np.exp(-z))
