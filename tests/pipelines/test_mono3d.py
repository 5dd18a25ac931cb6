"""The ship thesis' chain on a short generated harbour sequence: with perfect 2D boxes and
the true yaw and dimensions the camera's translations land on the truth (the geometry is
exact) and the lidar narrows them further; the fusion over tracks; the written output, the
command with its recording; MultiBin trained for an epoch.

Cost: about 8 s on one test worker."""

import json

import numpy as np
import pandas as pd
import pytest

import data_recipes
from workbench.cli import main
from workbench.dataio.scene_folder import read_scene
from workbench.lift import mono_frame
from workbench.pipelines import mono3d, mono3d_eval
from workbench.pipelines.scene_inputs import oracle_detections
from workbench.transforms import wrap_angle


@pytest.fixture(scope="module")
def harbour(tmp_path_factory):
    root = tmp_path_factory.mktemp("harbour")
    folder = data_recipes.run("harbour", root / "s0", preset="tiny", seed=0, n_frames=12, progress=False)  # fmt: skip
    scene = read_scene(folder, load_mesh=False)
    return root, folder, scene


def run_with_truth(scene, use_lidar, projected=True):
    detections = mono3d_eval.projected_truth_detections(scene) if projected else oracle_detections(scene, "perfect")  # fmt: skip
    estimator = mono3d_eval.TruthEstimator(scene)
    config = mono3d.Mono3DConfig(use_lidar=use_lidar)
    frames = {f.frame_id: f for f in scene.frames}
    rows = []
    for frame_id, dets in detections.groupby("frame_id"):
        points = None
        if use_lidar:
            from workbench.dataio.lidar import read_scan, read_scan_index

            index = read_scan_index(scene.root)
            points = read_scan(scene.root, index[index["frame_id"] == frame_id].iloc[0]).points_world()  # fmt: skip
        rows.append(mono3d.lift_frame(frames[frame_id], np.zeros((1, 1, 3), np.uint8), dets, estimator, config, points))  # fmt: skip
    return mono3d_eval.match_truth(scene, pd.concat(rows, ignore_index=True))


def test_true_yaw_and_dimensions_give_the_true_position(harbour):
    _, _, scene = harbour
    matched = run_with_truth(scene, use_lidar=True)
    ok = matched[(matched["reason"] == "") & (matched["truth_object_id"] >= 0)]
    assert len(ok) > 10
    np.testing.assert_allclose(wrap_angle(ok["yaw"] - ok["true_yaw"]), 0, atol=1e-6)
    np.testing.assert_allclose(ok[["sx", "sy", "sz"]], ok[["true_sx", "true_sy", "true_sz"]], atol=1e-9)  # fmt: skip
    error = np.linalg.norm(ok[["cx", "cy", "cz"]].to_numpy() - ok[["true_cx", "true_cy", "true_cz"]].to_numpy(), axis=1)  # fmt: skip
    # The projected true box satisfies the constraint exactly: an untruncated object's
    # translation is the truth (the chosen configuration fits with zero error).
    inside = (ok["x1"] > 0) & (ok["y1"] > 0) & (ok["x2"] < 319) & (ok["y2"] < 179)
    assert inside.sum() > 10
    np.testing.assert_allclose(error[inside.to_numpy()], 0.0, atol=1e-6)
    lidar = ok[ok["lidar_cx"].notna()]
    assert len(lidar) > 5
    lidar_error = np.linalg.norm(lidar[["lidar_cx", "lidar_cy"]].to_numpy() - lidar[["true_cx", "true_cy"]].to_numpy(), axis=1)  # fmt: skip
    # The box fitted to the lidar's points (its own yaw from the footprint): within a metre
    # for most; far objects with a few dozen points on one face can miss by more.
    assert np.median(lidar_error) < 1.0


def test_refusals_have_reasons_and_evaluation_has_every_source(harbour):
    _, _, scene = harbour
    matched = run_with_truth(scene, use_lidar=True)
    refused = matched[matched["reason"] != ""]
    assert refused["cx"].isna().all()
    assert matched.loc[matched["lidar_cx"].isna(), "lidar_reason"].str.len().gt(0).all()
    table = mono3d_eval.evaluation_table(matched)
    assert set(table["source"]) <= {"camera", "lidar_choice", "lidar", "fusion"}
    assert {"camera", "lidar"} <= set(table["source"])
    assert table.loc[table["class"] == "buoy", "OS"].isna().all()  # round: no orientation


