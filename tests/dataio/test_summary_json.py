"""Summaries as strict JSON (no bare NaN, floats without representation noise, numpy types
as Python numbers) and numbers for a person ("not measured" instead of nan).

Cost: under 1 s on one test worker."""

import json

import numpy as np
import pandas as pd
import pytest

from workbench.dataio.outputs import read_output_folder, write_output_folder
from workbench.dataio.summary_json import json_ready, measured, summary_text


def _strict(text):
    def refuse(constant):
        raise ValueError(f"not strict JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def test_values_become_strict_json():
    summary = {
        "precision": 0.1 + 0.2, "one": 1.0000000000000002, "missing": float("nan"),
        "big": np.float64(123456789.125), "count": np.int64(7), "flag": np.bool_(True),
        "nested": {"inf": float("inf"), "list": [np.float32(0.5), None, "text"]},
        "array": np.array([1.5, np.nan]), 3: "key made text",
    }  # fmt: skip
    back = _strict(summary_text(summary))
    assert back == {
        "precision": 0.3, "one": 1.0, "missing": None, "big": 123456789.125, "count": 7,
        "flag": True, "nested": {"inf": None, "list": [0.5, None, "text"]},
        "array": [1.5, None], "3": "key made text",
    }  # fmt: skip
    assert isinstance(json_ready(np.int64(3)), int) and isinstance(json_ready(np.float32(2)), float)
    assert summary_text({}) == "{}\n"


def test_numbers_for_a_person():
    assert measured(0.12345, ".3f") == "0.123"
    assert measured(3, ".1f", " cm") == "3.0 cm"
    assert measured(float("nan"), ".3f") == "not measured"
    assert measured(None, ".3f", missing="no truth") == "no truth"
    assert measured(np.inf, ".2f", " deg") == "not measured"


def test_an_output_summary_with_nothing_to_score_is_strict(tmp_path):
    table = pd.DataFrame({"frame_id": [0], "x": [1.0]})
    out = write_output_folder(tmp_path / "out", "localisation", {"poses": table}, {"median_rotation_error_deg": float("nan"), "n_localised": 0})  # fmt: skip
    assert _strict((out / "summary.json").read_text()) == {"median_rotation_error_deg": None, "n_localised": 0}  # fmt: skip
    assert read_output_folder(out, "localisation").summary["median_rotation_error_deg"] is None


def test_errors_text_says_why_there_is_no_error():
    from workbench.pipelines.localisation import errors_text

    assert errors_text({"n_localised": 0, "median_rotation_error_deg": float("nan"), "median_translation_error_cm": float("nan")}) == "no frame localised, so no camera error to measure"  # fmt: skip
    assert errors_text({"n_localised": 2, "median_rotation_error_deg": 1.234, "median_translation_error_cm": 5.67}) == "median error 1.23 deg, 5.7 cm"  # fmt: skip


@pytest.mark.parametrize("value", [float("nan"), None])
def test_missing_values_read_back_as_none(value):
    assert _strict(summary_text({"v": value})) == {"v": None}
