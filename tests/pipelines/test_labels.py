"""The labels pipeline: outputs, skipping, atomicity.

Cost: about 3 s on one test worker."""

import json

import numpy as np
import pandas as pd
import pytest

import data_recipes
from workbench.dataio.coco import read_coco
from workbench.dataio.scene_folder import read_scene
from workbench.executors import SerialExecutor
from workbench.labels.export import SSP_CORNER_ORDER
from workbench.labels.pipeline import LabelConfig
from workbench.pipelines.labels import main as run_labels


def label_scenes(scene_dirs, out, config=None, **options):
    """The labels pipeline's summary table."""
    return run_labels(config, scene_dirs, out, **options).summary


def test_outputs_skip_and_atomicity(tmp_path):
    scene_dir = data_recipes.run("indoor_rooms", tmp_path / "scene", preset="tiny")
    summary = label_scenes([scene_dir], tmp_path / "labels", executor=SerialExecutor())
    name = read_scene(scene_dir).name
    out = tmp_path / "labels" / name
    for f in (
        "objects.parquet",
        "frame_labels.parquet",
        "sweeps.parquet",
        "coco.json",
        "manifest.json",
    ):
        assert (out / f).is_file()
    frame_labels = pd.read_parquet(out / "frame_labels.parquet")
    manifest = json.loads((out / "manifest.json").read_text())
    assert (
        manifest["n_labels_kept"]
        == int(frame_labels["kept"].sum())
        == summary.loc[0, "labels_kept"]
    )
    assert sum(manifest["counts"].values()) == len(frame_labels) + int(
        (~pd.read_parquet(out / "objects.parquet")["kept"]).sum()
    )
    coco = read_coco(out / "coco.json")
    assert len(coco.annotations) == manifest["n_labels_kept"]
    raw = json.loads((out / "coco.json").read_text())
    assert all(len(a["keypoints"]) == 27 for a in raw["annotations"])
    # singleshotpose: 21 numbers, centroid then corners in their order.
    kept = frame_labels[frame_labels["kept"]].iloc[0]
    line = (out / "singleshotpose" / f"{int(kept.frame_id):06d}.txt").read_text().splitlines()
    values = np.array(
        [
            float(x)
            for x in line[
                [
                    int(r.object_id)
                    for r in frame_labels[
                        (frame_labels.frame_id == kept.frame_id) & frame_labels.kept
                    ].itertuples()
                ].index(int(kept.object_id))
            ].split()
        ]
    )
    assert len(values) == 21
    K = read_scene(scene_dir).frames[0].camera.intrinsics
    assert values[1] == pytest.approx(kept.u8 / K.width, abs=1e-6)
    c = SSP_CORNER_ORDER[1]
    assert values[5] == pytest.approx(kept[f"u{c}"] / K.width, abs=1e-6)
    # A second run with the same inputs and config skips the scene.
    again = label_scenes([scene_dir], tmp_path / "labels", executor=SerialExecutor())
    assert again.loc[0, "status"] == "skipped (unchanged)"
    changed = label_scenes(
        [scene_dir],
        tmp_path / "labels",
        LabelConfig(min_box_px=11),
        executor=SerialExecutor(),
    )
    assert changed.loc[0, "status"] == "labelled"


def test_killed_run_leaves_no_half_written_dataset(tmp_path, monkeypatch):
    scene_dir = data_recipes.run("indoor_rooms", tmp_path / "scene", preset="tiny")
    import workbench.pipelines.labels as pipeline

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "singleshotpose_lines", boom)
    with pytest.raises(KeyboardInterrupt):
        label_scenes([scene_dir], tmp_path / "labels", executor=SerialExecutor())
    assert not any(p.name.endswith(("_s0", "tiny_s0")) for p in (tmp_path / "labels").glob("*"))
    assert [p for p in (tmp_path / "labels").glob("*") if not p.name.startswith(".")] == []


def test_label_folder_reads_back_as_the_stage_result(tmp_path):
    from workbench.pipelines.labels import label_scene_folder, read_labels

    scene_dir = data_recipes.run("indoor_rooms", tmp_path / "scene", preset="tiny")
    result = run_labels(None, [scene_dir], tmp_path / "labels", SerialExecutor())
    back = read_labels(result.folders[0])
    direct = label_scene_folder(read_scene(scene_dir), LabelConfig())
    pd.testing.assert_frame_equal(back.frame_labels, direct.frame_labels)
    pd.testing.assert_frame_equal(back.objects, direct.objects)
    assert back.counts() == direct.counts()


