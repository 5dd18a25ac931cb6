"""The bad-input corpus at the command line: each case runs one ``workbench`` command on an
input broken the way users break them (a config, a label table, a manifest, a model folder,
an option out of range, the same image twice) and asserts exit 2 with one line on stderr
that names the file or option and the field, no traceback, and no output written.

The reader-level corpus is ``test_bad_inputs.py``; this one covers the commands that train,
calibrate, localise and lift, whose checks sit above the readers.

Cost: about 15 s on one test worker.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import data_recipes
from workbench.cli import main

COMMANDS: dict[str, Callable] = {}


def command_case(*named: str):
    """Register a case: the builder gets the shared inputs and a fresh folder and returns
    (arguments, the output path that must not appear); every string of ``named`` must be
    in the error line."""

    def register(build):
        COMMANDS[build.__name__] = (build, named)
        return build

    return register


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A tiny indoor room, its label dataset and a one-epoch keypoint model."""
    root = tmp_path_factory.mktemp("inputs")
    room = data_recipes.run("indoor_rooms", root / "room", preset="tiny", progress=False)
    assert main(["labels", str(room), "--out", str(root / "labels"), "--quiet"]) == 0
    labels = next((root / "labels").iterdir())
    model = root / "keypoints"
    args = ["train", "keypoints", str(labels), "--out", str(model), "--epochs", "1", "--quiet"]
    assert main(args) == 0
    return {"room": room, "labels": labels, "keypoints": model}


def copied(source: Path, target: Path) -> Path:
    shutil.copytree(source, target)
    return target


def training_with_config(tmp: Path, name: str, text: str, task: str, data: Path):
    """``train TASK DATA --config NAME`` with the config file ``name`` holding ``text``:
    (its arguments, the model folder that must not appear)."""
    (tmp / name).write_text(text)
    out = tmp / "model"
    return ["train", task, str(data), "--config", str(tmp / name), "--out", str(out)], out


@command_case("nan.json", "learning_rate")
def config_learning_rate_nan(inputs, tmp):
    return training_with_config(tmp, "nan.json", '{"learning_rate": NaN}', "keypoints", inputs["labels"])  # fmt: skip


@command_case("huge.json", "learning_rate")
def config_learning_rate_overflow(inputs, tmp):
    return training_with_config(tmp, "huge.json", '{"learning_rate": 1e999}', "keypoints", inputs["labels"])  # fmt: skip


@command_case("frame_labels.parquet", "[u3]")
def label_corner_nan(inputs, tmp):
    labels = copied(inputs["labels"], tmp / "labels")
    table = pd.read_parquet(labels / "frame_labels.parquet")
    table.loc[table.index[table["kept"]][0], "u3"] = np.nan
    table.to_parquet(labels / "frame_labels.parquet", index=False)
    out = tmp / "model"
    return ["train", "keypoints", str(labels), "--epochs", "1", "--out", str(out)], out


@command_case("manifest.json", "[scene_dir]")
def label_manifest_scene_dir_elsewhere(inputs, tmp):
    labels = copied(inputs["labels"], tmp / "labels")
    manifest = json.loads((labels / "manifest.json").read_text())
    manifest["scene_dir"] = str(tmp / "nowhere")
    (labels / "manifest.json").write_text(json.dumps(manifest))
    out = tmp / "loc"
    return ["localisation", str(inputs["room"]), "--labels", str(labels), "--model", str(inputs["keypoints"]), "--out", str(out)], out  # fmt: skip


@command_case("harbour_big_s1", "no preset 'big'")
def scene_name_without_its_preset(inputs, tmp):
    good = tmp / "harbour_tiny_s0"
    return ["scenes", str(good), str(tmp / "harbour_big_s1")], good


@command_case("twin", "holds the same data as the training folder")
def validation_copy_of_the_training_data(inputs, tmp):
    twin = copied(inputs["labels"], tmp / "twin")
    out = tmp / "model"
    return ["train", "keypoints", str(inputs["labels"]), "--val", str(twin), "--epochs", "1", "--out", str(out)], out  # fmt: skip


