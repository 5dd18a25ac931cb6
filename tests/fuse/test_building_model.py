"""The building model: spawn, merge above IoU_vol 0.5 only within a class, running-mean
boxes, moving classes kept out, the event log.

Cost: under 1 s on one test worker."""

import numpy as np
import pytest

from workbench.fuse.building_model import BuildingModel, ModelUpdateConfig


def test_spawn_merge_update_drop():
    model = BuildingModel("s")
    assert model.spawn(3, 0, "bucket", [1, 0, 0.15], [0.3, 0.3, 0.3], 0.0, n_detections=3, first_frame=1) == 0  # fmt: skip
    # Same class, IoU (0.28 / 0.32 overlap along x: 0.875 / 1.125 > 0.5): merged.
    assert model.spawn(5, 1, "bucket", [1.02, 0, 0.15], [0.3, 0.3, 0.3], 0.0) == 0
    # Another class at the same place, and a far bucket: new objects.
    assert model.spawn(6, 2, "safety_cone", [1, 0, 0.15], [0.3, 0.3, 0.3], 0.0) == 1
    assert model.spawn(6, 3, "bucket", [3, 0, 0.15], [0.3, 0.3, 0.3], 0.0) == 2
    assert model.update(7, 0, [1.04, 0, 0.15], [0.3, 0.3, 0.3]) == 0
    assert model.update(7, 99, [0, 0, 0], [1, 1, 1]) is None  # a track without an object
    model.drop(9, 0)
    table = model.table()
    first = table.iloc[0]
    assert first["cx"] == pytest.approx(np.mean([1.0, 1.02, 1.04]))
    assert first["track_ids"] == [0, 1] and first["n_detections"] == 5
    assert (first["first_frame"], first["last_frame"]) == (1, 7)
    assert list(model.event_table()["event"]) == ["spawned", "merged", "spawned", "spawned", "updated", "dropped"]  # fmt: skip
    assert len(table) == 3


def test_merge_needs_iou_above_the_threshold_and_can_be_off():
    model = BuildingModel("s")
    model.spawn(0, 0, "bin", [0, 0, 0.5], [1, 1, 1], 0.0)
    # Shifted by 0.5: IoU = 0.5 / 1.5 = 1/3, below 0.5.
    assert model.spawn(1, 1, "bin", [0.5, 0, 0.5], [1, 1, 1], 0.0) == 1
    off = BuildingModel("s", ModelUpdateConfig(merging=False))
    off.spawn(0, 0, "bin", [0, 0, 0.5], [1, 1, 1], 0.0)
    assert off.spawn(1, 1, "bin", [0, 0, 0.5], [1, 1, 1], 0.0) == 1


def test_moving_classes_never_enter_the_model():
    model = BuildingModel("s")
    assert model.spawn(0, 0, "person", [0, 0, 0.9], [0.5, 0.4, 1.8], 0.0) is None
    assert len(model) == 0 and model.table().empty and model.event_table().empty
    with pytest.raises(ValueError, match="merge_iou"):
        ModelUpdateConfig(merge_iou=1.5)
