"""Back-projection methods on two cubes with known answers, and the count of rays that miss.

Cost: under 1 s on one test worker."""

import numpy as np
import pandas as pd
import pytest

from data_recipes.common import box as box_mesh
from data_recipes.common import look_at, placed
from workbench.box_table import boxes_from_table
from workbench.boxes import Box3D, iou_3d
from workbench.detect.oracle import NoisyOracle, truth_boxes_2d
from workbench.lift.backproject import backproject, hit_slack
from workbench.lift.config import METHOD_NAMES, LiftConfig
from workbench.lift.mesh_index import MeshIndex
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


@pytest.mark.parametrize("method", METHOD_NAMES)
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
    ok = boxes[boxes["status"] == "ok"]
    assert (ok[["sx", "sy", "sz"]].to_numpy() >= 0).all()
    cubes = [Box3D([0, 0, 0.5], [1, 1, 1]), Box3D([3, 0, 0.5], [1, 1, 1])]
    best = [
        max(iou_3d(b, c) for c in cubes)
        for b in boxes_from_table(ok.assign(R=[np.eye(3).ravel().tolist()] * len(ok)))
    ]
    if method in ("dense_faces_cc", "faces_cc_whole"):
        assert len(best) == 4 and min(best) > 0.97  # the class component is the cube itself
    elif method == "core":
        assert max(best) < 0.5  # 4 corner rays hit the floor around the cube (the paper's weakness)
    if method in ("faces", "faces_cc"):
        assert (ok["sz"] < 0.05).all()  # the mapped box lies flat on the floor: the cube's foot
    if method == "faces":
        # The paper's first refinement only shrinks the mapped box (face centres inside it).
        core, _ = backproject(scene, det, index, LiftConfig(method="core"))
        core = core.set_index("det_id").loc[ok["det_id"]]
        for axis in "xyz":
            lo, hi = (
                core[f"c{axis}"] - core[f"s{axis}"] / 2,
                core[f"c{axis}"] + core[f"s{axis}"] / 2,
            )
            assert (
                ok[f"c{axis}"].to_numpy() - ok[f"s{axis}"].to_numpy() / 2
                >= lo.to_numpy() - hit_slack(index)
            ).all()
            assert (
                ok[f"c{axis}"].to_numpy() + ok[f"s{axis}"].to_numpy() / 2
                <= hi.to_numpy() + hit_slack(index)
            ).all()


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
