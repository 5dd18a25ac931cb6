"""The learned box quality: its features against hand-computed values, a fit that learns
a known dependence (hits near the camera, misses far), the file's round trip and errors,
and the lifting's range and border columns it reads.

Cost: about 2 s on one test worker."""

import json

import numpy as np
import pandas as pd
import pytest

from workbench.dataio.box_quality_file import read_box_quality, write_box_quality
from workbench.dataio.errors import DataFormatError, OutputError
from workbench.lift.box_quality import (
    BASE_FEATURES,
    feature_names,
    fit_box_quality,
    predict_quality,
    quality_features,
)

CLASSES = ("bucket", "cone")
MEANS = np.array([[0.3, 0.3, 0.35], [0.4, 0.4, 0.7]])


def _rows(rng, n):
    classes = rng.choice(CLASSES, n)
    mean = MEANS[(classes == "cone").astype(int)]
    return pd.DataFrame({
        "class": classes, "score": rng.uniform(0.3, 1, n), "n_depth_pixels": rng.integers(20, 4000, n),
        "anchor_side": rng.uniform(0.2, 1.5, n), "x1": rng.uniform(0, 300, n), "y1": rng.uniform(0, 200, n),
        "sx": mean[:, 0] * rng.uniform(0.7, 1.4, n), "sy": mean[:, 1] * rng.uniform(0.7, 1.4, n),
        "sz": mean[:, 2] * rng.uniform(0.7, 1.4, n), "range_m": rng.uniform(0.5, 5, n), "at_border": rng.random(n) < 0.1,
    }).assign(x2=lambda d: d.x1 + rng.uniform(10, 200, n), y2=lambda d: d.y1 + rng.uniform(10, 200, n))  # fmt: skip


def test_features_known_values():
    row = pd.DataFrame({"class": ["cone"], "score": [0.8], "n_depth_pixels": [500], "anchor_side": [1.0],
                        "x1": [10.0], "y1": [20.0], "x2": [60.0], "y2": [70.0], "sx": [0.4], "sy": [0.4], "sz": [1.4],
                        "range_m": [2.0], "at_border": [True]})  # fmt: skip
    names = feature_names(CLASSES)
    assert len(names) == 14 + 15 * len(CLASSES)
    f = dict(zip(names, quality_features(row, CLASSES, MEANS)[0], strict=True))
    assert f["score"] == 0.8 and f["log_depth_pixels"] == pytest.approx(np.log(501))
    assert f["depth_fill"] == pytest.approx(500 / 2500) and f["log_box_area"] == pytest.approx(
        np.log(2500)
    )
    assert f["log_short_side"] == pytest.approx(0) and f["log_height"] == pytest.approx(np.log(2)) and f["abs_log_height"] == pytest.approx(np.log(2))  # fmt: skip
    assert f["at_border"] == 1 and f["range_m_squared"] == 4
    assert f["class=cone"] == 1 and f["class=bucket"] == 0
    for base in BASE_FEATURES:  # crossed with its own class only
        assert f[f"{base}*class=cone"] == f[base] and f[f"{base}*class=bucket"] == 0


def test_a_fit_learns_that_far_boxes_miss_and_survives_its_file(rng, tmp_path):
    train = _rows(rng, 800)
    hits = train["range_m"].to_numpy() < 3.0  # measurable only near the camera
    quality = fit_box_quality(quality_features(train, CLASSES, MEANS), hits, CLASSES, MEANS, 1.0, sources=("a",))  # fmt: skip
    test = _rows(rng, 400)
    p = predict_quality(quality, test)
    assert np.all((p >= 0) & (p <= 1))
    near, far = test["range_m"] < 2.5, test["range_m"] > 3.5
    assert p[near].min() > 0.5 > p[far].max()
    path = write_box_quality(tmp_path / "quality.json", quality)
    back = read_box_quality(path)
    np.testing.assert_allclose(predict_quality(back, test), p, rtol=1e-9)  # 12 digits in the file
    assert back.classes == CLASSES and back.sources == ("a",)
    # Only a box quality file the workbench wrote is replaced.
    other = tmp_path / "other.json"
    other.write_text("{}")
    with pytest.raises(OutputError, match="other.json"):
        write_box_quality(other, quality)
    assert other.read_text() == "{}"


def test_errors(rng, tmp_path):
    rows = _rows(rng, 20)
    with pytest.raises(ValueError, match=r"lacks the columns \['range_m'\]"):
        quality_features(rows.drop(columns="range_m"), CLASSES, MEANS)
    with pytest.raises(ValueError, match=r"classes \['hard_hat'\] are not the model's"):
        quality_features(rows.assign(**{"class": "hard_hat"}), CLASSES, MEANS)
    with pytest.raises(ValueError, match="a row without a box"):
        quality_features(rows.assign(sx=np.nan), CLASSES, MEANS)
    with pytest.raises(ValueError, match="need both hits and misses"):
        fit_box_quality(quality_features(rows, CLASSES, MEANS), np.ones(20, bool), CLASSES, MEANS)
    quality = fit_box_quality(quality_features(rows, CLASSES, MEANS), np.arange(20) % 2 == 0, CLASSES, MEANS)  # fmt: skip
    path = write_box_quality(tmp_path / "q.json", quality)
    data = json.loads(path.read_text())
    for change, key in [({"written_by": "x"}, "written_by"), ({"std": data["std"][:-1]}, "std"),
                        ({"std": [0.0] * len(data["std"])}, "std"), ({"size_means": [[0.3, 0.3]] * 2}, "size_means"),
                        ({"bias": "1"}, "bias")]:  # fmt: skip
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps({**data, **change}))
        with pytest.raises(DataFormatError, match=rf"bad.json \[{key}\]"):
            read_box_quality(bad)
    bad.write_text(json.dumps({**data, "features": ["x"] * len(data["features"])}))
    with pytest.raises(ValueError, match="not this workbench's"):
        predict_quality(read_box_quality(bad), rows)
