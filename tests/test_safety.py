"""Data safety end to end, through the `workbench` command: every case a new user met
(issue "Data safety and input validation"), each refused with a named error or handled
correctly, and no file outside the run's own outputs deleted, changed or read.

Cost: about 7 s on one test worker."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import data_recipes
from tests.dataio.test_readers import write_colmap
from tests.dataio.test_readers import write_tum as write_tum_sequence
from tests.dataio.test_scene_folder import make_scene
from tests.helpers import random_camera
from workbench.cli import main
from workbench.dataio.atomic import MARKER, output_lock
from workbench.dataio.scene_folder import write_scene

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory) -> Path:
    return data_recipes.run(
        "indoor_rooms", tmp_path_factory.mktemp("recipe") / "tiny", preset="tiny", progress=False
    )


def copy_scene(source: Path, target: Path, name: str | None = None) -> Path:
    shutil.copytree(source, target)
    if name is not None:
        meta = json.loads((target / "scene.json").read_text())
        meta["name"] = name
        (target / "scene.json").write_text(json.dumps(meta))
    return target


def small_scene(target: Path, name: str = "demo") -> Path:
    scene, images = make_scene(np.random.default_rng(3))
    out = write_scene(scene, target, images)
    meta = json.loads((out / "scene.json").read_text())
    meta["name"] = name
    (out / "scene.json").write_text(json.dumps(meta))
    return out


def snapshot(folder: Path, skip: Path | None = None) -> dict[str, str]:
    """{relative path: sha256} of every file under ``folder`` except under ``skip``."""
    files = {}
    for path in sorted(folder.rglob("*")):
        if skip is not None and (path == skip or skip in path.parents):
            continue
        if path.is_file() and not path.is_symlink():
            files[str(path.relative_to(folder))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return files


def user_folder(path: Path) -> Path:
    path.mkdir(parents=True)
    (path / "thesis.tex").write_text("years of work")
    return path


def run(args, capsys) -> tuple[int, str]:
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


# --------------------------------------------------------------------- scene names


def test_scene_named_like_an_existing_folder_does_not_replace_it(tmp_path, capsys):
    victim = user_folder(tmp_path / "home" / "me" / "data")
    scene = small_scene(tmp_path / "scene", name=str(victim))
    before = snapshot(tmp_path, skip=tmp_path / "out")
    code, err = run(["labels", scene, "--out", tmp_path / "out", "--quiet"], capsys)
    assert code == 0, err
    assert snapshot(tmp_path, skip=tmp_path / "out") == before
    folder = str(victim).lstrip("/").replace("/", "_")
    assert (tmp_path / "out" / folder / "manifest.json").is_file()


def test_scene_named_dot_is_an_error_and_other_labels_stay(tmp_path, capsys):
    first = small_scene(tmp_path / "a", name="kitchen")
    assert run(["labels", first, "--out", tmp_path / "out", "--quiet"], capsys)[0] == 0
    dot = small_scene(tmp_path / "b", name=".")
    before = snapshot(tmp_path)
    code, err = run(["labels", dot, "--out", tmp_path / "out", "--quiet"], capsys)
    assert code == 2
    assert "b/scene.json [name]: name '.' gives no usable folder name" in err
    assert snapshot(tmp_path) == before


def test_scene_name_cannot_leave_the_dataset_folder(tmp_path, capsys):
    scene = small_scene(tmp_path / "scene", name="../../escaped")
    code, err = run(["labels", scene, "--out", tmp_path / "data" / "out", "--quiet"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "data").iterdir()) == ["out"]
    assert (tmp_path / "data" / "out" / "escaped" / "manifest.json").is_file()
    assert not (tmp_path / "escaped").exists()


def test_two_scenes_with_one_name_fail_before_anything_is_written(tmp_path, capsys):
    a = small_scene(tmp_path / "a", name="room")
    b = small_scene(tmp_path / "b", name="Room")  # one folder on case-insensitive disks
    code, err = run(["labels", a, b, "--out", tmp_path / "out", "--quiet"], capsys)
    assert code == 2
    assert "both map to this output folder" in err
    assert not (tmp_path / "out").exists()


def test_labels_out_holding_the_input_scene_is_refused(tmp_path, capsys, tiny_scene):
    dataset = tmp_path / "D"
    scene = copy_scene(tiny_scene, dataset / "S", name="S")
    before = snapshot(tmp_path)
    code, err = run(["labels", scene, "--out", dataset, "--quiet"], capsys)
    assert code == 2
    assert "contains an input of this run" in err
    assert snapshot(tmp_path) == before


def test_labels_out_inside_the_scene_is_refused(tmp_path, capsys):
    scene = small_scene(tmp_path / "scene")
    code, err = run(["labels", scene, "--out", scene / "labels", "--quiet"], capsys)
    assert code == 2 and "lies inside the input scene" in err
    assert not (scene / "labels").exists()


def test_labels_never_replace_a_users_folder_even_with_force(tmp_path, capsys):
    scene = small_scene(tmp_path / "scene", name="demo")
    user_folder(tmp_path / "out" / "demo")
    before = snapshot(tmp_path)
    code, err = run(["labels", scene, "--out", tmp_path / "out", "--force", "--quiet"], capsys)
    assert code == 2 and "was not written by the workbench" in err
    assert snapshot(tmp_path) == before


# --------------------------------------------------------------------- back-projection outputs


def test_backproject_out_holding_the_scene_is_refused(tmp_path, capsys, tiny_scene):
    scene = copy_scene(tiny_scene, tmp_path / "project" / "scene")
    (tmp_path / "project" / "notes.txt").write_text("mine")
    before = snapshot(tmp_path)
    code, err = run(
        ["backproject", scene, "--oracle", "perfect", "--out", tmp_path / "project"], capsys
    )
    assert code == 2 and "contains an input of this run" in err
    assert snapshot(tmp_path) == before


def test_backproject_into_a_users_folder_is_refused_then_own_output_replaced(
    tmp_path, capsys, tiny_scene
):
    user = user_folder(tmp_path / "results")
    code, err = run(["backproject", tiny_scene, "--oracle", "perfect", "--out", user], capsys)
    assert code == 2 and "was not written by the workbench" in err
    assert (user / "thesis.tex").read_text() == "years of work"
    out = tmp_path / "bp"
    for _ in range(2):  # the second run replaces the first one's output
        code, err = run(["backproject", tiny_scene, "--oracle", "perfect", "--out", out], capsys)
        assert code == 0, err
    assert (out / MARKER).is_file() and (out / "summary.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bp", "results"]


def test_backproject_on_a_point_cloud_says_so(tmp_path, capsys, tiny_scene):
    from workbench.dataio.ply import read_ply_mesh, write_ply_mesh
    from workbench.structs import Mesh

    scene = copy_scene(tiny_scene, tmp_path / "scene")
    mesh, _ = read_ply_mesh(scene / "mesh.ply")
    write_ply_mesh(scene / "mesh.ply", Mesh(mesh.vertices, np.zeros((0, 3), int)))
    code, err = run(["backproject", scene, "--oracle", "perfect", "--out", tmp_path / "bp"], capsys)
    assert code == 2 and "mesh.ply: back-projection needs a triangle mesh" in err
    assert not (tmp_path / "bp").exists()


def test_record_and_summary_paths_never_replace_user_files(tmp_path, capsys, tiny_scene):
    notes = tmp_path / "notes.rrd"
    notes.write_text("not a recording")
    code, err = run(
        ["backproject", tiny_scene, "--oracle", "perfect", "--out", tmp_path / "bp",
         "--record", notes],
        capsys,
    )  # fmt: skip
    assert code == 2 and "is not a rerun recording the workbench wrote" in err
    assert notes.read_text() == "not a recording" and not (tmp_path / "bp").exists()
    gt = tmp_path / "gt.json"
    gt.write_text(
        json.dumps(
            {"images": [{"id": 1}], "annotations": [], "categories": [{"id": 1, "name": "a"}]}
        )
    )
    (tmp_path / "dt.json").write_text("[]")
    code, err = run(["evaluate", gt, tmp_path / "dt.json", "--out", gt], capsys)
    assert code == 2 and "is or lies inside an input of this run" in err
    summary = tmp_path / "summary.json"
    summary.write_text('{"mine": 1}')
    code, err = run(["evaluate", gt, tmp_path / "dt.json", "--out", summary], capsys)
    assert code == 2 and "is not a summary JSON the workbench wrote" in err
    summary.unlink()
    for _ in range(2):  # its own summary it replaces
        code, err = run(["evaluate", gt, tmp_path / "dt.json", "--out", summary], capsys)
        assert code == 0, err
    assert json.loads(summary.read_text())["written_by"] == "workbench evaluate"


def test_recipe_into_a_users_folder_is_refused(tmp_path, capsys):
    user = user_folder(tmp_path / "mine")
    code, err = run(
        ["recipe", "indoor_rooms", "--preset", "tiny", "--out", user, "--quiet"], capsys
    )
    assert code == 2 and "was not written by the workbench" in err
    assert sorted(p.name for p in user.iterdir()) == ["thesis.tex"]


# --------------------------------------------------------------------- imports stay in their folder


def test_tum_import_refuses_images_outside_the_sequence(tmp_path, capsys):
    root = tmp_path / "rgbd_dataset_freiburg1_x"
    write_tum_sequence(root, np.random.default_rng(0), n=5)
    secret = tmp_path / "secret.png"
    secret.write_bytes(b"private")
    lines = (root / "rgb.txt").read_text().splitlines()
    lines[1] = f"{lines[1].split()[0]} ../secret.png"
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    code, err = run(["import", "tum", root, "--out", tmp_path / "scene"], capsys)
    assert code == 2 and "rgb.txt:2: path '../secret.png' leaves its folder" in err
    assert not (tmp_path / "scene").exists()


def test_colmap_import_refuses_names_outside_the_image_folder(tmp_path, capsys):
    write_colmap(
        tmp_path / "sparse",
        random_camera(np.random.default_rng(1)),
        "7 1 0 0 0 0 0 0 1 /etc/hostname",
    )
    (tmp_path / "images").mkdir()
    code, err = run(
        ["import", "colmap", tmp_path / "sparse", "--images", tmp_path / "images",
         "--out", tmp_path / "scene"],
        capsys,
    )  # fmt: skip
    assert code == 2 and "images.txt:2: path '/etc/hostname' is absolute" in err
    assert not (tmp_path / "scene").exists()


def test_symlinked_image_out_of_the_scene_is_refused(tmp_path, capsys):
    scene = small_scene(tmp_path / "scene")
    outside = tmp_path / "private.png"
    shutil.copyfile(scene / "frames" / "color" / "000000.png", outside)
    (scene / "frames" / "color" / "000000.png").unlink()
    os.symlink(outside, scene / "frames" / "color" / "000000.png")
    code, err = run(["labels", scene, "--out", tmp_path / "out", "--quiet"], capsys)
    assert code == 2 and "outside its folder" in err
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------- skipping


def labels_status(tmp_path, scene, capsys) -> str:
    code = main(["labels", str(scene), "--out", str(tmp_path / "out"), "--quiet"])
    out, err = capsys.readouterr()
    assert code == 0, err
    return out.strip().splitlines()[-1]


def test_skip_checks_outputs_and_inputs(tmp_path, capsys, tiny_scene):
    scene = copy_scene(tiny_scene, tmp_path / "scene")
    target = tmp_path / "out" / json.loads((scene / "scene.json").read_text())["name"]
    assert labels_status(tmp_path, scene, capsys).endswith("labelled")
    assert labels_status(tmp_path, scene, capsys).endswith("skipped (unchanged)")
    (target / "frame_labels.parquet").unlink()
    assert labels_status(tmp_path, scene, capsys).endswith("labelled")
    table = pd.read_parquet(target / "objects.parquet")
    table.iloc[:1].to_parquet(target / "objects.parquet")
    assert labels_status(tmp_path, scene, capsys).endswith("labelled")
    assert len(pd.read_parquet(target / "objects.parquet")) == len(table)
    assert labels_status(tmp_path, scene, capsys).endswith("skipped (unchanged)")
    depth = sorted((scene / "frames" / "depth").iterdir())[0]
    depth.write_bytes(depth.read_bytes())  # same bytes: still unchanged
    assert labels_status(tmp_path, scene, capsys).endswith("skipped (unchanged)")
    import cv2

    image = cv2.imread(str(depth), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(depth), image + 1)
    assert labels_status(tmp_path, scene, capsys).endswith("labelled")


# --------------------------------------------------------------------- concurrency


def test_concurrent_writer_of_one_scene_fails_with_a_clear_message(tmp_path, capsys):
    scene = small_scene(tmp_path / "scene", name="demo")
    with output_lock(tmp_path / "out" / "demo"):
        code = main(["labels", str(scene), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert "another workbench run is writing this output" in err
    assert not (tmp_path / "out" / "demo").exists()


# --------------------------------------------------------------------- one line, never a traceback


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "workbench.cli", *map(str, args)],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip


def test_bad_inputs_end_in_one_line_not_a_traceback(tmp_path):
    scene = small_scene(tmp_path / "scene")
    meta = json.loads((scene / "scene.json").read_text())
    meta["format_version"] = "2"
    (scene / "scene.json").write_text(json.dumps(meta))
    (tmp_path / "gt.json").write_text(
        '{"images": [{"id": null}], "annotations": [], "categories": []}'
    )
    (tmp_path / "config.json").write_bytes(b"\xff\xfe")
    (tmp_path / "bad.json").write_text('{"no_such_field": 1}')
    cases = [
        (("info", scene), "scene.json [format_version]: expected an integer, got '2'"),
        (("info", tmp_path / "nowhere"), "nowhere: scene folder not found"),
        (("evaluate", tmp_path / "gt.json", tmp_path / "gt.json"), "gt.json [images[0].id]"),
        (("labels", scene, "--out", tmp_path / "o", "--config", tmp_path / "config.json"),
         "config.json:1: not UTF-8"),
        (("labels", scene, "--out", tmp_path / "o", "--config", tmp_path / "bad.json"),
         "bad.json: not a LabelConfig"),
    ]  # fmt: skip
    for args, message in cases:
        result = cli(*args)
        assert result.returncode == 2, (args, result.stderr)
        assert "Traceback" not in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1, result.stderr
        assert message in result.stderr, result.stderr


@pytest.mark.parametrize(
    "args, message",
    [
        (["backproject", "s", "--oracle", "perfect", "--out", "o", "--merge-iou", "1.5"], "must be <= 1.0"),
        (["backproject", "s", "--oracle", "perfect", "--out", "o", "--merge-iou", "nan"], "a finite number"),
        (["backproject", "s", "--oracle", "perfect", "--out", "o", "--dense-step", "0"], "must be > 0.0"),
        (["backproject", "s", "--oracle", "perfect", "--out", "o", "--component-gap", "-1"], "must be >= 0.0"),
        (["evaluate", "a", "b", "--iou", "0.5", "-0.1"], "must be >= 0.0"),
        (["labels", "s", "--out", "o", "--workers", "0"], "must be >= 1"),
        (["labels", "s", "--out", "o", "--record-frame-step", "two"], "an integer expected"),
        (["recipe", "indoor_rooms", "--out", "o", "--seed", "-3"], "must be >= 0"),
    ],
)  # fmt: skip
def test_numeric_options_are_range_checked(args, message, capsys):
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    assert message in capsys.readouterr().err


def test_error_in_a_worker_process_reaches_the_user_by_name(tmp_path, capsys):
    import cv2

    good = small_scene(tmp_path / "good", name="good")
    bad = small_scene(tmp_path / "bad", name="bad")
    cv2.imwrite(str(bad / "frames" / "depth" / "000010.png"), np.ones((5, 5), np.uint16))
    code = main(
        ["labels", str(good), str(bad), "--out", str(tmp_path / "out"), "--workers", "2", "--quiet"]
    )
    err = capsys.readouterr().err
    assert code == 2, err
    assert "bad/frames/depth/000010.png: depth image is 5x5" in err
    assert not (tmp_path / "out" / "bad").exists()


def test_labels_on_a_point_cloud_say_so(tmp_path, capsys, tiny_scene):
    from workbench.dataio.ply import read_ply_mesh, write_ply_mesh
    from workbench.structs import Mesh

    scene = copy_scene(tiny_scene, tmp_path / "scene")
    mesh, _ = read_ply_mesh(scene / "mesh.ply")
    write_ply_mesh(scene / "mesh.ply", Mesh(mesh.vertices, np.zeros((0, 3), int)))
    code, err = run(["labels", scene, "--out", tmp_path / "out", "--quiet"], capsys)
    assert code == 2 and "mesh.ply: labels need a triangle mesh" in err and "no faces" in err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_scene_without_frames_labels_its_objects(tmp_path, capsys, tiny_scene):
    scene = copy_scene(tiny_scene, tmp_path / "scene")
    index = scene / "frames" / "index.parquet"
    pd.read_parquet(index).iloc[:0].to_parquet(index, index=False)
    meta = json.loads((scene / "scene.json").read_text())
    meta["n_frames"] = 0
    (scene / "scene.json").write_text(json.dumps(meta))
    code, err = run(["labels", scene, "--out", tmp_path / "out", "--quiet"], capsys)
    assert code == 0, err
    manifest = json.loads((tmp_path / "out" / meta["name"] / "manifest.json").read_text())
    assert (
        manifest["n_labels_kept"] == 0 and manifest["n_objects_kept"] == manifest["n_objects"] > 0
    )
