"""The detection source every workflow takes (``pipelines.sources``): exactly one kind,
checked fields, and ``detections_for`` against the stages it stands for.

Cost: under 1 s on one test worker."""

import json

import pandas as pd
import pytest

import data_recipes
from workbench.dataio.scene_folder import read_scene
from workbench.detect.oracle import NoisyOracle
from workbench.image_boxes import boxes_to_coco
from workbench.pipelines.scene_inputs import truth_boxes
from workbench.pipelines.sources import DetectionSource, detections_for


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({}, "got none"),
        ({"oracle": "default", "model": "m"}, "got \\['oracle', 'model'\\]"),
        ({"oracle": "easy"}, "oracle preset must be one of"),
        ({"oracle": "default", "device": "tpu"}, "device must be one of"),
        ({"oracle": "default", "threads": 0}, "threads must be >= 1"),
    ],
)
def test_a_source_is_exactly_one_checked_kind(fields, message):
    with pytest.raises(ValueError, match=message):
        DetectionSource(**fields)


def test_inputs_and_description():
    assert DetectionSource(oracle="hard").inputs == []
    assert DetectionSource(oracle="hard").describe() == "oracle:hard"
    source = DetectionSource(results="det.json")
    assert [str(p) for p in source.inputs] == ["det.json"] and source.describe() == "det.json"


@pytest.fixture(scope="module")
def reef(tmp_path_factory):
    folder = data_recipes.run(
        "reef_survey", tmp_path_factory.mktemp("reef") / "scene", preset="tiny", progress=False
    )
    scene = read_scene(folder)
    return scene, truth_boxes(scene)


def test_the_oracle_source_is_the_oracle_and_needs_truth(reef):
    scene, truth = reef
    got = detections_for(scene, DetectionSource(oracle="default"), truth)
    pd.testing.assert_frame_equal(got, NoisyOracle("default")(scene, truth))
    with pytest.raises(ValueError, match="the oracle needs truth boxes"):
        detections_for(scene, DetectionSource(oracle="default"), None)


def test_a_results_file_gives_its_boxes_back(reef, tmp_path):
    scene, truth = reef
    oracle = NoisyOracle("default")(scene, truth)
    names = {name: k + 1 for k, name in enumerate(scene.classes)}
    results = [
        {"image_id": int(r.frame_id), "category_id": names[r["class"]], "score": float(r.score),
         "bbox": boxes_to_coco([[r.x1, r.y1, r.x2, r.y2]])[0].tolist()}
        for _, r in oracle.iterrows()
    ]  # fmt: skip
    (tmp_path / "det.json").write_text(json.dumps(results))
    got = detections_for(scene, DetectionSource(results=tmp_path / "det.json"))
    assert len(got) == len(oracle)
    assert (got["class"].to_numpy() == oracle["class"].to_numpy()).all()
    for column in ("x1", "y1", "x2", "y2", "score"):
        assert got[column].to_numpy() == pytest.approx(oracle[column].to_numpy(), abs=1e-6)