def test_the_command_writes_records_refuses_and_repeats(harbour, tmp_path, capsys):
    root, folder, _ = harbour
    config = tmp_path / "quick.json"
    config.write_text(json.dumps({"epochs": 1, "batch_size": 8, "warmup_steps": 1, "threads": 1,
                                  "crop_size": 32, "dims_hidden": 16, "orientation_hidden": 16,
                                  "backbone": {"widths": [8, 8, 8, 8], "blocks": [1, 1, 1, 1],
                                               "stem_channels": 8, "pyramid_channels": 8}}))  # fmt: skip
    other = data_recipes.run("harbour", root / "s1", preset="tiny", seed=1, progress=False)
    model = tmp_path / "multibin"
    code = main(["train", "multibin", str(other), "--val", str(folder), "--out", str(model),
                 "--config", str(config), "--quiet", "--record", str(tmp_path / "train.rrd")])  # fmt: skip
    assert code == 0 and (tmp_path / "train.rrd").stat().st_size > 0
    manifest = json.loads((model / "manifest.json").read_text())
    assert manifest["task"] == "multibin" and manifest["n_train_samples"] > 0
    assert {"OS", "OE_deg", "MSE_d"} <= set(manifest["history"][-1]["validation"])
    assert len(manifest["config"]["mean_dims"]) == len(manifest["config"]["classes"])
    out, rrd = tmp_path / "out", tmp_path / "run.rrd"
    code = main(["mono3d", str(folder), "--multibin", str(model), "--lidar", "--oracle", "perfect",
                 "--out", str(out), "--record", str(rrd), "--quiet"])  # fmt: skip
    assert code == 0 and rrd.stat().st_size > 10_000
    for name in ("boxes.parquet", "states.parquet", "evaluation.parquet", "summary.json"):
        assert (out / name).is_file()
    first = (out / "boxes.parquet").read_bytes()
    assert main(["mono3d", str(folder), "--multibin", str(model), "--lidar", "--oracle", "perfect", "--out", str(out), "--quiet"]) == 0  # fmt: skip
    assert (out / "boxes.parquet").read_bytes() == first  # same config, same bytes
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lidar"] is True and summary["n_detections"] > 0
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    assert main(["mono3d", str(folder), "--multibin", str(model), "--out", str(foreign), "--quiet"]) == 2  # fmt: skip
    assert (foreign / "notes.txt").read_text() == "keep"
    # A scene without lidar scans is refused with the reason, not a traceback.
    (folder / "lidar" / "index.parquet").rename(folder / "lidar" / "index.away")
    try:
        assert main(["mono3d", str(folder), "--multibin", str(model), "--lidar", "--out", str(tmp_path / "x"), "--quiet"]) == 2  # fmt: skip
    finally:
        (folder / "lidar" / "index.away").rename(folder / "lidar" / "index.parquet")
    # A MultiBin of other classes than the scene's is named, not run to lift nothing.
    worksite = data_recipes.run("worksite_rgbd", root / "ws", preset="tiny", seed=0, n_frames=2, progress=False)  # fmt: skip
    capsys.readouterr()
    assert main(["mono3d", str(worksite), "--multibin", str(model), "--oracle", "perfect", "--out", str(tmp_path / "y"), "--quiet"]) == 2  # fmt: skip
    assert "manifest.json [classes]" in capsys.readouterr().err


def test_fusion_follows_tracks_over_frames(harbour):
    _, _, scene = harbour
    detections = oracle_detections(scene, "perfect")
    estimator = mono3d_eval.TruthEstimator(scene)
    result = mono3d.run_mono3d(scene, detections, estimator, mono3d.Mono3DConfig(use_lidar=True))
    boxes = result.boxes
    tracked = boxes[boxes["track_id"] >= 0]
    assert len(tracked) and tracked["fused_x"].notna().all()
    # One object keeps one track over the sequence with perfect boxes.
    per_object = mono3d_eval.match_truth(scene, boxes).query("truth_object_id >= 0").groupby("truth_object_id")["track_id"].nunique()  # fmt: skip
    assert (per_object == 1).mean() >= 0.5
    assert set(result.states.columns) >= {"frame_id", "track_id", "yaw", "x", "y", "sensors"}


