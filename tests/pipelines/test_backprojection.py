"""The back-projection pipeline: typed results, the method comparison, the output folder.

Cost: about 20 s on one test worker."""

import numpy as np
import pandas as pd
import pytest

import data_recipes
from workbench.box_table import boxes_from_table
from workbench.boxes import iou_3d_matrix
from workbench.dataio.scene_folder import read_scene
from workbench.detect.oracle import NoisyOracle
from workbench.lift.config import LiftConfig
from workbench.pipelines.backprojection import BackprojectConfig, truth_boxes
from workbench.pipelines.backprojection import run as run_backprojection


@pytest.mark.slow
def test_clean_reef_perfect_oracle_finds_every_object_once(tmp_path):
    # The clean reef (the default's area, image size and 28 colonies, but separated and with
    # true face labels), flown over its first survey line (45 stereo positions, 90 frames)
    # rather than all five: the objects seen there from 3 views or more must each be found
    # once by the whole class component.
    scene = read_scene(
        data_recipes.run(
            "reef_survey", tmp_path / "reef", preset="clean", progress=False, max_frames=45
        )
    )
    truth = truth_boxes(scene)
    det = NoisyOracle("perfect")(scene, truth)
    result = run_backprojection(
        BackprojectConfig(LiftConfig(method="faces_cc_whole"), 0.6), scene, det, truth
    )
    objects, counts = result.objects, result.evaluation.counts
    views = truth.groupby("object_id")["frame_id"].nunique()
    seen = scene.truth[scene.truth["object_id"].isin(views[views >= 3].index)]
    assert len(seen) >= 5
    ious = iou_3d_matrix(boxes_from_table(seen), boxes_from_table(objects))
    assert np.all(ious.max(axis=1) >= 0.7)
    assert np.all((ious >= 0.25).sum(axis=1) == 1)  # found once: no duplicates
    assert counts["duplicated"] == 0 and counts["missed"] == 0


def test_cli_backproject_writes_outputs(tmp_path, capsys):
    from workbench.cli import main

    scene_dir = data_recipes.run("reef_survey", tmp_path / "reef", preset="tiny", progress=False)
    assert (
        main(
            [
                "backproject",
                str(scene_dir),
                "--oracle",
                "perfect",
                "--method",
                "faces_cc",
                "--out",
                str(tmp_path / "bp"),
            ]
        )
        == 0
    )
    objects = pd.read_parquet(tmp_path / "bp" / "objects.parquet")
    for column in (
        "scene",
        "object_id",
        "class",
        "cx",
        "cy",
        "cz",
        "sx",
        "sy",
        "sz",
        "yaw",
        "R",
        "score",
        "n_views",
        "member_det_ids",
    ):
        assert column in objects.columns
    assert (tmp_path / "bp" / "view_boxes.parquet").is_file() and (
        tmp_path / "bp" / "summary.json"
    ).is_file()
    assert "map_reprojected" in capsys.readouterr().out


@pytest.fixture(scope="module")
def tiny_reef(tmp_path_factory):
    scene = read_scene(
        data_recipes.run(
            "reef_survey", tmp_path_factory.mktemp("reef") / "reef", preset="tiny", progress=False
        )
    )
    truth = truth_boxes(scene)
    return scene, truth, NoisyOracle("default")(scene, truth)


def test_result_is_typed_and_its_summary_matches_its_tables(tiny_reef):
    scene, truth, det = tiny_reef
    result = run_backprojection(BackprojectConfig(LiftConfig("faces_cc"), 0.6), scene, det, truth)
    assert len(result.view_boxes) == len(det) and result.n_objects == len(result.objects)
    summary = result.summary()
    assert list(summary) == [
        "config", "rays", "n_view_boxes", "n_objects", "map_2d", "map_reprojected",
        "map_reprojected_visible", "ap3d_25", "ap3d_50", "counts",
    ]  # fmt: skip
    assert summary["map_reprojected"] == result.evaluation.map_reprojected.iloc[-1]["mean"]
    per = result.evaluation.ap_3d
    assert result.ap3d_50 == per[(per.iou_threshold == 0.5) & (per.n_gt > 0)]["ap"].mean()
    no_truth = run_backprojection(BackprojectConfig(LiftConfig("core")), scene, det)
    assert no_truth.evaluation is None and no_truth.map_2d is None
    assert "map_2d" not in no_truth.summary()


def test_compare_methods_equals_the_runs_one_by_one(tiny_reef):
    from workbench.pipelines.backprojection import compare_methods, mesh_index

    scene, truth, det = tiny_reef
    mesh = mesh_index(scene)
    table = compare_methods(scene, det, truth, ("core", "faces_cc"), (0.6, 0.8), mesh=mesh)
    assert list(table["method"]) == ["core", "faces_cc"] * 2
    assert list(table["merge_iou"]) == [0.6, 0.6, 0.8, 0.8]
    for row in table.itertuples():
        config = BackprojectConfig(LiftConfig(row.method), row.merge_iou)
        one = run_backprojection(config, scene, det, truth, mesh)
        assert (row.map_reprojected, row.ap3d_50, row.found) == (
            one.map_reprojected,
            one.ap3d_50,
            one.evaluation.counts["found"],
        )
        at_50 = one.evaluation.map_2d.set_index("class").loc["mAP", "AP@0.5"]
        assert row.map_2d_50 == at_50


