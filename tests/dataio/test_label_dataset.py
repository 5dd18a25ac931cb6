"""A label dataset read back refuses kept labels that a model cannot train on: a missing or
non-finite projected point, 2D box or object box names the file, the column and the label
(dropped labels may carry NaN: a corner behind the camera has no projection).

Cost: about 2 s on one test worker."""

import numpy as np
import pandas as pd
import pytest

from workbench.dataio.errors import DataFormatError
from workbench.dataio.label_dataset import read_label_dataset, write_label_dataset


def _tables():
    frame_labels = pd.DataFrame({
        "frame_id": [0, 0, 1], "object_id": [3, 4, 3], "kept": [True, False, True],
        **{f"{a}{k}": [10.0 + k, np.nan, 12.0] for k in range(9) for a in "uv"},
        "x1": [1.0, np.nan, 2.0], "y1": [1.0, np.nan, 2.0], "x2": [5.0, np.nan, 6.0], "y2": [5.0, np.nan, 6.0],
    })  # fmt: skip
    objects = pd.DataFrame({
        "object_id": [3, 4], "kept": [True, False], "cx": [0.0, np.nan], "cy": [1.0, 1.0], "cz": [0.5, 0.5],
        "sx": [1.0, 1.0], "sy": [1.0, 1.0], "sz": [1.0, 1.0], "yaw": [0.1, 0.2],
    })  # fmt: skip
    return {"objects": objects, "frame_labels": frame_labels, "sweeps": pd.DataFrame({"x": [0]})}


def _write(folder, tables):
    return write_label_dataset(folder, tables, {"images": [], "annotations": [], "categories": []}, {}, {})  # fmt: skip


def test_dropped_labels_may_hold_nan(tmp_path):
    back = read_label_dataset(_write(tmp_path / "ok", _tables()))
    assert len(back.frame_labels) == 3 and back.frame_labels["u0"].isna().sum() == 1


@pytest.mark.parametrize(
    "table, column, row, message",
    [
        ("frame_labels", "u3", 2, "frame_labels.parquet [u3]: u3 of a kept label (frame_id 1, object_id 3) is nan"),
        ("frame_labels", "x2", 0, "frame_labels.parquet [x2]: x2 of a kept label (frame_id 0, object_id 3) is inf"),
        ("objects", "sz", 0, "objects.parquet [sz]: sz of a kept label (object_id 3) is nan"),
    ],
)  # fmt: skip
def test_a_kept_label_that_is_not_finite_is_named(tmp_path, table, column, row, message):
    tables = _tables()
    tables[table].loc[row, column] = np.inf if column == "x2" else np.nan
    folder = _write(tmp_path / "bad", tables)
    with pytest.raises(DataFormatError, match=message.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(").replace(")", r"\)")):  # fmt: skip
        read_label_dataset(folder)


def test_a_missing_column_is_named(tmp_path):
    tables = _tables()
    tables["objects"] = tables["objects"].drop(columns=["yaw"])
    with pytest.raises(DataFormatError, match=r"objects.parquet: missing columns \['yaw'\]"):
        read_label_dataset(_write(tmp_path / "bad", tables))