def test_a_distorted_camera_is_undistorted_before_the_constraint(tmp_path):
    folder = data_recipes.run("harbour", tmp_path / "d", preset="tiny", seed=0, n_frames=6,
                              distortion=(-0.15, 0.02, 0.0, 0.0, 0.0), progress=False)  # fmt: skip
    scene = read_scene(folder, load_mesh=False)
    matched = run_with_truth(scene, use_lidar=False)
    ok = matched[(matched["reason"] == "") & (matched["truth_object_id"] >= 0)]
    ok = ok[(ok["x1"] > 0) & (ok["y1"] > 0) & (ok["x2"] < 319) & (ok["y2"] < 179)]
    assert len(ok) > 10
    error = np.linalg.norm(ok[["cx", "cy", "cz"]].to_numpy() - ok[["true_cx", "true_cy", "true_cz"]].to_numpy(), axis=1)  # fmt: skip
    centre = scene.frames[0].camera.T_world_from_cam[:2, 3]
    range_ = np.linalg.norm(ok[["true_cx", "true_cy"]].to_numpy() - centre, axis=1)
    # The distorted box's corners and side midpoints, undistorted, bound the pinhole box
    # approximately (a straight box edge is curved in the image): about 1 % of the range.
    assert np.median(error / range_) < 0.03
    distorted = mono_frame.undistorted_boxes(scene.frames[0].camera, ok[["x1", "y1", "x2", "y2"]].to_numpy())  # fmt: skip
    assert not np.allclose(distorted, ok[["x1", "y1", "x2", "y2"]].to_numpy())  # it did undistort


def test_recording_logs_lidar_boxes_and_tracks_per_frame(harbour, tmp_path):
    pytest.importorskip("rerun.chunk")
    from tests.viz.test_recordings import column_values, entity_rows
    from workbench.dataio.lidar import read_scan, read_scan_index
    from workbench.dataio.truth import read_truth_tracks
    from workbench.viz.mono3d import record_mono3d

    _, _, scene = harbour
    detections = oracle_detections(scene, "perfect")
    result = mono3d.run_mono3d(scene, detections, mono3d_eval.TruthEstimator(scene), mono3d.Mono3DConfig(use_lidar=True))  # fmt: skip
    index = read_scan_index(scene.root)
    rows = {int(r["frame_id"]): r for _, r in index.iterrows()}
    path = record_mono3d(scene, result, tmp_path / "m.rrd", 1, None,
                         lambda fid: read_scan(scene.root, rows[fid]).points_world(),
                         read_truth_tracks(scene.root))  # fmt: skip
    lidar = entity_rows(path, "/world/lidar", "Points3D:positions")
    for fid, row in rows.items():
        assert lidar[fid] == len(read_scan(scene.root, row).points)
    fused = entity_rows(path, "/world/fused", "Boxes3D:centers")
    good = result.boxes[(result.boxes["reason"] == "") & (result.boxes["track_id"] >= 0)]
    for fid, count in good.groupby("frame_id").size().items():
        assert fused[fid] == count
    labels = column_values(path, "/world/fused", "Boxes3D:labels")
    assert {int(t.split("#")[1]) for t in labels} == set(good["track_id"])
    truth = entity_rows(path, "/world/truth", "Boxes3D:centers")
    assert truth[0] == (read_truth_tracks(scene.root)["frame_id"] == 0).sum()
    from tests.viz.opening import check_opening, live_blueprint
    from workbench.viz.mono3d import log_mono3d

    found = live_blueprint(lambda rec: log_mono3d(rec, scene, result, truth=read_truth_tracks(scene.root)), tmp_path / "live.rrd")  # fmt: skip
    check_opening(found, ("3D", "2D", "TimeSeries"))
    # The eye looks at the ships (the truth's centres), not along the level horizon's void.
    truth_centres = read_truth_tracks(scene.root)[["cx", "cy", "cz"]].to_numpy()
    np.testing.assert_allclose(found["eye"][1], np.median(truth_centres, axis=0))
