"""Localisation end to end on tiny recipe rooms: with the labels' own points as the
prediction (an oracle) every unambiguous frame gets its stored pose back and every object
is accurate; the commands train a keypoint model and its crop stage (from scratch or from
the first stage's backbone), localise with them (with the box fit and without), record, and
refuse what they must.

Cost: about 16 s on one test worker."""

import json

import numpy as np
import pandas as pd
import pytest
from safetensors.torch import load_file

import data_recipes
from workbench.cli import main
from workbench.dataio.errors import DataFormatError
from workbench.dataio.label_dataset import read_label_dataset
from workbench.dataio.outputs import read_localisation, write_localisation
from workbench.dataio.scene_folder import read_scene
from workbench.pipelines.keypoint_crops import (
    MIN_POINT_SIGMA_PX,
    crop_validation_summary,
    measured_point_sigmas,
)
from workbench.pipelines.keypoints import (
    POINT_COLUMNS,
    label_points,
    load_keypoint_samples,
    measured_point_error,
)
from workbench.pipelines.localisation import (
    LocalisationConfig,
    localize_scene,
    result_tables,
)
from workbench.pipelines.localisation_truth import TruePointsPredictor
from workbench.pose.box_fit import fit_predictions

QUICK = {
    "epochs": 1, "batch_size": 4, "warmup_steps": 2, "input_scale": 1.0, "threads": 1,
    "keypoints": {"head_channels": 16, "backbone": {"widths": [8, 16, 16, 16],
                  "stem_channels": 8, "pyramid_channels": 8}},
}  # fmt: skip


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    root = tmp_path_factory.mktemp("rooms")
    scenes = [
        data_recipes.run("indoor_rooms", root / f"s{s}", preset="tiny", seed=s, progress=False)
        for s in (0, 1)
    ]
    assert main(["labels", *map(str, scenes), "--out", str(root / "labels"), "--quiet"]) == 0
    labels = [root / "labels" / read_scene(s, load_mesh=False).name for s in scenes]
    return root, scenes, labels


class Oracle:
    """Predicts exactly the labelled points of each frame (class names of the scene)."""

    def __init__(self, labels, class_names):
        self.labels, self.class_names = labels, tuple(class_names)

    def __call__(self, frames, images):
        out = []
        for frame in frames:
            points, _, names = label_points(self.labels.frame_labels, frame.frame_id)
            out.append(
                [{"class": self.class_names.index(n), "score": 1.0, "points": p}
                 for p, n in zip(points, names, strict=True)]
            )  # fmt: skip
        return out


class FittedOracle(Oracle):
    """The oracle's points made the closest box's under each frame's camera."""

    def __call__(self, frames, images):
        found = super().__call__(frames, images)
        return [fit_predictions(f, frame.camera) for f, frame in zip(found, frames, strict=True)]


