"""Scene folders and PLY meshes: exact round trips, atomic writes, and errors that name the key
or the file.

Cost: under 1 s on one test worker."""

import json

import numpy as np
import pandas as pd
import pytest

from tests.helpers import random_camera
from workbench.box_table import boxes_from_table, boxes_to_table
from workbench.dataio import DataFormatError
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color, read_depth, read_instance
from workbench.dataio.ply import read_ply_mesh, write_ply_mesh
from workbench.dataio.scene_folder import read_scene, write_scene
from workbench.structs import Box3D, Camera, Frame, Mesh, Scene


def make_scene(rng, n_frames=3) -> tuple[Scene, dict]:
    vertices = rng.normal(size=(50, 3))
    faces = rng.integers(0, 50, size=(80, 3))
    mesh = Mesh(
        vertices,
        faces,
        rng.integers(0, 256, (50, 3)),
        rng.integers(-1, 4, 50),
        rng.integers(-1, 3, 50),
    )
    frames, images = [], {}
    for i in range(n_frames):
        cam = random_camera(rng)
        K = cam.intrinsics
        small = Camera(
            type(K)(K.fx / 10, K.fy / 10, 15.5, 11.5, 32, 24), cam.distortion, cam.T_world_from_cam
        )
        frames.append(Frame(i * 10, small, timestamp=0.1 * i, valid=i != 1))
        images[i * 10] = {
            "color": rng.integers(0, 256, (24, 32, 3)).astype(np.uint8),
            "depth": np.round(rng.uniform(0.5, 5.0, (24, 32)) * 1000) / 1000,
            "instance": rng.integers(-1, 5, (24, 32)),
        }
    boxes = [
        Box3D.from_upright(rng.normal(size=3), rng.uniform(0.5, 2, 3), rng.uniform(-3, 3))
        for _ in range(3)
    ]
    truth = boxes_to_table(boxes, "demo", [0, 1, 2], ["chair", "table", "chair"])
    scene = Scene(
        "demo", mesh, tuple(frames), ("chair", "table", "bed"), "+z", "test", 1000.0, truth
    )
    return scene, images


def test_scene_folder_round_trip_is_exact(tmp_path, rng):
    scene, images = make_scene(rng)
    out = write_scene(scene, tmp_path / "scene", images)
    back = read_scene(out)
    assert back.name == scene.name and back.classes == scene.classes and back.up_axis == "+z"
    assert back.mesh == scene.mesh  # exact, float64 vertices and int32 labels
    assert len(back.frames) == 3
    for ours, theirs in zip(back.frames, scene.frames, strict=True):
        assert ours.camera == theirs.camera
        assert ours.frame_id == theirs.frame_id and ours.timestamp == theirs.timestamp
        assert ours.valid == theirs.valid
        arrays = images[ours.frame_id]
        np.testing.assert_array_equal(
            read_color(frame_image_path(back, ours, "color")), arrays["color"]
        )
        np.testing.assert_allclose(
            read_depth(frame_image_path(back, ours, "depth"), 1000.0), arrays["depth"], atol=1e-6
        )
        np.testing.assert_array_equal(
            read_instance(frame_image_path(back, ours, "instance")), arrays["instance"]
        )
    pd.testing.assert_frame_equal(back.truth, scene.truth)
    restored = boxes_from_table(back.truth)
    assert all(a == b for a, b in zip(restored, boxes_from_table(scene.truth), strict=True))
    # Writing the read scene again copies its images and gives the same bytes.
    again = write_scene(back, tmp_path / "again")
    for rel in ("scene.json", "mesh.ply", "frames/color/000000.png", "frames/instance/000020.png"):
        assert (again / rel).read_bytes() == (out / rel).read_bytes()


def test_write_scene_is_atomic(tmp_path, rng):
    scene, images = make_scene(rng)
    images[10]["color"] = np.zeros((4, 4), np.uint8)  # wrong shape: fails part-way
    with pytest.raises(ValueError, match="colour image must be"):
        write_scene(scene, tmp_path / "scene", images)
    assert not (tmp_path / "scene").exists()
    assert list(tmp_path.iterdir()) == []


def test_scene_json_missing_key(tmp_path, rng):
    scene, images = make_scene(rng)
    out = write_scene(scene, tmp_path / "scene", images)
    meta = json.loads((out / "scene.json").read_text())
    del meta["up_axis"]
    (out / "scene.json").write_text(json.dumps(meta))
    with pytest.raises(DataFormatError, match=r"scene.json \[up_axis\]: missing key"):
        read_scene(out)


def test_index_with_non_rotation_pose_is_an_error(tmp_path, rng):
    scene, images = make_scene(rng)
    out = write_scene(scene, tmp_path / "scene", images)
    table = pd.read_parquet(out / "frames" / "index.parquet")
    T = np.asarray(table.loc[0, "T_world_from_cam"]).reshape(4, 4).copy()
    T[:3, :3] *= 2
    table.at[0, "T_world_from_cam"] = T.reshape(16).tolist()
    table.to_parquet(out / "frames" / "index.parquet")
    with pytest.raises(
        DataFormatError,
        match=r"index.parquet \[T_world_from_cam\]: row 0 \(frame 0\): valid frame whose pose",
    ):
        read_scene(out)


def test_ply_round_trip_and_truncation(tmp_path, rng):
    mesh = Mesh(
        rng.normal(size=(20, 3)), rng.integers(0, 20, (30, 3)), rng.integers(0, 256, (20, 3))
    )
    path = write_ply_mesh(tmp_path / "m.ply", mesh)
    back, props = read_ply_mesh(path)
    assert back == Mesh(mesh.vertices, mesh.faces, mesh.vertex_colors)
    assert set(props) >= {"x", "y", "z", "red", "green", "blue"}
    data = path.read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[: len(data) - 20])
    with pytest.raises(DataFormatError, match=r"cut.ply: malformed or truncated PLY"):
        read_ply_mesh(tmp_path / "cut.ply")
    (tmp_path / "header.ply").write_bytes(data[:40])
    with pytest.raises(DataFormatError, match=r"header.ply: malformed or truncated PLY"):
        read_ply_mesh(tmp_path / "header.ply")


def test_ply_ascii_polygons_are_triangulated(tmp_path):
    text = """ply
format ascii 1.0
element vertex 4
property float x
property float y
property float z
element face 1
property list uchar int vertex_indices
end_header
0 0 0
1 0 0
1 1 0
0 1 0
4 0 1 2 3
"""
    (tmp_path / "quad.ply").write_text(text)
    mesh, _ = read_ply_mesh(tmp_path / "quad.ply")
    assert mesh.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    (tmp_path / "bad.ply").write_text(text.replace("4 0 1 2 3", "3 0 1 7"))
    with pytest.raises(DataFormatError, match=r"bad.ply \[face\]: face 0 references vertex"):
        read_ply_mesh(tmp_path / "bad.ply")