def localise_with_tampered_weights(inputs, tmp, pick, change):
    """Localise with a copy of the keypoint model whose first tensor ``pick`` accepts (by
    sorted name) is replaced by ``change(tensor)``."""
    from safetensors.numpy import load_file, save_file

    model = copied(inputs["keypoints"], tmp / "model")
    tensors = load_file(model / "model.safetensors")
    name = sorted(k for k, v in tensors.items() if pick(v))[0]
    tensors[name] = change(tensors[name])
    save_file(tensors, model / "model.safetensors")
    out = tmp / "loc"
    return ["localisation", str(inputs["room"]), "--labels", str(inputs["labels"]), "--model", str(model), "--out", str(out)], out  # fmt: skip


@command_case("model.safetensors", "not finite")
def model_weights_nan(inputs, tmp):
    return localise_with_tampered_weights(
        inputs, tmp, lambda v: v.dtype.kind == "f", lambda v: np.full_like(v, np.nan)
    )


@command_case("model.safetensors", "shape")
def model_tensor_reshaped(inputs, tmp):
    return localise_with_tampered_weights(
        inputs, tmp, lambda v: v.ndim == 4, lambda v: v[:, :1].copy()
    )


@command_case("crop.json", "crop_size")
def multibin_crop_negative(inputs, tmp):
    return training_with_config(tmp, "crop.json", '{"crop_size": -5}', "multibin", inputs["room"])


@command_case("dims.json", "one mean (h, w, l) per class")
def multibin_mean_dims_a_class_short(inputs, tmp):
    return training_with_config(tmp, "dims.json", '{"mean_dims": [[1.0, 1.0, 1.0]]}', "multibin", inputs["room"])  # fmt: skip


@command_case("given twice")
def calibrate_one_image_twice(inputs, tmp):
    image = next((inputs["room"] / "frames" / "color").iterdir())
    out = tmp / "camera.json"
    return ["calibrate", str(image), str(image), "--board", "9x6", "--square", "0.025", "--out", str(out)], out  # fmt: skip


@command_case("copy.png", "the same bytes as")
def calibrate_a_copy_of_an_image(inputs, tmp):
    image = next((inputs["room"] / "frames" / "color").iterdir())
    shutil.copyfile(image, tmp / "copy.png")
    out = tmp / "camera.json"
    return ["calibrate", str(image), str(tmp / "copy.png"), "--board", "9x6", "--square", "0.025", "--out", str(out)], out  # fmt: skip


@command_case("--subpix-window", "too large")
def calibrate_subpixel_window_larger_than_the_image(inputs, tmp):
    images = sorted((inputs["room"] / "frames" / "color").iterdir())[:2]
    out = tmp / "camera.json"
    return ["calibrate", *map(str, images), "--board", "9x6", "--square", "0.025", "--subpix-window", "100000", "--out", str(out)], out  # fmt: skip


@command_case("mesh has no classes", "--method dense_faces_cc")
def backproject_class_method_on_a_mesh_without_classes(inputs, tmp):
    room = copied(inputs["room"], tmp / "room")
    labels = np.load(room / "mesh_labels.npz")
    arrays = {k: labels[k] for k in labels.files}
    arrays["class_id"] = np.full_like(arrays["class_id"], -1)
    arrays.pop("face_class_id", None)
    np.savez(room / "mesh_labels.npz", **arrays)
    out = tmp / "bp"
    return ["backproject", str(room), "--oracle", "perfect", "--method", "dense_faces_cc", "--out", str(out)], out  # fmt: skip


@command_case("nowhere", "model folder not found")
def pair_crops_without_a_crop_stage(inputs, tmp):
    out = tmp / "nowhere"
    return ["pair-crops", str(out), "--first-stage", str(inputs["keypoints"])], out


@command_case("keypoints", "manifest.json", "not a keypoint crop model")
def pair_crops_on_a_keypoint_model(inputs, tmp):
    model = copied(inputs["keypoints"], tmp / "keypoints")
    return ["pair-crops", str(model), "--first-stage", str(inputs["keypoints"])], tmp / "none"


def test_command_corpus_covers_the_commands(inputs, tmp_path):
    commands = set()
    for name, (build, _) in COMMANDS.items():
        (tmp_path / name).mkdir()
        commands.add(build(inputs, tmp_path / name)[0][0])
    assert {"train", "localisation", "calibrate", "backproject", "scenes"} <= commands


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_bad_command_input_is_one_named_line(inputs, tmp_path, capsys, name):
    build, named = COMMANDS[name]
    args, out = build(inputs, tmp_path)
    capsys.readouterr()
    assert main([*args, "--quiet"]) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    for text in named:
        assert text in lines[0], lines[0]
    assert not Path(out).exists()
