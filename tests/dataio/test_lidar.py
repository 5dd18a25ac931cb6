"""Lidar scans beside a scene folder: round trip and clear errors.

Cost: under 1 s on one test worker."""

import numpy as np
import pandas as pd
import pytest

from workbench.dataio.errors import DataFormatError
from workbench.dataio.lidar import read_scan, read_scan_index, write_scan, write_scan_index


def test_round_trip_and_world_points(tmp_path):
    points = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    T = np.eye(4)
    T[:3, 3] = [10, 0, 1]
    rel = write_scan(tmp_path, 3, points, [7, -1])
    write_scan_index(tmp_path, [(3, 0.3, rel, T)])
    index = read_scan_index(tmp_path)
    scan = read_scan(tmp_path, index.iloc[0])
    np.testing.assert_array_equal(scan.points, points)
    assert scan.truth_instance.tolist() == [7, -1] and scan.frame_id == 3
    np.testing.assert_allclose(scan.points_world(), points + [10, 0, 1])
    assert read_scan_index(tmp_path / "nothing") is None


def test_paths_stay_inside_and_bad_scans_are_named(tmp_path):
    write_scan_index(tmp_path, [(0, 0.0, "../outside.npz", np.eye(4))])
    row = read_scan_index(tmp_path).iloc[0]
    with pytest.raises(DataFormatError, match=r"\.\."):
        read_scan(tmp_path, row)
    (tmp_path / "lidar" / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(DataFormatError, match="cannot read lidar scan"):
        read_scan(tmp_path, {**row.to_dict(), "path": "lidar/bad.npz"})
    rel = write_scan(tmp_path, 1, np.array([[np.nan, 0, 0]]))
    with pytest.raises(DataFormatError, match="not finite"):
        read_scan(tmp_path, {**row.to_dict(), "path": rel})
    pd.DataFrame({"frame_id": [0]}).to_parquet(tmp_path / "lidar" / "index.parquet")
    with pytest.raises(DataFormatError, match="timestamp"):
        read_scan_index(tmp_path)


@pytest.mark.parametrize(("scale", "unit"), [(1000.0, "millimetres"), (0.001, "kilometres")])
def test_a_scan_in_another_unit_is_named(tmp_path, scale, unit):
    """Points 20-80 m away read back; the same points in millimetres (or kilometres) are
    refused with the file, the key and the likely cause."""
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(200, 3))
    points = directions / np.linalg.norm(directions, axis=1, keepdims=True) * rng.uniform(20, 80, (200, 1))  # fmt: skip
    good = write_scan(tmp_path, 0, points)
    bad = write_scan(tmp_path, 1, points * scale)
    write_scan_index(tmp_path, [(0, 0.0, good, np.eye(4)), (1, 0.1, bad, np.eye(4))])
    index = read_scan_index(tmp_path)
    assert len(read_scan(tmp_path, index.iloc[0]).points) == 200
    with pytest.raises(
        DataFormatError, match=rf"000001\.npz.*\[points\].*are the points in {unit}\?"
    ):
        read_scan(tmp_path, index.iloc[1])
