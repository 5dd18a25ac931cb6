"""The worksite pipeline end to end on a short generated RGB-D sequence: lifting, tracking
and model update with the noisy oracle, the Table 4 ablations, the written output, the
command with its recording, the learned refinement trained for an epoch (on the frustum
cubes, and on the geometric lifting's boxes), and the learned box quality fitted and used.

Cost: about 32 s on one test worker."""

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

import data_recipes
from workbench.boxes import iou_3d
from workbench.cli import main
from workbench.dataio.outputs import read_worksite, write_worksite
from workbench.dataio.scene_folder import read_scene
from workbench.lift.anchor_coding import decode_box
from workbench.lift.rgbd import cube_around
from workbench.models.refine3d import Refine3DConfig, VoxelRefiner, quality_target
from workbench.pipelines import worksite as ws
from workbench.pipelines.refine3d import Refiner, load_refiner, priors_config, refine_samples
from workbench.structs import Box3D


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    root = tmp_path_factory.mktemp("worksite")
    folder = data_recipes.run(
        "worksite_rgbd", root / "s0", preset="tiny", seed=0, n_frames=30, speed=1.0, progress=False
    )
    scene = read_scene(folder, load_mesh=False)
    truth_2d = ws.measurable_truth_2d(scene)
    return root, folder, scene, truth_2d


def test_people_reach_the_oracle_and_far_objects_are_not_measurable(sequence):
    _, _, scene, truth_2d = sequence
    assert "person" in set(truth_2d["class"])  # moving objects come from truth/tracks.parquet
    assert (truth_2d["n_depth_pixels"] <= truth_2d["n_pixels"]).all()
    kept = ws.measurable(truth_2d, scene, ws.WorksiteConfig())
    assert len(kept) < len(truth_2d)
    assert (kept["n_depth_pixels"] >= 0.5 * kept["n_pixels"]).all()


def test_perfect_detections_build_a_model_of_the_seen_objects(sequence):
    _, _, scene, truth_2d = sequence
    detections = ws.oracle_detections(scene, "perfect", truth_2d)
    result = ws.run_worksite(scene, detections, ws.WorksiteConfig(), truth_2d=truth_2d)
    s = result.summary
    assert s["n_frames"] == 30 and s["n_detections"] == len(detections)
    assert s["n_lifted"] + sum(s["refusals"].values()) == s["n_detections"]
    # Every refusal says why; every kept detection has a finite box and a track.
    lifted = result.lifted
    refused = lifted[lifted["reason"] != ""]
    assert refused["reason"].str.match(r"(too few|truncated|no object at the box's foot)").all()
    kept = lifted[lifted["reason"] == ""]
    assert np.isfinite(kept[["cx", "cy", "cz", "sx", "sy", "sz", "yaw"]].to_numpy()).all()
    assert (kept["track_id"] >= 0).all() and (refused["track_id"] == -1).all()
    # People are tracked but never enter the model; objects come from confirmed tracks.
    model = result.model
    assert len(model) and "person" not in set(model["class"])
    assert (model["n_detections"] >= 3).all()
    tracks = result.tracks
    assert {"frame_id", "track_id", "class", "hits", "confirmed", "matched"} <= set(tracks.columns)
    spawned = result.events[result.events["event"] == "spawned"]
    assert len(spawned) == len(model)
    # An object's first frame is its first track's first detection, before its spawn.
    for row in model.itertuples(index=False):
        first = lifted.loc[lifted["track_id"] == row.track_ids[0], "frame_id"].min()
        assert row.first_frame == first <= spawned.loc[spawned["object_id"] == row.object_id, "frame_id"].iloc[0]  # fmt: skip
    assert {"precision", "recall", "f1"} <= set(s) and 0 <= s["recall"] <= 1
    truth = ws.seen_truth(scene, truth_2d, ws.WorksiteConfig())
    assert s["tp"] + s["fn"] == len(truth)


def test_ablations_have_the_papers_shape_in_counts(sequence):
    _, _, scene, truth_2d = sequence
    detections = ws.oracle_detections(scene, "default", truth_2d)
    runs = {
        name: ws.run_worksite(
            scene, detections, ws.WorksiteConfig(tracking=t, merging=m), truth_2d=truth_2d
        )  # fmt: skip
        for name, t, m in (
            ("full", True, True),
            ("no_tracking", False, True),
            ("neither", False, False),
        )  # fmt: skip
    }
    n = {k: len(r.model) for k, r in runs.items()}
    assert n["full"] <= n["no_tracking"] <= n["neither"]
    lifted = runs["neither"].lifted
    static = lifted[(lifted["reason"] == "") & (lifted["class"] != "person")]
    assert n["neither"] == len(static)  # without tracking or merging every detection is an object
    assert runs["no_tracking"].tracks.empty