def test_folder_images_are_used_where_a_frame_has_them(tmp_path):
    """The worksite recipe's depth has sensor noise and holes; labelled from the folder, the
    stage sees that depth, not a clean rendering of the reconstruction."""
    from workbench.labels.pipeline import label_scene
    from workbench.pipelines.labels import label_scene_folder

    scene = read_scene(data_recipes.run("worksite_rgbd", tmp_path / "w", preset="tiny"))
    stored = label_scene_folder(scene, LabelConfig()).frame_labels
    rendered = label_scene(scene, LabelConfig()).frame_labels
    assert len(stored) == len(rendered)
    a, b = stored["visible_fraction_depth"], rendered["visible_fraction_depth"]
    assert not np.allclose(a.fillna(-1), b.fillna(-1))


def test_a_scene_that_fails_is_reported_and_the_others_are_labelled(tmp_path, capsys):
    from workbench.cli import main

    good = data_recipes.run("indoor_rooms", tmp_path / "good", preset="tiny")
    bad = data_recipes.run("indoor_rooms", tmp_path / "bad", preset="tiny", seed=1)
    (bad / "mesh.ply").write_bytes(b"ply\nbroken")  # found only when the task reads the scene
    summary = label_scenes([good, bad], tmp_path / "labels")
    assert summary["status"].iloc[0] == "labelled"
    assert summary["status"].iloc[1].startswith("failed: DataFormatError")
    assert "mesh.ply" in summary["status"].iloc[1]
    assert not (tmp_path / "labels" / read_scene(bad, load_mesh=False).name).exists()
    args = ["labels", str(good), str(bad), "--out", str(tmp_path / "labels"), "--quiet"]
    assert main(args) == 2
    captured = capsys.readouterr()
    assert "skipped (unchanged)" in captured.out and "failed: DataFormatError" in captured.out
    assert (
        "workbench labels: error: bad: DataFormatError: " in captured.err
        and "mesh.ply" in captured.err
    )


def test_the_frames_bar_counts_to_the_scenes_total(tmp_path, capsys):
    """Over several scenes the frames bar has the scenes' frame total (so an ETA), and a
    rerun that skips unchanged scenes still reaches it."""
    from workbench.pipelines.progress import Progress

    scenes = [
        data_recipes.run("indoor_rooms", tmp_path / "a", preset="tiny", seed=0, progress=False),
        data_recipes.run("harbour", tmp_path / "b", preset="tiny", seed=0, progress=False),
    ]
    total = sum(len(read_scene(d).frames) for d in scenes)
    for status in ("labelled", "skipped (unchanged)"):
        summary = label_scenes(
            scenes, tmp_path / "labels", executor=SerialExecutor(), progress=Progress()
        )
        assert set(summary["status"]) == {status}
        err = capsys.readouterr().err
        assert "frames labelled: 100%" in err and f"{total}/{total}" in err


@pytest.mark.parametrize("factor", [1000.0, 1 / 1000.0])
def test_a_depth_scale_off_by_1000_fails_the_scene_by_name(tmp_path, factor):
    """Depth in millimetres read as metres (or the reverse) would mark every label visible
    or occluded; the scene fails with scene.json's key instead, and the others go on."""
    import shutil

    good = data_recipes.run("indoor_rooms", tmp_path / "good", preset="tiny", progress=False)
    bad = tmp_path / "bad"
    shutil.copytree(good, bad)
    meta = json.loads((bad / "scene.json").read_text())
    (bad / "scene.json").write_text(json.dumps({**meta, "name": "bad", "depth_scale": meta["depth_scale"] * factor}))  # fmt: skip
    summary = label_scenes([good, bad], tmp_path / "labels", executor=SerialExecutor())
    status = dict(zip(summary["scene"], summary["status"], strict=True))
    assert status[read_scene(good).name] == "labelled"
    assert "scene.json [depth_scale]" in status["bad"] and "off by 1000" in status["bad"]


def test_the_plausible_depths_follow_the_mesh_or_the_sensor():
    from dataclasses import replace

    from tests.lift.test_backprojection import two_cube_scene
    from workbench.dataio.frame_images import SENSOR_DEPTH_RANGE, plausible_depth_range
    from workbench.structs import Mesh

    box = Mesh(np.array([[0, 0, 0], [3, 4, 0], [0, 0, 12]], np.float64), np.array([[0, 1, 2]]))
    scene = replace(two_cube_scene(), mesh=box)
    assert plausible_depth_range(scene) == pytest.approx((0.013, 130.0))  # diagonal 13 m
    assert plausible_depth_range(replace(scene, mesh=None)) == SENSOR_DEPTH_RANGE
