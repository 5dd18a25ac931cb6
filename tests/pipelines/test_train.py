"""The one training driver (``pipelines.train``): the four kinds share the optimisation
config, the run (split checks, resume, checkpoints, summary) and the command's options; a
validation copy of the training data, a config of another kind and bad optimisation fields
are refused by name. Cost: about 10 s (a refine3d scene of 12 frames, two 1-epoch runs of a
tiny network).

Cost: about 7 s on one test worker."""

import dataclasses
import json
import math
import shutil

import pandas as pd
import pytest

import data_recipes
from workbench.cli import build_parser, main
from workbench.config import to_dict
from workbench.dataio.errors import DataFormatError
from workbench.dataio.models import read_model
from workbench.models.optimisation import Optimisation
from workbench.pipelines import train
from workbench.pipelines.progress import QUIET

TINY_REFINE = {"epochs": 2, "batch_size": 8, "warmup_steps": 1, "threads": 1, "grid_size": 16,
               "channels": [4, 8], "hidden": 16, "frame_step": 4}  # fmt: skip


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    return [
        data_recipes.run(
            "worksite_rgbd",
            root / f"s{seed}",
            preset="tiny",
            seed=seed,
            n_frames=12,
            speed=1.0,
            progress=False,
        )  # fmt: skip
        for seed in (0, 1)
    ]


def test_every_kind_extends_the_shared_optimisation():
    shared = {f.name for f in dataclasses.fields(Optimisation)}
    assert {"epochs", "batch_size", "learning_rate", "seed", "threads", "device"} <= shared
    for kind, task in train.TASKS.items():
        assert issubclass(task.config_type, Optimisation), kind
        config = task.config_type()
        assert shared <= set(to_dict(config)), kind
        assert train.config_from_dict(kind, {}) == config


@pytest.mark.parametrize("kind", list(train.TASKS))
@pytest.mark.parametrize(
    ("field", "value", "words"),
    [("learning_rate", math.nan, "learning_rate must be a finite number > 0"),
     ("learning_rate", 0.0, "learning_rate must be a finite number > 0"),
     ("epochs", 0, "epochs must be >= 1"), ("weight_decay", -1.0, "weight_decay"),
     ("device", "tpu", "device must be 'cpu' or 'cuda'")],
)  # fmt: skip
def test_bad_optimisation_fields_are_named_for_every_kind(kind, field, value, words):
    with pytest.raises(ValueError, match=words):
        train.config_from_dict(kind, {field: value})


def test_an_unknown_kind_and_a_config_of_another_kind_are_refused(scenes, tmp_path):
    with pytest.raises(
        ValueError, match="known: detector, keypoints, keypoint-crops, refine3d, multibin"
    ):
        train.main("segmenter", None, scenes[:1], [], tmp_path / "m")
    with pytest.raises(TypeError, match="a refine3d run takes a Refine3DConfig"):
        train.main("refine3d", train.TASKS["multibin"].config_type(), scenes[:1], [], tmp_path / "m")  # fmt: skip
    assert not (tmp_path / "m").exists()