def test_same_input_same_bytes_and_the_written_output(sequence, tmp_path):
    _, folder, scene, truth_2d = sequence
    detections = ws.oracle_detections(scene, "default", truth_2d)
    a = ws.run_worksite(scene, detections, ws.WorksiteConfig(), truth_2d=truth_2d)
    b = ws.run_worksite(scene, detections, ws.WorksiteConfig(), truth_2d=truth_2d)
    pd.testing.assert_frame_equal(a.model, b.model)
    pd.testing.assert_frame_equal(a.tracks, b.tracks)
    out = write_worksite(tmp_path / "out", ws.result_tables(a), a.summary, [folder])
    back = read_worksite(out)
    pd.testing.assert_frame_equal(back.tables["model"], pd.read_parquet(out / "model.parquet"))
    for name in ("model", "tracks", "events", "lifted", "evaluation"):
        assert (out / f"{name}.parquet").is_file()
    model = pd.read_parquet(out / "model.parquet")
    for column in ("scene", "object_id", "class", "cx", "cy", "cz", "sx", "sy", "sz", "yaw", "R",
                   "first_frame", "last_frame", "n_detections", "track_ids"):  # fmt: skip
        assert column in model.columns
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_objects"] == len(model)


def test_a_scene_without_depth_is_refused_with_a_reason(sequence):
    from dataclasses import replace

    _, _, scene, truth_2d = sequence
    no_depth = replace(scene, frames=tuple(replace(f, depth_path=None) for f in scene.frames))
    with pytest.raises(ValueError, match="no valid frame with a depth image"):
        ws.run_worksite(no_depth, ws.oracle_detections(scene, "perfect", truth_2d))


def test_truth_boxes_per_frame_are_the_lifting_reference(sequence):
    _, _, scene, truth_2d = sequence
    gt = ws.truth_boxes_per_frame(scene, truth_2d)
    assert len(gt) == len(truth_2d)
    people = gt[gt["class"] == "person"]
    assert len(people) and people["scene"].nunique() > 1  # moving: one box per frame
    assert gt["scene"].str.startswith(f"{scene.name}/").all()
    # In the sensor's frame: each box moved by T_stored T_true^-1 of its frame (odometry drift).
    from workbench.dataio.truth import read_truth_poses

    true = read_truth_poses(scene.root)
    world = ws.truth_boxes_per_frame(scene, truth_2d, sensor_frame=False)
    row = int(np.argmax(gt["scene"].str.endswith("/29").to_numpy()))
    frame = scene.frames[29]
    move = frame.camera.T_world_from_cam @ np.linalg.inv(true[29])
    centre = world.loc[row, ["cx", "cy", "cz"]].to_numpy(float)
    np.testing.assert_allclose(gt.loc[row, ["cx", "cy", "cz"]].to_numpy(float), move[:3, :3] @ centre + move[:3, 3], atol=1e-9)  # fmt: skip
    assert not np.allclose(move, np.eye(4))


