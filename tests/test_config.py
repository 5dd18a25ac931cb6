"""Configs from dicts and field-by-field overrides (``workbench.config``): known values,
nested fields, dicts of dataclasses, and errors that name the key.

Cost: under 1 s on one test worker."""

import pytest

from workbench.config import from_dict, to_dict, with_overrides
from workbench.fuse.camera_lidar import SensorNoise
from workbench.pipelines.backprojection import BackprojectConfig
from workbench.pipelines.mono3d import Mono3DConfig
from workbench.pipelines.worksite import WorksiteConfig


def test_overrides_replace_nested_fields_and_keep_the_rest():
    config = with_overrides(BackprojectConfig(), {"lift.method": "core", "merge_iou": 0.8})
    assert config.lift.method == "core" and config.merge_iou == 0.8
    assert config.lift.dense_step_px == BackprojectConfig().lift.dense_step_px
    assert config.box_fit == BackprojectConfig().box_fit
    assert with_overrides(config, {}) == config


def test_every_field_round_trips_through_a_dict():
    for cls in (BackprojectConfig, WorksiteConfig, Mono3DConfig):
        assert from_dict(cls, to_dict(cls())) == cls()


def test_a_dict_of_dataclasses_is_built_field_by_field():
    data = {"fusion": {"noise": {"default": {"camera": [0.1, 2.0, 3.0], "lidar": [0.2, 0.5, 0.5]}}}}
    config = from_dict(Mono3DConfig, data)
    noise = config.fusion.noise["default"]
    assert isinstance(noise, SensorNoise) and tuple(noise.camera) == (0.1, 2.0, 3.0)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"lift.nope": 1}, "lift.nope: unknown key"),
        ({"nope": 1}, "nope: unknown key"),
        ({"merge_iou": "high"}, "merge_iou: expected a number"),
        ({"merge_iou": 2.0}, "merge_iou must lie in [0, 1]"),
    ],
)
def test_bad_overrides_name_the_key(overrides, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        with_overrides(BackprojectConfig(), overrides)
