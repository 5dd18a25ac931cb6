"""Multi-view merge (fuse.merge): union-find over same-class pairs above the IoU threshold.

Cost: under 1 s on one test worker."""

import numpy as np
import pandas as pd
import pytest

from workbench.fuse.merge import merge_views


def test_merge_union_find_and_threshold():
    rows = []
    for k, (c, cls) in enumerate(
        [
            ((0, 0, 0), "a"),
            ((0.05, 0, 0), "a"),
            ((0.1, 0, 0), "a"),
            ((5, 0, 0), "a"),
            ((0, 0, 0), "b"),
        ]
    ):
        rows.append(
            {
                "det_id": k,
                "frame_id": k,
                "class": cls,
                "score": 0.5 + 0.1 * k,
                "cx": c[0],
                "cy": c[1],
                "cz": c[2],
                "sx": 1.0,
                "sy": 1.0,
                "sz": 1.0,
                "faces": np.zeros(0, np.int64),
            }
        )
    merged = merge_views(pd.DataFrame(rows), 0.6, from_faces=False)
    a = merged[merged["class"] == "a"].sort_values("cx")
    assert len(a) == 2 and a.iloc[0]["n_members"] == 3  # chained through the middle box
    assert a.iloc[0]["sx"] == pytest.approx(1.1) and a.iloc[0]["score"] == pytest.approx(0.6)
    assert len(merged[merged["class"] == "b"]) == 1  # other classes never merge
    strict = merge_views(pd.DataFrame(rows), 0.95, from_faces=False)
    assert len(strict) == 5