def test_the_oracle_gets_the_stored_poses_back(rooms, tmp_path):
    _, scenes, labels = rooms
    scene = read_scene(scenes[1])
    dataset = read_label_dataset(labels[1])
    result = localize_scene(scene, dataset, Oracle(dataset, scene.classes), LocalisationConfig())
    poses, objects = result.poses, result.objects
    assert len(poses) == len([f for f in scene.frames if f.valid and f.color_path])
    located = poses[poses["status"] == ""]
    assert len(located) >= 1
    assert located["rotation_error_deg"].max() < 1e-4
    assert located["translation_error_cm"].max() < 1e-4
    refused = poses[poses["status"] != ""]
    assert refused["status"].str.match("no object predicted|ambiguous").all()
    assert result.summary["acc5_points"] == 1.0 and result.summary["acc5_mesh"] == 1.0
    assert objects["error_mesh_px"].max() < 1e-3 and result.summary["found"] == 1.0
    # The thesis' other metrics, exact for exact points; per class as over all.
    assert result.summary["add_accuracy"] == 1.0 and objects["add_fraction"].max() < 1e-6
    assert result.summary["corner_order_error"] == 0.0
    assert objects["rotation_error_deg"].max() < 1e-4
    assert objects["translation_error_cm"].max() < 1e-4
    per_class = result.summary["per_class"]
    assert set(per_class) == set(objects["class"])
    assert sum(c["n_objects"] for c in per_class.values()) == len(objects)
    assert all(c["add_accuracy"] == 1.0 for c in per_class.values())
    # Against the true boxes (the scene's truth), the oracle is as far as its labels are.
    assert objects["label_error_px"].notna().all() and objects["label_error_px"].max() > 0
    np.testing.assert_allclose(objects["error_truth_px"], objects["label_error_px"])
    # An oracle states no measured error: the default gate, and it says so.
    assert result.summary["gate_px"] == 20.0 and "default" in result.summary["gate_from"]
    assert result.summary["ransac_px"] == 8.0  # and the PnP config's threshold
    kept = result.keypoints[result.keypoints["object_id"] >= 0]
    assert len(kept) >= len(located)
    write_localisation(tmp_path / "out", result_tables(result), result.summary, [scene.root])
    back = pd.read_parquet(tmp_path / "out" / "poses.parquet")
    read = read_localisation(tmp_path / "out")
    pd.testing.assert_frame_equal(read.tables["poses"], back)
    assert set(read.tables) == {"keypoints", "poses", "objects"}
    assert len(back["T_world_from_cam"].iloc[0]) == 16
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["n_frames"] == len(poses)
    check_recording(scene, dataset, result, tmp_path / "loc.rrd")
    # The labels' points are a box's projection under the stored camera: the box fit leaves
    # them where they are, and says it moved them by nothing.
    assert result.keypoints["box_fit_px"].isna().all()  # the oracle's points are not fitted
    fitted = localize_scene(scene, dataset, FittedOracle(dataset, scene.classes), LocalisationConfig())  # fmt: skip
    assert fitted.keypoints["box_fit_px"].max() < 1e-6
    np.testing.assert_allclose(fitted.keypoints[list(POINT_COLUMNS)], result.keypoints[list(POINT_COLUMNS)], atol=1e-6)  # fmt: skip
    pd.testing.assert_frame_equal(fitted.poses[["frame_id", "status"]], poses[["frame_id", "status"]])  # fmt: skip


def test_the_true_points_are_the_truth_and_as_far_from_the_labels_as_they_are(rooms):
    """The perfect network's points lie on the true boxes' projections (0 px from them), so
    their error against the labels is the labels' own; the poses they give are within the
    stored poses' noise, not exact as the labels' own points give."""
    _, scenes, labels = rooms
    scene, dataset = read_scene(scenes[1]), read_label_dataset(labels[1])
    predictor = TruePointsPredictor(scene, dataset, scene.classes)
    assert predictor.gate_px is None and predictor.ransac_px is None
    result = localize_scene(scene, dataset, predictor, LocalisationConfig())
    objects = result.objects
    assert result.summary["found"] == 1.0
    assert objects["error_truth_px"].max() < 1e-9
    np.testing.assert_allclose(objects["error_points_px"], objects["label_error_px"])
    assert objects["error_points_px"].min() > 0  # degraded labels: not the image's points
    frame = scene.frames[0]
    found = predictor([frame], [None])[0]
    _, ids, names = label_points(dataset.frame_labels, frame.frame_id)
    assert [scene.classes[d["class"]] for d in found] == names and len(found) == len(ids)
    located = result.poses[result.poses["status"] == ""]
    assert len(located) >= 1 and located["rotation_error_deg"].max() > 1e-3
    assert TruePointsPredictor(scene, dataset, ("no such class",))([frame], [None]) == [[]]