def test_a_depth_scale_off_by_1000_is_named(sequence, tmp_path, capsys):
    import shutil

    _, folder, _, _ = sequence
    copy = tmp_path / "scene"
    shutil.copytree(folder, copy)
    meta = json.loads((copy / "scene.json").read_text())
    (copy / "scene.json").write_text(
        json.dumps({**meta, "depth_scale": meta["depth_scale"] / 1000})
    )
    assert main(["worksite", str(copy), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    error = capsys.readouterr().err
    assert "scene.json [depth_scale]" in error and "off by 1000" in error
    assert not (tmp_path / "out").exists()


def test_the_default_path_with_priors_fits_the_model_to_fused_points(sequence, tmp_path, capsys):
    root, folder, scene, truth_2d = sequence
    other = data_recipes.run("worksite_rgbd", root / "s1", preset="tiny", seed=1, n_frames=2, progress=False)  # fmt: skip
    priors = tmp_path / "priors.json"
    assert main(["priors", str(other), "--out", str(priors), "--quiet"]) == 0
    out = tmp_path / "out"
    assert main(["worksite", str(folder), "--oracle", "default", "--priors", str(priors), "--out", str(out), "--quiet"]) == 0  # fmt: skip
    written = read_worksite(out)
    summary = written.summary
    assert summary["lifting"] == "geometric" and summary["priors"]["file"] == str(priors)
    assert "ignored" in summary and "ignored" in written.tables["evaluation"].columns
    events = written.tables["events"]
    fitted = events[events["event"] == "fitted"]
    assert set(fitted["object_id"]) == set(written.tables["model"]["object_id"])
    # The fitted boxes have their own yaw, not the robot's heading.
    assert written.tables["model"]["yaw"].round(2).nunique() > 1
    # The priors file is an input: never an output.
    assert main(["worksite", str(folder), "--priors", str(priors), "--out", str(priors), "--quiet"]) == 2  # fmt: skip
    # A priors file in millimetres is refused by name before any work.
    data = json.loads(priors.read_text())
    for entry in data["classes"].values():
        entry["mean"] = [1000 * v for v in entry["mean"]]
    in_mm = tmp_path / "priors_mm.json"
    in_mm.write_text(json.dumps(data))
    capsys.readouterr()
    assert main(["worksite", str(folder), "--priors", str(in_mm), "--out", str(tmp_path / "mm"), "--quiet"]) == 2  # fmt: skip
    error = capsys.readouterr().err
    assert "priors_mm.json [classes." in error and "is the file in millimetres?" in error
    assert not (tmp_path / "mm").exists()


def test_the_command_writes_records_and_refuses(sequence, tmp_path):
    _, folder, _, _ = sequence
    out, rrd = tmp_path / "out", tmp_path / "run.rrd"
    code = main(["worksite", str(folder), "--oracle", "default", "--out", str(out),
                 "--record", str(rrd), "--quiet"])  # fmt: skip
    assert code == 0 and (out / "model.parquet").is_file() and rrd.stat().st_size > 10_000
    # A second run replaces its own output; a folder of someone else's is refused.
    assert main(["worksite", str(folder), "--out", str(out), "--no-tracking", "--quiet"]) == 0
    assert json.loads((out / "summary.json").read_text())["tracking"] is False
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    assert main(["worksite", str(folder), "--out", str(foreign), "--quiet"]) == 2
    assert (foreign / "notes.txt").read_text() == "keep"
    assert main(["worksite", str(folder), "--lifting", "learned", "--out", str(tmp_path / "x"), "--quiet"]) == 2  # fmt: skip


def test_recording_logs_tracks_with_stable_ids(sequence, tmp_path):
    pytest.importorskip("rerun.chunk")
    from tests.viz.test_recordings import column_values, entity_rows
    from workbench.viz.worksite import record_worksite, track_colors

    _, _, scene, truth_2d = sequence
    result = ws.run_worksite(scene, ws.oracle_detections(scene, "perfect", truth_2d), truth_2d=truth_2d)  # fmt: skip
    path = record_worksite(scene, result, tmp_path / "w.rrd")
    tracks = entity_rows(path, "/world/tracks", "Boxes3D:centers")
    matched = result.tracks[result.tracks["matched"]].groupby("frame_id").size()
    for frame_id, count in matched.items():
        assert tracks[frame_id] == count
    labels = column_values(path, "/world/tracks", "Boxes3D:labels")
    ids = {int(text.split("#")[1].split()[0]) for text in labels}
    assert ids == set(result.tracks.loc[result.tracks["matched"], "track_id"])
    anchors = entity_rows(path, "/world/anchors", "Boxes3D:centers")
    anchored = result.lifted[np.isfinite(result.lifted["anchor_side"])].groupby("frame_id").size()
    for frame_id, count in anchored.items():
        assert anchors[frame_id] == count
    model = entity_rows(path, "/world/model", "Boxes3D:centers")
    assert model[max(f for f in model if f is not None)] == len(result.model)
    np.testing.assert_array_equal(track_colors([3, 7, 3])[0], track_colors([3])[0])
    from tests.viz.opening import check_opening, live_blueprint
    from workbench.viz.worksite import log_worksite

    found = live_blueprint(lambda rec: log_worksite(rec, scene, result, truth=scene.truth), tmp_path / "live.rrd")  # fmt: skip
    check_opening(found, ("3D", "2D", "TimeSeries"))
    # At the first camera, looking at the objects (this scene's truth).
    np.testing.assert_allclose(found["eye"][0], scene.frames[0].camera.center)
    np.testing.assert_allclose(found["eye"][1], np.median(scene.truth[["cx", "cy", "cz"]], axis=0))
    assert not np.array_equal(track_colors([3])[0], track_colors([4])[0])


def tiny_refinement(sequence, tmp_path, seed: int, anchors: str, *options: str):
    """A refinement of ``anchors`` trained for one epoch on a 12-frame sequence of ``seed``
    and validated on the module's sequence: (its training scene, its model folder)."""
    root, folder, _, _ = sequence
    other = data_recipes.run("worksite_rgbd", root / f"s{seed}", preset="tiny", seed=seed, n_frames=12, speed=1.0, progress=False)  # fmt: skip
    config = tmp_path / f"{anchors}.json"
    config.write_text(json.dumps({"epochs": 1, "batch_size": 8, "warmup_steps": 1, "threads": 1, "grid_size": 16,
                                  "channels": [4, 8], "hidden": 16, "frame_step": 4, "anchors": anchors,
                                  "predict_quality": anchors == "geometric"}))  # fmt: skip
    model = tmp_path / "refine"
    code = main(["train", "refine3d", str(other), "--val", str(folder), "--out", str(model), "--config", str(config), "--quiet", *options])  # fmt: skip
    assert code == 0 and (model / "manifest.json").is_file()
    return other, model


def test_refine3d_trains_and_lifts(sequence, tmp_path):
    folder = sequence[1]
    _, model = tiny_refinement(sequence, tmp_path, 1, "frustum", "--record", str(tmp_path / "train.rrd"))  # fmt: skip
    assert (tmp_path / "train.rrd").stat().st_size > 0
    manifest = json.loads((model / "manifest.json").read_text())
    assert manifest["task"] == "refine3d" and manifest["n_train_samples"] > 0
    assert set(manifest["history"][-1]["validation"]) == {"mean_iou", "iou50"}
    out = tmp_path / "out"
    assert (
        main(["worksite", str(folder), "--refine", str(model), "--out", str(out), "--quiet"]) == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lifting"] == "learned" and summary["n_lifted"] > 0


def test_refine3d_on_geometric_anchors_refines_the_geometric_boxes(sequence, tmp_path):
    """A refinement trained on geometric anchors keeps its training scenes' size priors and
    refines, in each frame, cubes around exactly the boxes the geometric lifting gives."""
    scene = sequence[2]
    other, model = tiny_refinement(sequence, tmp_path, 2, "geometric")
    refiner = load_refiner(model, threads=1)
    training_priors = ws.priors_from_scenes([other])
    saved = json.loads((model / "manifest.json").read_text())["config"]["size_priors"]
    assert [tuple(row) for row in saved] == list(priors_config(training_priors))
    assert refiner.anchors == "geometric" and refiner.priors.classes.keys() == training_priors.classes.keys()  # fmt: skip

    seen = []

    def spy(carving, cubes, labels, start_boxes):
        seen.append(cubes)
        return refiner(carving, cubes, labels, start_boxes)

    spy.anchors, spy.anchor_margin, spy.grid_size, spy.priors = "geometric", refiner.anchor_margin, refiner.grid_size, refiner.priors  # fmt: skip
    detections = ws.oracle_detections(scene, "default")
    learned, geometric = ws.WorksiteConfig(lifting="learned"), ws.WorksiteConfig(lifting="geometric")  # fmt: skip
    for frame in scene.frames:  # the first frame where the geometric lifting lifts two or more
        dets = detections[detections["frame_id"] == frame.frame_id].reset_index(drop=True)
        plain = ws.lift_frame(scene, frame, dets, geometric, priors=refiner.priors)
        lifted = plain.table["reason"] == ""
        if lifted.sum() >= 2:
            break
    assert lifted.sum() >= 2
    refined = ws.lift_frame(scene, frame, dets, learned, spy)
    assert len(seen) == 1
    # The geometric rows' boxes (the table), not the frustum cubes, are what is refined.
    geo_rows = plain.table[lifted][["cx", "cy", "cz", "sx", "sy", "sz", "yaw"]].to_numpy()
    around = [cube_around(Box3D.from_upright(r[:3], r[3:6], r[6]), refiner.anchor_margin) for r in geo_rows]  # fmt: skip
    assert len(seen[0]) == len(around)
    for got, want in zip(seen[0], around, strict=True):
        np.testing.assert_allclose(got.center, want.center, atol=1e-9)
        np.testing.assert_allclose(got.size, want.size, atol=1e-9)
        np.testing.assert_allclose(got.R, want.R, atol=1e-9)
    assert (refined.table["reason"] == plain.table["reason"]).all()
    assert np.isfinite(refined.table.loc[lifted, ["cx", "sx", "yaw"]].to_numpy()).all()
    assert "score_3d" not in refined.table.columns  # a refiner that gives no quality
    # The trained refiner scores each refined box; refused detections get none.
    scored = ws.lift_frame(scene, frame, dets, learned, refiner).table
    np.testing.assert_allclose(scored.loc[lifted, ["cx", "sx", "yaw"]].to_numpy(), refined.table.loc[lifted, ["cx", "sx", "yaw"]].to_numpy())  # fmt: skip
    assert scored.loc[lifted, "score_3d"].between(0, 1).all() and scored.loc[~lifted, "score_3d"].isna().all()  # fmt: skip

    # A correction that shrinks an axis to nothing is refused, saying so, without a score.
    class Shrinking:
        anchors, anchor_margin, grid_size, priors, gives_quality = "geometric", refiner.anchor_margin, refiner.grid_size, refiner.priors, True  # fmt: skip

        def refine(self, carving, cubes, labels, start_boxes):
            flat = Box3D(start_boxes[0].center, [start_boxes[0].size[0], 0.0, start_boxes[0].size[2]], start_boxes[0].R)  # fmt: skip
            return [flat, *start_boxes[1:]], np.full(len(cubes), 0.7)

    shrunk = ws.lift_frame(scene, frame, dets, learned, Shrinking()).table
    first = np.flatnonzero(lifted)[0]
    assert shrunk.loc[first, "reason"] == "the refined box has no volume" and np.isnan(shrunk.loc[first, "score_3d"])  # fmt: skip
    assert (shrunk.loc[lifted, "score_3d"].drop(first) == 0.7).all()
    validation = json.loads((model / "manifest.json").read_text())["history"][-1]["validation"]
    assert "quality_ap" in validation and refiner.corrections == validation["corrections"]
    # Told to correct no class, the trained refiner returns the geometric boxes.
    kept = ws.lift_frame(scene, frame, dets, learned, Refiner(refiner.model, {})).table
    columns = ["cx", "cy", "cz", "sx", "sy", "sz", "yaw"]
    np.testing.assert_allclose(kept.loc[lifted, columns].to_numpy(), plain.table.loc[lifted, columns].to_numpy(), atol=1e-9)  # fmt: skip
    # Untrained, the network predicts no correction: the geometric boxes come back.
    untrained = Refiner(VoxelRefiner(refiner.model.config))
    same = ws.lift_frame(scene, frame, dets, learned, untrained)
    columns = ["cx", "cy", "cz", "sx", "sy", "sz"]
    np.testing.assert_allclose(same.table.loc[lifted, columns].to_numpy(), plain.table.loc[lifted, columns].to_numpy(), atol=1e-9)  # fmt: skip
    turn = np.angle(np.exp(4j * (same.table.loc[lifted, "yaw"] - plain.table.loc[lifted, "yaw"])))
    np.testing.assert_allclose(turn, 0.0, atol=1e-9)  # the same upright box, up to a quarter turn


def test_refine_samples_score_the_geometric_boxes_and_keep_detections_of_nothing(sequence):
    """With the box quality, every geometric box is a sample: a detection of no object has
    no box to regress and a target of 0; a detection of an object the frame measures has
    the PV-RCNN target of its geometric box's IoU_vol with the object's true box, others 0."""
    _, folder, scene, truth_2d = sequence
    config = Refine3DConfig(grid_size=16, channels=(4, 8), hidden=16, frame_step=2)
    priors = ws.priors_from_scenes([folder])
    samples = refine_samples(folder, config, priors=priors)
    plain = refine_samples(folder, replace(config, predict_quality=False), priors=priors)
    assert plain.quality is None and plain.regress is None
    # The oracle's detections of the frames it samples (its noise draws per frame set).
    frames = tuple(f for f in scene.frames if f.valid and f.depth_path)[::2]
    detections = ws.oracle_detections(replace(scene, frames=frames), "default")
    truth_of = {(int(f), int(d)): int(t) for f, d, t in zip(detections["frame_id"], detections["det_id"], detections["truth_object_id"], strict=True)}  # fmt: skip
    measured = ws.measurable(truth_2d, scene, ws.WorksiteConfig())
    measured = set(zip(measured["frame_id"].tolist(), measured["object_id"].tolist(), strict=True))
    object_of = [truth_of[(f, d)] for _, f, d in samples.source]
    np.testing.assert_array_equal(samples.regress, [o >= 0 for o in object_of])
    assert (~samples.regress).sum() > 0 and len(plain) == samples.regress.sum()
    counted = 0
    for k, (_, frame_id, _) in enumerate(samples.source):
        if not samples.regress[k] or (frame_id, object_of[k]) not in measured:
            assert samples.quality[k] == 0.0
            continue
        a = samples.anchors[k]
        start = decode_box(Box3D.from_upright(a[:3], [a[3]] * 3, a[4]), samples.starts[k])
        t = samples.truth[k]
        want = quality_target(iou_3d(start, Box3D.from_upright(t[:3], t[3:6], t[6])))
        assert samples.quality[k] == pytest.approx(want, abs=1e-9)
        counted += 1
    assert counted > 0 and (samples.quality[samples.regress] > 0).any()


def test_box_quality_fits_on_scenes_and_scores_the_lifted_boxes(sequence, tmp_path):
    root, folder, scene, truth_2d = sequence
    other = data_recipes.run("worksite_rgbd", root / "s3", preset="tiny", seed=3, n_frames=12, speed=1.0, progress=False)  # fmt: skip
    priors, quality = tmp_path / "priors.json", tmp_path / "quality.json"
    assert main(["priors", str(folder), str(other), "--out", str(priors), "--quiet"]) == 0
    assert main(["box-quality", str(folder), "--val", str(other), "--priors", str(priors), "--out", str(quality), "--quiet"]) == 0  # fmt: skip
    data = json.loads(quality.read_text())
    v = data["validation"]
    assert v["train_boxes"] > v["train_hits"] > 0 and set(v["map_per_regularisation"]) == {"0.03", "0.1", "0.3", "1.0", "3.0", "10.0"}  # fmt: skip
    assert v["map_quality"] == max(v["map_per_regularisation"].values())
    out = tmp_path / "out"
    assert main(["worksite", str(folder), "--priors", str(priors), "--box-quality", str(quality), "--out", str(out), "--quiet"]) == 0  # fmt: skip
    written = read_worksite(out)
    lifted = written.tables["lifted"]
    kept = lifted[lifted["reason"] == ""]
    # Every kept box is scored at or above the least quality; the ones below are refused, saying so.
    assert kept["score_3d"].between(0.2, 1).all()
    low = lifted["reason"].str.startswith("box quality below 0.2 (")
    assert low.any()
    assert (lifted.loc[low, "score_3d"] < 0.2).all() and lifted.loc[(lifted["reason"] != "") & ~low, "score_3d"].isna().all()  # fmt: skip
    everything = tmp_path / "everything"
    assert main(["worksite", str(folder), "--priors", str(priors), "--box-quality", str(quality), "--min-box-quality", "0", "--out", str(everything), "--quiet"]) == 0  # fmt: skip
    assert (read_worksite(everything).tables["lifted"]["reason"] == "").sum() == len(
        kept
    ) + low.sum()
    assert written.summary["box_quality"]["file"] == str(quality)
    # A file without weights for a class the detections have is refused before lifting.
    renamed = tmp_path / "renamed.json"
    renamed.write_text(quality.read_text().replace("safety_cone", "traffic_barrel"))
    assert main(["worksite", str(folder), "--priors", str(priors), "--box-quality", str(renamed), "--out", str(tmp_path / "renamed"), "--quiet"]) == 2  # fmt: skip
    assert not (tmp_path / "renamed").exists()
    # It scores the geometric lifting's boxes only.
    assert main(["worksite", str(folder), "--lifting", "carved", "--box-quality", str(quality), "--out", str(tmp_path / "carved"), "--quiet"]) == 2  # fmt: skip
    # The lifting's range is the camera-to-box distance; the per-frame table ranks by score_3d.
    frame = next(f for f in scene.frames if f.frame_id == kept["frame_id"].iloc[0])
    row = kept.iloc[0]
    assert row["range_m"] == pytest.approx(np.linalg.norm([row.cx, row.cy, row.cz] - frame.camera.T_world_from_cam[:3, 3]))  # fmt: skip
    table = ws.lifted_as_detections(scene, kept)
    np.testing.assert_allclose(table["score"], kept["score_3d"])
    # Priors without a class the scenes show are refused by name.
    data = json.loads(priors.read_text())
    data["classes"].pop("safety_cone")
    partial = tmp_path / "partial.json"
    partial.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"no class \['safety_cone'\]"):
        from workbench.pipelines.box_quality import main as fit_quality

        fit_quality([folder], [other], partial, tmp_path / "q2.json")