def test_write_and_read_back(tiny_reef, tmp_path):
    from workbench.dataio.backprojection import read_backprojection
    from workbench.pipelines.backprojection import write

    scene, truth, det = tiny_reef
    result = run_backprojection(BackprojectConfig(), scene, det, truth)
    write(result, tmp_path / "bp", [scene.root])
    back = read_backprojection(tmp_path / "bp")
    pd.testing.assert_frame_equal(
        back.tables["objects"].drop(columns=["member_det_ids", "member_frame_ids", "R"]),
        result.objects.drop(columns=["member_det_ids", "member_frame_ids", "R"]),
    )
    assert [list(f) for f in back.tables["view_boxes"]["faces"]] == [
        list(f) for f in result.view_boxes["faces"]
    ]
    assert back.summary["counts"] == result.evaluation.counts
    assert set(back.tables) == {"view_boxes", "objects", "map_2d", "map_reprojected",
                                "map_reprojected_visible", "ap_3d"}  # fmt: skip


def test_cli_with_a_results_file_equals_the_same_detections_in_python(tiny_reef, tmp_path):
    import json

    from workbench.cli import main
    from workbench.pipelines.backprojection import write

    scene, truth, det = tiny_reef
    index = {name: k + 1 for k, name in enumerate(scene.classes)}
    results = [
        {
            "image_id": int(r.frame_id),
            "category_id": index[r["class"]],
            "score": float(r.score),
            "bbox": [float(r.x1) + 0.5, float(r.y1) + 0.5, float(r.x2 - r.x1), float(r.y2 - r.y1)],
        }
        for _, r in det.iterrows()
    ]  # fmt: skip  (COCO measures from the pixel's corner, the workbench from its centre)
    (tmp_path / "results.json").write_text(json.dumps(results))
    args = ["backproject", str(scene.root), "--detections", str(tmp_path / "results.json")]
    assert main([*args, "--out", str(tmp_path / "cli")]) == 0
    python = run_backprojection(
        BackprojectConfig(), scene, det.assign(det_id=range(len(det))), truth
    )
    write(python, tmp_path / "py")
    for name in ("objects", "view_boxes"):
        a = pd.read_parquet(tmp_path / "cli" / f"{name}.parquet")
        b = pd.read_parquet(tmp_path / "py" / f"{name}.parquet")
        pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-9)
    results[0]["category_id"] = 99
    (tmp_path / "results.json").write_text(json.dumps(results))
    assert main([*args, "--out", str(tmp_path / "bad")]) == 2


@pytest.mark.parametrize("method", ["core", "faces_cc"])
def test_casting_in_frame_batches_on_processes_equals_one_call(tiny_reef, method):
    from workbench.executors import ProcessExecutor, SerialExecutor
    from workbench.lift.backproject import backproject
    from workbench.pipelines.backprojection import mesh_index
    from workbench.pipelines.casting import cast_in_batches, frame_batches

    scene, _, detections = tiny_reef
    lift = LiftConfig(method)
    expected, expected_rays = backproject(scene, detections, mesh_index(scene), lift)
    assert len(frame_batches(detections, 3)) == -(-detections["frame_id"].nunique() // 3)
    for executor in (SerialExecutor(), ProcessExecutor(2)):
        table, rays = cast_in_batches(scene.root, detections, lift, executor, frames_per_task=3)
        pd.testing.assert_frame_equal(table, expected)
        assert rays == expected_rays
    with pytest.raises(ValueError, match="frames_per_task"):
        frame_batches(detections, 0)


def test_main_reads_runs_and_writes_what_the_command_writes(tmp_path, capsys):
    """``main`` is the whole workflow; the command is parse -> config -> main -> print, and
    --config reaches every field (box_fit here), with flags on top of the file."""
    import json

    from workbench.cli import main as cli
    from workbench.dataio.backprojection import read_backprojection
    from workbench.dataio.summary_json import json_ready
    from workbench.pipelines import backprojection as bp
    from workbench.pipelines.sources import DetectionSource

    scene_dir = data_recipes.run("reef_survey", tmp_path / "reef", preset="tiny", progress=False)
    config = BackprojectConfig(LiftConfig(method="core"), 0.6, box_fit="aabb")
    run = bp.main(config, scene_dir, tmp_path / "main", DetectionSource(oracle="perfect"))
    written = read_backprojection(tmp_path / "main")
    assert written.summary == json_ready(run.result.summary())
    assert run.inputs.scene.name == read_scene(scene_dir).name
    (tmp_path / "config.json").write_text(json.dumps({"lift": {"method": "faces"}, "box_fit": "aabb"}))  # fmt: skip
    args = ["backproject", str(scene_dir), "--oracle", "perfect", "--config", str(tmp_path / "config.json")]  # fmt: skip
    assert cli([*args, "--method", "core", "--out", str(tmp_path / "cli"), "--quiet"]) == 0
    from_cli = read_backprojection(tmp_path / "cli")
    assert from_cli.summary == written.summary  # the flag's method over the file's
    for name, table in written.tables.items():
        pd.testing.assert_frame_equal(from_cli.tables[name], table)
    (tmp_path / "bad.json").write_text(json.dumps({"lift": {"methd": "core"}}))
    capsys.readouterr()
    assert cli(["backproject", str(scene_dir), "--oracle", "perfect", "--config",
                str(tmp_path / "bad.json"), "--out", str(tmp_path / "bad")]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "bad.json" in err and "lift: unknown keys ['methd']" in err
    assert not (tmp_path / "bad").exists()