def check_recording(scene, dataset, result, path):
    """Both trajectories, the points of each frame and the errors where localised."""
    pytest.importorskip("rerun.chunk")
    from tests.viz.test_recordings import column_values, entity_rows
    from workbench.viz.localisation import record_localisation

    record_localisation(scene, dataset, result, path, images=None)
    located = result.poses[result.poses["status"] == ""]
    stored = column_values(path, "/world/trajectory/stored", "LineStrips3D:strips")
    assert len(stored) == 1 and len(stored[0]) == len(result.poses)
    localised = column_values(path, "/world/trajectory/localised", "Points3D:positions")
    assert len(localised) == len(located)
    errors = entity_rows(path, "/errors/rotation_deg", "Scalars:scalars")
    assert sorted(f for f in errors if f is not None) == sorted(located["frame_id"])
    labelled = entity_rows(path, "/world/camera/image/labelled/points", "Points2D:positions")
    kept = dataset.frame_labels[dataset.frame_labels["kept"]]
    for frame_id, count in kept.groupby("frame_id").size().items():
        assert labelled[frame_id] == 9 * count
    # The notebook's live viewer gets the layout too, on the frames, looking at the room.
    from tests.viz.opening import check_opening, live_blueprint
    from workbench.viz.localisation import log_localisation

    found = live_blueprint(lambda rec: log_localisation(rec, scene, dataset, result), path.with_name("live.rrd"))  # fmt: skip
    check_opening(found, ("3D", "2D", "TimeSeries"))


def test_samples_carry_points_classes_and_symmetry(rooms):
    _, _, labels = rooms
    samples = load_keypoint_samples(labels[:1], input_scale=0.5)
    dataset = read_label_dataset(labels[0])
    assert len(samples) == dataset.frame_labels["frame_id"].nunique()
    assert sum(len(p) for p in samples.points) == int(dataset.frame_labels["kept"].sum())
    assert all(p.shape[1:] == (9, 2) for p in samples.points)
    assert samples.images[0].shape[:2] == (120, 160)
    flat = [s for per in samples.symmetry for s in per]
    assert set(flat) <= {"none", "2-fold", "4-fold", "continuous"}


def test_train_and_localize_commands(rooms, capsys):
    root, scenes, labels = rooms
    config = root / "quick.json"
    config.write_text(json.dumps(QUICK))
    model = root / "kp"
    args = ["train", "keypoints", str(labels[0]), "--val", str(labels[1]), "--out", str(model),
            "--config", str(config), "--quiet", "--record", str(root / "train.rrd")]  # fmt: skip
    assert main(args) == 0
    manifest = json.loads((model / "manifest.json").read_text())
    assert manifest["task"] == "keypoints" and manifest["epochs_done"] == 1
    assert "acc5_points" in manifest["history"][-1]["validation"]
    assert (root / "train.rrd").stat().st_size > 0
    out = root / "loc"
    args = ["localisation", str(scenes[1]), "--labels", str(labels[1]), "--model", str(model),
            "--out", str(out), "--threads", "1", "--quiet", "--record", str(root / "loc.rrd")]  # fmt: skip
    assert main(args) == 0
    assert "localised" in capsys.readouterr().out
    for name in ("keypoints", "poses", "objects"):
        assert len(pd.read_parquet(out / f"{name}.parquet").columns) >= 7
    assert (root / "loc.rrd").stat().st_size > 0
    # The box fit is on by default; --no-fit-boxes turns it off, and the summary says which.
    assert json.loads((out / "summary.json").read_text())["fit_boxes"] is True
    plain_args = [a for a in args if a not in ("--record", str(root / "loc.rrd"))]
    plain_args[plain_args.index("--out") + 1] = str(root / "loc_plain")
    assert main(plain_args + ["--no-fit-boxes"]) == 0
    assert json.loads((root / "loc_plain" / "summary.json").read_text())["fit_boxes"] is False
    assert "box_fit_px" in pd.read_parquet(root / "loc_plain" / "keypoints.parquet").columns
    # A detector is not a keypoint model; another scene's labels are refused; one line each.
    args[args.index("--model") + 1] = str(labels[0])
    assert main(args) == 2
    args[args.index("--model") + 1] = str(model)
    args[args.index("--labels") + 1] = str(labels[0])
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "not a model folder" in err and "labels scene" in err
    assert np.isfinite(json.loads((out / "summary.json").read_text())["n_frames"])