def test_a_copy_of_the_training_scene_is_no_validation_split(scenes, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(scenes[0], copy)
    config = train.config_from_dict("refine3d", TINY_REFINE)
    with pytest.raises(DataFormatError, match="same data as the training folder") as err:
        train.main("refine3d", config, [scenes[0]], [copy], tmp_path / "m", progress=QUIET)
    assert str(copy) in str(err.value)
    assert not (tmp_path / "m").exists()


def test_a_run_and_its_resumption_give_the_uninterrupted_weights(scenes, tmp_path):
    config = train.config_from_dict("refine3d", TINY_REFINE)
    whole = train.main("refine3d", config, [scenes[0]], [scenes[1]], tmp_path / "whole")
    assert whole.summary == {
        "task": "refine3d", "out_dir": str(tmp_path / "whole"), "epochs_done": 2,
        "validation": whole.manifest["history"][-1]["validation"],
    }  # fmt: skip
    # The default geometric anchors also report the geometric boxes' own IoU (the start),
    # the corrections chosen per class with their IoU, and the box quality's AP.
    assert set(whole.summary["validation"]) == {
        "mean_iou",
        "iou50",
        "start_mean_iou",
        "start_iou50",
        "corrections",
        "chosen_mean_iou",
        "chosen_iou50",
        "quality_ap",
    }
    chosen = whole.summary["validation"]["corrections"]
    assert chosen and all(set(parts) <= {"position", "size", "yaw"} for parts in chosen.values())
    assert whole.validation_line().startswith("validation: mean IoU_vol")
    json.dumps(whole.summary)
    first = dataclasses.replace(config, epochs=1)
    train.main("refine3d", first, [scenes[0]], [scenes[1]], tmp_path / "parts")
    resumed = train.main("refine3d", config, [scenes[0]], [scenes[1]], tmp_path / "parts", resume=True)  # fmt: skip
    assert [r.epoch for r in resumed.reports] == [2]
    a, _, _ = read_model(tmp_path / "whole")
    b, manifest, _ = read_model(tmp_path / "parts")
    assert a.keys() == b.keys() and all(a[k].equal(b[k]) for k in a)
    assert manifest["epochs_done"] == 2 and len(manifest["history"]) == 2


def test_resuming_onto_another_kind_is_refused_before_any_sample_is_read(scenes, tmp_path):
    config = train.config_from_dict("refine3d", {**TINY_REFINE, "epochs": 1})
    train.main("refine3d", config, [scenes[0]], [], tmp_path / "m")
    with pytest.raises(DataFormatError, match="a refine3d model, not a multibin"):
        train.main("multibin", None, [scenes[0]], [], tmp_path / "m", resume=True)


def _weight(weights):
    """The name of the first floating-point tensor with a dimension to cut."""
    return next(k for k, v in weights.items() if v.is_floating_point() and v.ndim and len(v) > 1)


def _tampered(folder, target, change):
    """A copy of the model folder ``folder`` at ``target`` with its weights changed."""
    from safetensors.torch import save_file

    shutil.copytree(folder, target)
    weights, _, _ = read_model(target)
    save_file(change(dict(weights)), str(target / "model.safetensors"))
    return target


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda w: {k: v for k, v in w.items() if k != _weight(w)}, "missing: the manifest's config and classes need this tensor"),
        (lambda w: {**w, "extra.weight": w[_weight(w)].clone()}, "a tensor that the manifest's config and classes do not have"),
        (lambda w: {**w, _weight(w): w[_weight(w)][:1].clone()}, "shape ("),
        (lambda w: {**w, _weight(w): w[_weight(w)].double()}, "dtype torch.float64"),
    ],
)  # fmt: skip
def test_weights_that_do_not_fit_the_manifest_are_named(scenes, tmp_path, change, words):
    from workbench.pipelines.refine3d import load_refiner

    config = train.config_from_dict("refine3d", {**TINY_REFINE, "epochs": 1})
    train.main("refine3d", config, [scenes[0]], [], tmp_path / "m")
    bad = _tampered(tmp_path / "m", tmp_path / "bad", change)
    with pytest.raises(DataFormatError, match=words.replace("(", r"\(")) as err:
        load_refiner(bad)
    assert "model.safetensors" in str(err.value) and "[" in str(
        err.value
    )  # the file and the tensor
    # The command says so in one line, exit 2 (not an internal error).
    assert main(["worksite", str(scenes[0]), "--refine", str(bad), "--out", str(tmp_path / "ws"), "--quiet"]) == 2  # fmt: skip


