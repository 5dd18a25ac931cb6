import numpy as np
import pandas as pd
import pytest

import data_recipes
from data_recipes.common import box as box_mesh
from data_recipes.common import look_at, placed
from workbench.box_table import boxes_from_table
from workbench.boxes import Box3D, iou_3d, iou_3d_matrix
from workbench.dataio.scene_folder import read_scene
from workbench.detect.oracle import NoisyOracle, OracleConfig, truth_boxes_2d
from workbench.fuse.merge import merge_views
from workbench.lift.backproject import backproject
from workbench.lift.config import LiftConfig
from workbench.lift.mesh_index import MeshIndex
from workbench.pipelines.backprojection import BackprojectConfig, truth_boxes
from workbench.pipelines.backprojection import run as run_backprojection
from workbench.structs import Camera, Distortion, Frame, Intrinsics, Mesh, Scene


def two_cube_scene():
    """Two 1 m cubes on a floor, seen from two cameras."""
    parts = [
        (placed(box_mesh((10, 10, 0.1), 2), t=(0, 0, -0.05)), -1),
        (placed(box_mesh((1, 1, 1), 2), t=(0, 0, 0.5)), 0),
        (placed(box_mesh((1, 1, 1), 2), t=(3, 0, 0.5)), 1),
    ]
    vertices, faces, inst, n = [], [], [], 0
    for (v, f), i in parts:
        vertices.append(v)
        faces.append(f + n)
        inst.append(np.full(len(v), i))
        n += len(v)
    inst = np.concatenate(inst)
    mesh = Mesh(np.vstack(vertices), np.vstack(faces), None, inst, np.where(inst >= 0, 0, -1))
    intr = Intrinsics(300, 300, 159.5, 119.5, 320, 240)
    frames = (
        Frame(0, Camera(intr, Distortion(), look_at([1.5, -5, 3], [1.5, 0, 0.5]))),
        Frame(1, Camera(intr, Distortion(-0.2), look_at([1.5, 5, 3], [1.5, 0, 0.5]))),
    )
    truth = pd.DataFrame({"object_id": [0, 1], "class": ["cube", "cube"]})
    return Scene("cubes", mesh, frames, ("cube",), "+z", truth=truth)


def oracle_detections(scene):
    from workbench.render import Renderer

    mesh = scene.mesh
    renderer = Renderer(mesh.vertices, mesh.faces, mesh.instance_id[mesh.faces[:, 0]])
    truth = truth_boxes_2d(
        scene, instance_images=lambda f: renderer.render(f.camera, with_rgb=False).instance_id
    )
    return truth, NoisyOracle("perfect")(scene, truth)


@pytest.mark.parametrize("method", ["core", "dense", "faces", "faces_cc"])
def test_methods_on_two_cubes(method):
    scene = two_cube_scene()
    truth, det = oracle_detections(scene)
    assert len(det) == 4 and (det["score"] == 1.0).all()
    index = MeshIndex(
        scene.mesh.vertices, scene.mesh.faces, scene.mesh.class_id[scene.mesh.faces[:, 0]]
    )
    boxes, stats = backproject(scene, det, index, LiftConfig(method=method, dense_step_px=4))
    assert stats["n_rays"] == stats["n_hits"] + stats["n_miss"]
    assert (boxes["n_rays"] == boxes["n_hits"] + boxes["n_miss"]).all()
    cubes = [Box3D([0, 0, 0.5], [1, 1, 1]), Box3D([3, 0, 0.5], [1, 1, 1])]
    best = [
        max(iou_3d(b, c) for c in cubes)
        for b in boxes_from_table(boxes.assign(R=[np.eye(3).ravel().tolist()] * len(boxes)))
    ]
    if method == "faces_cc":
        assert min(best) > 0.97  # the class-filtered component is the cube itself
    elif method == "core":
        assert max(best) < 0.5  # 4 corner rays hit the floor around the cube (the paper's weakness)


def test_rays_that_miss_are_counted():
    scene = two_cube_scene()
    det = pd.DataFrame(
        {
            "det_id": [0],
            "frame_id": [0],
            "class": ["cube"],
            "score": [1.0],
            "x1": [0.0],
            "y1": [0.0],
            "x2": [319.0],
            "y2": [30.0],
        }
    )  # the sky
    index = MeshIndex(scene.mesh.vertices, scene.mesh.faces)
    boxes, stats = backproject(scene, det, index, LiftConfig(method="dense"))
    assert stats["n_miss"] > 0 and boxes.loc[0, "n_miss"] == stats["n_miss"]


def test_merge_union_find_and_threshold():
    rows = []
    for k, (c, cls) in enumerate(
        [
            ((0, 0, 0), "a"),
            ((0.05, 0, 0), "a"),
            ((0.1, 0, 0), "a"),
            ((5, 0, 0), "a"),
            ((0, 0, 0), "b"),
        ]
    ):
        rows.append(
            {
                "det_id": k,
                "frame_id": k,
                "class": cls,
                "score": 0.5 + 0.1 * k,
                "cx": c[0],
                "cy": c[1],
                "cz": c[2],
                "sx": 1.0,
                "sy": 1.0,
                "sz": 1.0,
                "faces": np.zeros(0, np.int64),
            }
        )
    merged = merge_views(pd.DataFrame(rows), 0.6, from_faces=False)
    a = merged[merged["class"] == "a"].sort_values("cx")
    assert len(a) == 2 and a.iloc[0]["n_members"] == 3  # chained through the middle box
    assert a.iloc[0]["sx"] == pytest.approx(1.1) and a.iloc[0]["score"] == pytest.approx(0.6)
    assert len(merged[merged["class"] == "b"]) == 1  # other classes never merge
    strict = merge_views(pd.DataFrame(rows), 0.95, from_faces=False)
    assert len(strict) == 5


def test_oracle_rates_are_seeded_and_configurable():
    scene = two_cube_scene()
    truth, _ = oracle_detections(scene)
    a = NoisyOracle(OracleConfig(seed=3, false_positives_per_frame=2.0))(scene, truth)
    b = NoisyOracle(OracleConfig(seed=3, false_positives_per_frame=2.0))(scene, truth)
    pd.testing.assert_frame_equal(a, b)
    assert (a["truth_object_id"] == -1).sum() > 0
    none = NoisyOracle(OracleConfig(miss_rate=1.0, false_positives_per_frame=0))(scene, truth)
    assert len(none) == 0


@pytest.mark.slow
def test_reef_default_perfect_oracle_finds_every_object_once(tmp_path):
    scene = read_scene(
        data_recipes.run("reef_survey", tmp_path / "reef", preset="default", progress=False)
    )
    truth = truth_boxes(scene)
    det = NoisyOracle("perfect")(scene, truth)
    result = run_backprojection(
        BackprojectConfig(LiftConfig(method="faces_cc"), 0.6), scene, det, truth
    )
    objects, counts = result.objects, result.evaluation.counts
    views = truth.groupby("object_id")["frame_id"].nunique()
    seen = scene.truth[scene.truth["object_id"].isin(views[views >= 3].index)]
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