def test_the_gate_is_the_models_measured_error_unless_set(rooms, tmp_path):
    root, scenes, labels = rooms
    config = tmp_path / "quick.json"
    config.write_text(json.dumps(QUICK))
    model = tmp_path / "kp"
    assert main(["train", "keypoints", str(labels[0]), "--val", str(labels[1]), "--out",
                 str(model), "--config", str(config), "--quiet"]) == 0  # fmt: skip
    manifest = json.loads((model / "manifest.json").read_text())
    # The tiny model's own measurement may find nothing; state one to see it used.
    manifest["history"][-1]["validation"].update(p90_px=12.5, mean_px=9.5)
    (model / "manifest.json").write_text(json.dumps(manifest))
    assert measured_point_error(model) == 12.5
    assert measured_point_error(model, "mean_px") == 9.5
    args = ["localisation", str(scenes[1]), "--labels", str(labels[1]), "--model", str(model),
            "--out", str(tmp_path / "loc"), "--threads", "1", "--quiet"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((tmp_path / "loc" / "summary.json").read_text())
    assert summary["gate_px"] == 25.0 and "validation" in summary["gate_from"]
    assert summary["ransac_px"] == 9.5  # the final PnP's threshold: the measured mean error
    assert main([*args, "--gate-px", "7", "--ransac-px", "4"]) == 0
    summary = json.loads((tmp_path / "loc" / "summary.json").read_text())
    assert summary["gate_px"] == 7.0 and summary["gate_from"] == "config"
    assert summary["ransac_px"] == 4.0
    manifest["history"][-1]["validation"]["p90_px"] = float("nan")
    (model / "manifest.json").write_text(json.dumps(manifest))
    assert measured_point_error(model) is None


def test_a_label_manifest_whose_scene_is_gone_is_named(rooms, tmp_path, capsys):
    import shutil

    _, _, labels = rooms
    copy = tmp_path / "labels"
    shutil.copytree(labels[0], copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["scene_dir"] = str(tmp_path / "moved_away")
    (copy / "manifest.json").write_text(json.dumps(manifest))
    assert main(["train", "keypoints", str(copy), "--out", str(tmp_path / "kp"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "manifest.json" in err and "scene_dir" in err and "moved_away" in err
    assert len(err.strip().splitlines()) == 1


def test_a_manifest_without_a_head_holds_the_grid_network(rooms, tmp_path):
    from workbench.models.keypoints import KeypointNet
    from workbench.pipelines.keypoints import load_keypoint_model

    _, _, labels = rooms
    grid = {**QUICK, "keypoints": {**QUICK["keypoints"], "head": "singleshot"}}
    config = tmp_path / "grid.json"
    config.write_text(json.dumps(grid))
    model = tmp_path / "kp"
    assert main(["train", "keypoints", str(labels[0]), "--out", str(model), "--config",
                 str(config), "--quiet"]) == 0  # fmt: skip
    manifest = json.loads((model / "manifest.json").read_text())
    del manifest["config"]["keypoints"]["head"]
    (model / "manifest.json").write_text(json.dumps(manifest))
    network, train_config = load_keypoint_model(model, threads=1)
    assert isinstance(network, KeypointNet) and train_config.keypoints.head == "singleshot"


CROPS = {
    "epochs": 1, "batch_size": 4, "warmup_steps": 2, "threads": 1,
    "crops": {"crop_size": 32, "head_channels": 8, "backbone": {"widths": [8, 16, 16, 16],
              "stem_channels": 8, "pyramid_channels": 8}},
}  # fmt: skip


def test_the_crop_stage_trains_and_refines_the_localisation(rooms, tmp_path, capsys):
    _, scenes, labels = rooms
    for name, config in (("kp", QUICK), ("crops", CROPS)):
        (tmp_path / f"{name}.json").write_text(json.dumps(config))
    kind = {"kp": "keypoints", "crops": "keypoint-crops"}
    for name in ("kp", "crops"):
        assert main(["train", kind[name], str(labels[0]), "--val", str(labels[1]), "--out",
                     str(tmp_path / name), "--config", str(tmp_path / f"{name}.json"),
                     "--quiet"]) == 0  # fmt: skip
    manifest = json.loads((tmp_path / "crops" / "manifest.json").read_text())
    dataset = read_label_dataset(labels[0])
    assert manifest["task"] == "keypoint-crops"
    assert manifest["n_train_objects"] == int(dataset.frame_labels["kept"].sum())
    assert {"mean_px", "p90_px", "start_mean_px"} <= set(manifest["history"][-1]["validation"])
    # The gate comes from the last stage: state the crop stage's error to see it used.
    manifest["history"][-1]["validation"]["p90_px"] = 9.5
    (tmp_path / "crops" / "manifest.json").write_text(json.dumps(manifest))
    args = ["localisation", str(scenes[1]), "--labels", str(labels[1]), "--model",
            str(tmp_path / "kp"), "--crops", str(tmp_path / "crops"), "--out",
            str(tmp_path / "loc"), "--threads", "1", "--quiet"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((tmp_path / "loc" / "summary.json").read_text())
    assert summary["gate_px"] == 19.0 and summary["crops"] == str(tmp_path / "crops")
    # A crop stage of other classes is named, in one line.
    manifest["classes"] = ["other"] * len(manifest["classes"])
    (tmp_path / "crops" / "manifest.json").write_text(json.dumps(manifest))
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "crop stage's classes" in err and "manifest.json" in err


def test_a_crop_stage_validated_after_its_first_stage_refines_only_what_it_improves(
    rooms, tmp_path, capsys
):
    _, scenes, labels = rooms
    (tmp_path / "kp.json").write_text(json.dumps(QUICK))
    assert main(["train", "keypoints", str(labels[0]), "--val", str(labels[1]), "--out",
                 str(tmp_path / "kp"), "--config", str(tmp_path / "kp.json"), "--quiet"]) == 0  # fmt: skip
    paired = {**CROPS, "first_stage": str(tmp_path / "kp")}
    (tmp_path / "crops.json").write_text(json.dumps(paired))
    # Recorded too: the validation's per-class table and class list are not curves.
    assert main(["train", "keypoint-crops", str(labels[0]), "--val", str(labels[1]), "--out",
                 str(tmp_path / "crops"), "--config", str(tmp_path / "crops.json"), "--record",
                 str(tmp_path / "crops.rrd"), "--quiet"]) == 0  # fmt: skip
    assert (tmp_path / "crops.rrd").stat().st_size > 0
    manifest = json.loads((tmp_path / "crops" / "manifest.json").read_text())
    assert manifest["first_stage"]["model"] == str(tmp_path / "kp")
    assert len(manifest["first_stage"]["weights_sha256"]) == 64
    validation = manifest["history"][-1]["validation"]
    assert {"refine_classes", "per_class", "window_mean_px", "mean_px"} <= set(validation)
    assert set(validation["refine_classes"]) <= set(manifest["classes"])
    args = ["localisation", str(scenes[1]), "--labels", str(labels[1]), "--model",
            str(tmp_path / "kp"), "--crops", str(tmp_path / "crops"), "--out",
            str(tmp_path / "loc"), "--threads", "1", "--quiet"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((tmp_path / "loc" / "summary.json").read_text())
    assert summary["crop_classes"] == validation["refine_classes"]
    # After another first stage its classes and error do not hold: refused, and said why.
    manifest["first_stage"]["weights_sha256"] = "0" * 64
    (tmp_path / "crops" / "manifest.json").write_text(json.dumps(manifest))
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "first_stage" in err and "weights differ" in err and "workbench pair-crops" in err


def test_a_crop_stage_paired_after_training_records_what_a_paired_training_does(
    rooms, tmp_path, capsys
):
    _, _, labels = rooms
    # A first stage that finds the validation room's objects (trained on that room for 40
    # epochs), so that the two-stage validation compares matched objects, not none.
    (tmp_path / "kp.json").write_text(json.dumps({**QUICK, "epochs": 40, "warmup_steps": 5}))
    assert main(["train", "keypoints", str(labels[1]), "--out", str(tmp_path / "kp"), "--config",
                 str(tmp_path / "kp.json"), "--quiet"]) == 0  # fmt: skip
    for name, config in (("alone", CROPS), ("paired", {**CROPS, "first_stage": str(tmp_path / "kp")})):  # fmt: skip
        (tmp_path / f"{name}.json").write_text(json.dumps(config))
        assert main(["train", "keypoint-crops", str(labels[0]), "--val", str(labels[1]), "--out",
                     str(tmp_path / name), "--config", str(tmp_path / f"{name}.json"), "--quiet"]) == 0  # fmt: skip
    before = json.loads((tmp_path / "alone" / "manifest.json").read_text())
    weights = (tmp_path / "alone" / "model.safetensors").read_bytes()
    capsys.readouterr()
    assert main(["pair-crops", str(tmp_path / "alone"), "--first-stage", str(tmp_path / "kp")]) == 0
    assert "validation after the first stage" in capsys.readouterr().out
    after = json.loads((tmp_path / "alone" / "manifest.json").read_text())
    trained = json.loads((tmp_path / "paired" / "manifest.json").read_text())
    # Training reads first_stage only to validate: the pairing is the paired training's.
    validation = after["history"][-1]["validation"]
    assert validation["found"] > 0 and validation["per_class"]
    assert validation == trained["history"][-1]["validation"]
    # Each class's 9 points' mean errors, of the stage the localisation takes for it: the
    # box fit's weights. Values that are no errors are named.
    sigmas = measured_point_sigmas(tmp_path / "alone")
    assert set(sigmas) == set(validation["per_class"])
    for name, errors in validation["per_class"].items():
        refined = name in validation["refine_classes"]
        np.testing.assert_allclose(sigmas[name], errors["refined_point_px" if refined else "first_stage_point_px"])  # fmt: skip
        np.testing.assert_allclose(np.mean(errors["refined_point_px"]), errors["refined_px"])
        np.testing.assert_allclose(np.mean(errors["first_stage_point_px"]), errors["first_stage_px"])  # fmt: skip
    broken = json.loads(json.dumps(trained))
    for errors in broken["history"][-1]["validation"]["per_class"].values():
        errors["refined_point_px"] = errors["first_stage_point_px"] = [-1.0] * 9
    (tmp_path / "paired" / "manifest.json").write_text(json.dumps(broken))
    with pytest.raises(DataFormatError, match=r"_point_px must be 9 numbers >= 0, got \[-1.0"):
        measured_point_sigmas(tmp_path / "paired")
    for errors in broken["history"][-1]["validation"]["per_class"].values():
        errors["refined_point_px"] = errors["first_stage_point_px"] = ["a"] * 9
    (tmp_path / "paired" / "manifest.json").write_text(json.dumps(broken))
    with pytest.raises(DataFormatError, match="must be 9 numbers"):
        measured_point_sigmas(tmp_path / "paired")
    # An error measured as 0 (exact points) weighs as a small one, not infinitely.
    for errors in broken["history"][-1]["validation"]["per_class"].values():
        errors["refined_point_px"] = errors["first_stage_point_px"] = [0.0] + [2.0] * 8
    (tmp_path / "paired" / "manifest.json").write_text(json.dumps(broken))
    for sigma in measured_point_sigmas(tmp_path / "paired").values():
        np.testing.assert_array_equal(sigma, [MIN_POINT_SIGMA_PX] + [2.0] * 8)
    assert after["config"] == trained["config"] and after["first_stage"] == trained["first_stage"]
    assert after["history"][-1]["validation_alone"] == before["history"][-1]["validation"]
    assert (tmp_path / "alone" / "model.safetensors").read_bytes() == weights
    assert main(["info", str(tmp_path / "alone")]) == 0
    assert f"paired     after {tmp_path / 'kp'}" in capsys.readouterr().out
    # Refused, in one line each: a model of another task, a crop stage without validation
    # data, and one whose validation data changed since it was trained.
    assert main(["pair-crops", str(tmp_path / "kp"), "--first-stage", str(tmp_path / "kp")]) == 2
    assert "not a keypoint crop model" in capsys.readouterr().err
    assert main(["train", "keypoint-crops", str(labels[0]), "--out", str(tmp_path / "noval"),
                 "--config", str(tmp_path / "alone.json"), "--quiet"]) == 0  # fmt: skip
    assert measured_point_sigmas(tmp_path / "noval") is None  # no two-stage validation
    capsys.readouterr()
    assert main(["pair-crops", str(tmp_path / "noval"), "--first-stage", str(tmp_path / "kp")]) == 2
    assert "without a validation split" in capsys.readouterr().err
    after["data_hashes"][str(labels[1])] = "0" * 64
    (tmp_path / "alone" / "manifest.json").write_text(json.dumps(after))
    assert main(["pair-crops", str(tmp_path / "alone"), "--first-stage", str(tmp_path / "kp")]) == 2
    err = capsys.readouterr().err
    assert "changed since" in err and str(labels[1]) in err
    # A validation path in the manifest that is no label dataset of ours is not opened.
    after["validation"] = [str(tmp_path)]
    (tmp_path / "alone" / "manifest.json").write_text(json.dumps(after))
    assert main(["pair-crops", str(tmp_path / "alone"), "--first-stage", str(tmp_path / "kp")]) == 2
    assert "not a label dataset" in capsys.readouterr().err


def test_the_crop_stages_summary_says_when_its_first_stage_found_nothing():
    alone = {"mean_px": 12.345, "start_mean_px": 20.0, "acc5_points": 0.25, "n_objects": 8.0}
    assert crop_validation_summary(alone) == ("validation: mean 9-point error 12.35 px from "
                                              "jittered windows 20.00 px, 5-px accuracy 0.2500, 8 objects")  # fmt: skip
    paired = {**alone, "refine_classes": ["chair"], "window_mean_px": 11.0, "found": 0.5}
    assert "mean 9-point error 12.35 px, refining chair" in crop_validation_summary(paired)
    nothing = {**paired, "mean_px": float("nan"), "refine_classes": [], "found": 0.0}
    assert crop_validation_summary(nothing) == ("validation after the first stage: it found none "
                                                "of the 8 objects; from jittered windows 11.00 px")  # fmt: skip


def test_a_crop_stage_started_from_the_first_stages_backbone(rooms, tmp_path, capsys):
    _, _, labels = rooms
    (tmp_path / "kp.json").write_text(json.dumps(QUICK))
    assert main(["train", "keypoints", str(labels[0]), "--out", str(tmp_path / "kp"),
                 "--config", str(tmp_path / "kp.json"), "--quiet"]) == 0  # fmt: skip
    # A rate of 1e-12 leaves every trained weight where it started: the first stage's.
    started = {**CROPS, "init_backbone": str(tmp_path / "kp"), "learning_rate": 1e-12}
    (tmp_path / "crops.json").write_text(json.dumps(started))
    assert main(["train", "keypoint-crops", str(labels[0]), "--out", str(tmp_path / "crops"),
                 "--config", str(tmp_path / "crops.json"), "--quiet"]) == 0  # fmt: skip
    first = load_file(tmp_path / "kp" / "model.safetensors")
    crops = load_file(tmp_path / "crops" / "model.safetensors")
    weights = [k for k in crops if k.startswith("backbone.") and k.endswith(".weight")]
    assert weights
    for key in weights:
        np.testing.assert_allclose(crops[key].numpy(), first[key].numpy(), atol=1e-8, err_msg=key)
    manifest = json.loads((tmp_path / "crops" / "manifest.json").read_text())
    assert manifest["init_backbone"]["model"] == str(tmp_path / "kp")
    assert len(manifest["init_backbone"]["weights_sha256"]) == 64
    # A first stage of another backbone is refused by name, before any training.
    other = {**QUICK, "keypoints": {**QUICK["keypoints"], "backbone": {
        **QUICK["keypoints"]["backbone"], "pyramid_channels": 16}}}  # fmt: skip
    (tmp_path / "kp2.json").write_text(json.dumps(other))
    assert main(["train", "keypoints", str(labels[0]), "--out", str(tmp_path / "kp2"),
                 "--config", str(tmp_path / "kp2.json"), "--quiet"]) == 0  # fmt: skip
    (tmp_path / "crops2.json").write_text(json.dumps({**started, "init_backbone": str(tmp_path / "kp2")}))  # fmt: skip
    capsys.readouterr()
    assert main(["train", "keypoint-crops", str(labels[0]), "--out", str(tmp_path / "crops2"),
                 "--config", str(tmp_path / "crops2.json"), "--quiet"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "kp2" in err and "manifest.json" in err and "backbone" in err
    assert not (tmp_path / "crops2").exists()