def test_a_second_run_on_the_same_folder_stops_at_once(scenes, tmp_path):
    import subprocess
    import sys

    from workbench.dataio.errors import OutputError

    out = tmp_path / "m"
    # Another process holds the folder for its whole run, as a training run does.
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom workbench.dataio.atomic import run_lock\n"
         f"with run_lock({str(out)!r}):\n    print('held', flush=True)\n    sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        config = train.config_from_dict("refine3d", {**TINY_REFINE, "epochs": 1})
        with pytest.raises(OutputError, match=rf"another workbench run is writing this output \(pid {holder.pid}\)"):  # fmt: skip
            train.main("refine3d", config, [scenes[0]], [], out)
    finally:
        holder.stdin.close()
        holder.wait()
    assert not out.exists()
    # Once it is gone, the run goes ahead; its own checkpoints commit under its lock.
    assert train.main("refine3d", config, [scenes[0]], [], out).manifest["epochs_done"] == 1
    assert not (tmp_path / ".m.lock").exists() and not (tmp_path / ".m.run.lock").exists()


def test_every_kind_takes_the_same_options():
    parser = build_parser("train")
    shared = {"--out", "--val", "--config", "--epochs", "--device", "--threads", "--resume", "--record"}  # fmt: skip
    for kind in train.TASKS:
        args = parser.parse_args(["train", kind, "DATA", "--out", "OUT"])
        assert args.model_kind == kind and args.func.__name__ == "cmd_train"
        sub = next(a for a in parser._actions if a.dest == "command").choices["train"]
        child = next(a for a in sub._actions if a.dest == "model_kind").choices[kind]
        options = {o for a in child._actions for o in a.option_strings}
        assert shared <= options, kind


def test_the_command_prints_the_validation_and_refuses_a_bad_config(scenes, tmp_path, capsys):
    config = tmp_path / "quick.json"
    config.write_text(json.dumps({**TINY_REFINE, "epochs": 1}))
    code = main(["train", "refine3d", str(scenes[0]), "--val", str(scenes[1]), "--out",
                 str(tmp_path / "m"), "--config", str(config), "--quiet"])  # fmt: skip
    assert code == 0
    assert capsys.readouterr().out.startswith("validation: mean IoU_vol")
    config.write_text(json.dumps({**TINY_REFINE, "learning_rate": -1}))
    code = main(["train", "refine3d", str(scenes[0]), "--out", str(tmp_path / "m2"), "--config", str(config), "--quiet"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and str(config) in err and "learning_rate" in err
    assert not (tmp_path / "m2").exists()


def test_a_refinement_that_predicts_the_yaw_runs_in_the_worksite(scenes, tmp_path):
    # predict_yaw: eight outputs trained, saved, loaded and used by the learned lifting,
    # whose boxes then carry yaws of their own, not the anchors'.
    from workbench.pipelines.refine3d import load_refiner

    config = train.config_from_dict("refine3d", {**TINY_REFINE, "epochs": 1, "predict_yaw": True})
    result = train.main("refine3d", config, [scenes[0]], [scenes[1]], tmp_path / "m")
    assert result.manifest["config"]["predict_yaw"] is True
    refiner = load_refiner(tmp_path / "m")
    assert refiner.model.head[-1].out_features == 8
    out = tmp_path / "ws"
    args = ["worksite", str(scenes[0]), "--oracle", "perfect", "--refine", str(tmp_path / "m")]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    lifted = pd.read_parquet(out / "lifted.parquet")
    assert len(lifted) and lifted["yaw"].notna().any()


def test_an_older_refinement_manifest_loads_as_the_papers_network():
    # Written before the yaw output and the geometric anchors: six outputs on frustum cubes.
    from workbench.pipelines.refine3d import refine_config_from_dict

    old = refine_config_from_dict({"epochs": 30, "grid_size": 24})
    assert old.predict_yaw is False and old.anchors == "frustum" and old.size_priors == ()
    new = refine_config_from_dict({"predict_yaw": True, "anchors": "geometric"})
    assert new.predict_yaw is True and new.anchors == "geometric"
    assert new.predict_quality is False  # written before the box-quality output
    assert refine_config_from_dict(
        {"anchors": "geometric", "predict_quality": True}
    ).predict_quality
