"""The detector end to end on tiny recipe scenes: `workbench train detector`, `detect`,
`backproject --model`, resuming, label datasets as training data, and the errors.

Cost: about 15 s on one test worker."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import data_recipes
from workbench.cli import main
from workbench.dataio.atomic import is_recording
from workbench.dataio.coco import read_coco, read_coco_results
from workbench.dataio.errors import DataFormatError
from workbench.dataio.models import read_model
from workbench.dataio.scene_folder import read_scene
from workbench.image_boxes import boxes_from_coco
from workbench.pipelines import train
from workbench.pipelines.detection import (
    detect_scene,
    evaluate_scene,
    load_detector,
    load_samples,
)

pytestmark = pytest.mark.slow

# A short run on 6 frames (seconds on 2 cores); the default network.
# One thread: on a loaded machine OpenMP's waiting threads, not the work, set the pace.
QUICK = {"batch_size": 6, "warmup_steps": 5, "learning_rate": 0.005, "input_scale": 0.5,
         "validate_every": 20, "checkpoint_every": 20, "threads": 1}  # fmt: skip


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    return [
        data_recipes.run(
            "indoor_rooms", root / f"s{seed}", preset="tiny", seed=seed, progress=False
        )
        for seed in (0, 1)
    ]


@pytest.fixture(scope="module")
def trained(scenes, tmp_path_factory):
    root = tmp_path_factory.mktemp("model")
    config = root / "config.json"
    config.write_text(json.dumps(QUICK))
    args = ["train", "detector", str(scenes[0]), str(scenes[1]), "--out", str(root / "m"),
            "--epochs", "60", "--config", str(config), "--quiet", "--record", str(root / "train.rrd")]  # fmt: skip
    assert main(args) == 0
    return root


def test_training_writes_a_model_folder_and_a_recording(trained, scenes):
    weights, manifest, _ = read_model(trained / "m")
    assert manifest["task"] == "detector" and manifest["epochs_done"] == 60
    assert manifest["train"] == [str(scenes[0])] and manifest["validation"] == [str(scenes[1])]
    assert manifest["config"]["epochs"] == 60 and manifest["config"]["input_scale"] == 0.5
    assert set(manifest["data_hashes"]) == {str(scenes[0]), str(scenes[1])}
    assert {"torch", "workbench"} <= set(manifest["versions"])
    history = manifest["history"]
    assert [h["epoch"] for h in history] == list(range(1, 61))
    assert [h["epoch"] for h in history if h["validation"]] == [20, 40, 60]
    assert set(history[-1]["validation"]) == {"AP", "AP50", "AP75"}
    assert history[-1]["losses"]["total"] < history[0]["losses"]["total"]
    assert manifest["classes"] == list(read_scene(scenes[0]).classes)
    assert is_recording(trained / "train.rrd")
    assert weights  # named tensors, read without pickle
    rr_chunk = pytest.importorskip("rerun.chunk")
    paths = set(rr_chunk.RrdReader(str(trained / "train.rrd")).store().schema().entity_paths())
    assert {"/train/loss/total", "/train/loss/heatmap", "/validation/AP/AP50",
            "/validation/samples/0/image", "/validation/samples/0/truth",
            "/validation/samples/0/predicted"} <= paths  # fmt: skip


def test_detector_finds_the_objects_of_its_training_scene(trained, scenes):
    scene = read_scene(scenes[0])
    evaluation = evaluate_scene(scene, detect_scene(scene, load_detector(trained / "m", threads=1)))
    # 60 steps on 6 frames: not a converged model, but one that has learnt the objects.
    assert evaluation.result.stats["AP50"] >= 0.5
    assert evaluation.truth["found"].mean() >= 0.5


def test_detect_writes_coco_results_equal_to_python(trained, scenes, tmp_path, capsys):
    out = tmp_path / "results.json"
    args = [
        "detect",
        str(scenes[1]),
        "--model",
        str(trained / "m"),
        "--out",
        str(out),
        "--threads",
        "1",
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "AP50" in printed and "truth: the tight boxes of the instance masks" in printed
    # evaluate against the scene folder scores the same truth: the same numbers.
    assert main(["evaluate", str(scenes[1]), str(out), "--out", str(tmp_path / "s.json")]) == 0
    again = capsys.readouterr().out
    stats = json.loads((tmp_path / "s.json").read_text())
    assert f"AP {stats['AP']:.4f}" in printed and f"AP50 {stats['AP50']:.4f}" in printed
    assert "instance masks" in again and stats["truth"] == "instance masks"
    assert main(["evaluate", str(scenes[1]), str(out), "--metric", "voc07"]) == 2
    scene = read_scene(scenes[1])
    python = detect_scene(scene, load_detector(trained / "m", threads=1))
    results = read_coco_results(out)
    assert len(results) == len(python)
    # COCO measures from the pixel's corner: x = x1 + 0.5 (boxes.boxes_to_coco).
    np.testing.assert_allclose(results["x"], python["x1"] + 0.5)
    np.testing.assert_allclose(results["x"] + results["w"], python["x2"] + 0.5)
    np.testing.assert_allclose(results["score"], python["score"])
    classes = list(scene.classes)
    assert [classes[c - 1] for c in results["category_id"]] == list(python["class"])
    # The detections lie inside the frames.
    K = scene.frames[0].camera.intrinsics
    assert python["x1"].min() >= -0.5 and python["x2"].max() <= K.width - 0.5
    # A second run replaces the result file it wrote; --record colours by outcome.
    assert main(args + ["--record", str(tmp_path / "detect.rrd")]) == 0
    rr_chunk = pytest.importorskip("rerun.chunk")
    paths = set(rr_chunk.RrdReader(str(tmp_path / "detect.rrd")).store().schema().entity_paths())
    assert {"/camera/rgb", "/camera/detections", "/camera/missed", "/ap"} <= paths


def test_backproject_with_the_model(trained, scenes, tmp_path):
    out = tmp_path / "bp"
    args = [
        "backproject",
        str(scenes[0]),
        "--model",
        str(trained / "m"),
        "--out",
        str(out),
        "--threads",
        "1",
    ]
    assert main(args) == 0
    assert (out / "objects.parquet").is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_view_boxes"] > 0


def test_resume_equals_an_uninterrupted_run(scenes, tmp_path):
    config = tmp_path / "config.json"
    config.write_text(json.dumps(QUICK))
    base = ["train", "detector", str(scenes[0]), "--config", str(config), "--quiet"]
    assert main(base + ["--out", str(tmp_path / "full"), "--epochs", "3"]) == 0
    assert main(base + ["--out", str(tmp_path / "part"), "--epochs", "2"]) == 0
    assert main(base + ["--out", str(tmp_path / "part"), "--epochs", "3", "--resume"]) == 0
    full, m_full, _ = read_model(tmp_path / "full")
    part, m_part, _ = read_model(tmp_path / "part")
    assert all(np.array_equal(full[k].numpy(), part[k].numpy()) for k in full)
    assert [h["epoch"] for h in m_part["history"]] == [1, 2, 3]
    # Done is done: resuming needs more epochs.
    assert main(base + ["--out", str(tmp_path / "part"), "--epochs", "3", "--resume"]) == 2
    # Another config cannot resume it.
    config.write_text(json.dumps({**QUICK, "learning_rate": 0.001}))
    assert main(base + ["--out", str(tmp_path / "part"), "--epochs", "4", "--resume"]) == 2
    # Nor the data of another recipe (other classes): named, before a weight is touched.
    config.write_text(json.dumps(QUICK))
    other = data_recipes.run("worksite_rgbd", tmp_path / "ws", preset="tiny", seed=0, n_frames=2, progress=False)  # fmt: skip
    with pytest.raises(DataFormatError, match="trained on the classes .* this run's data has"):
        train.main("detector", train.config_from_dict("detector", {**QUICK, "epochs": 4}), [other], [], tmp_path / "part", resume=True)  # fmt: skip


def test_label_dataset_as_training_data(scenes, tmp_path):
    assert main(["labels", str(scenes[0]), "--out", str(tmp_path / "labels"), "--quiet"]) == 0
    folder = next(p for p in (tmp_path / "labels").iterdir() if p.is_dir())
    samples = load_samples([folder], input_scale=0.5)
    coco = read_coco(folder / "coco.json")
    names = dict(zip(coco.categories["id"], coco.categories["name"], strict=True))
    truth = samples.truth_table()
    xyxy = boxes_from_coco(coco.annotations[["x", "y", "w", "h"]].to_numpy())  # corner -> centre
    expected = pd.DataFrame(
        {
            "class": coco.annotations["category_id"].map(names),
            "x1": xyxy[:, 0],
            "y1": xyxy[:, 1],
            "x2": xyxy[:, 2],
            "y2": xyxy[:, 3],
        }
    )
    assert len(truth) == len(expected) > 0
    # A label folder whose scene_dir now holds another scene is refused.
    manifest_path = folder / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest_path.write_text(json.dumps({**manifest, "scene_dir": str(scenes[1])}))
    with pytest.raises(DataFormatError, match="not the labelled"):
        load_samples([folder], input_scale=0.5)
    manifest_path.write_text(json.dumps(manifest))
    # Through the network scale and back: the same boxes.
    ordered = truth.sort_values(["class", "x1", "y1"]).reset_index(drop=True)
    wanted = expected.sort_values(["class", "x1", "y1"]).reset_index(drop=True)
    np.testing.assert_allclose(
        ordered[["x1", "y1", "x2", "y2"]], wanted[["x1", "y1", "x2", "y2"]], atol=1e-9
    )


def run_cli(*args):
    code = "import sys; from workbench.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run(
        [sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True
    )


def test_errors_are_one_line(scenes, tmp_path, capsys):
    def fails(*args) -> str:
        # --quiet: only the error is left on stderr (status lines go there too otherwise).
        assert main([str(a) for a in args] + ["--quiet"]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1, err
        return err

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    # One run as a process: a line on stderr, exit code 2, no traceback.
    result = run_cli("train", "detector", scenes[0], "--out", mine, "--epochs", "1")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert (mine / "notes.txt").read_text() == "keep"
    assert "not a model folder" in fails(
        "detect", scenes[0], "--model", mine, "--out", tmp_path / "r.json"
    )
    assert "neither a label dataset nor a scene folder" in fails(
        "train", "detector", mine, "--out", tmp_path / "m", "--epochs", "1"
    )
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"detector": {"depth": 3}}))
    assert "detector: unknown keys ['depth']" in fails(
        "train", "detector", scenes[0], "--out", tmp_path / "m", "--config", bad
    )
    assert "both training and validation" in fails(
        "train", "detector", scenes[0], "--val", scenes[0], "--out", tmp_path / "m"
    )
    user_file = tmp_path / "results.json"
    user_file.write_text('{"mine": 1}')
    fails("detect", scenes[0], "--model", tmp_path / "m", "--out", user_file)
    assert user_file.read_text() == '{"mine": 1}'
    assert not Path(tmp_path / "m").exists()


def test_detection_in_frame_batches_on_processes_writes_the_same_results(trained, tmp_path):
    room = data_recipes.run(
        "indoor_rooms", tmp_path / "room", preset="tiny", seed=2, n_frames=18, progress=False
    )
    base = ["detect", str(room), "--model", str(trained / "m"), "--threads", "1", "--quiet"]
    assert main(base + ["--out", str(tmp_path / "one.json")]) == 0
    batched = ["--workers", "2", "--frames-per-task", "8"]  # three tasks: 8, 8 and 2 frames
    assert main(base + ["--out", str(tmp_path / "tasks.json")] + batched) == 0
    assert (tmp_path / "tasks.json").read_bytes() == (tmp_path / "one.json").read_bytes()
    found = json.loads((tmp_path / "one.json").read_text())
    assert len({d["image_id"] for d in found}) > 8  # detections on frames of several tasks
