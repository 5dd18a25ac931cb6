"""A corpus of broken inputs, one per case, across the scene folder and every reader.

Each case damages one valid input the way users do by mistake and asserts that the reader
raises a DataFormatError whose message names the file and the field (or line) at fault,
not any other exception and not a silent result.

Cost: about 1 s on one test worker.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from tests.dataio.test_readers import KITTI_LINE, coco_dict, write_bop, write_colmap, write_scannet
from tests.dataio.test_readers import write_tum as write_tum_sequence
from tests.dataio.test_scene_folder import make_scene
from tests.helpers import random_camera, random_pose
from workbench.dataio import DataFormatError
from workbench.dataio.bop import read_bop_scene, read_models_info
from workbench.dataio.coco import read_coco, read_coco_results
from workbench.dataio.colmap import read_colmap_model
from workbench.dataio.kitti import read_calib, read_object_labels, read_tracking_labels
from workbench.dataio.scannet import read_scannet
from workbench.dataio.scene_folder import read_scene, write_scene
from workbench.dataio.tum import read_tum_rgbd

CASES: dict[str, Callable] = {}


def case(file: str, field: str):
    """Register a case: the builder returns the call that must fail; ``file`` and ``field``
    must both appear in the error message."""

    def register(build):
        CASES[build.__name__] = (build, file, field)
        return build

    return register


# --------------------------------------------------------------------- scene folder helpers


def scene_folder(tmp_path: Path) -> Path:
    scene, images = make_scene(np.random.default_rng(3))
    return write_scene(scene, tmp_path / "scene", images)


def edit_json(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def edit_meta(tmp_path, change):
    folder = scene_folder(tmp_path)
    edit_json(folder / "scene.json", change)
    return lambda: read_scene(folder)


def edit_index_inplace(tmp_path, change):
    folder = scene_folder(tmp_path)
    path = folder / "frames" / "index.parquet"
    table = pd.read_parquet(path)
    table = change(table)
    table.to_parquet(path, index=False)
    return lambda: read_scene(folder)


def edit_labels(tmp_path, change):
    folder = scene_folder(tmp_path)
    path = folder / "mesh_labels.npz"
    with np.load(path) as data:
        arrays = dict(data)
    change(arrays)
    np.savez(path, **arrays)
    return lambda: read_scene(folder)


def set_key(key, value):
    def change(data):
        data[key] = value

    return change


# --------------------------------------------------------------------- scene.json


@case("scene.json", "invalid JSON")
def scene_json_not_json(tmp_path):
    folder = scene_folder(tmp_path)
    (folder / "scene.json").write_text('{"name": "demo",')
    return lambda: read_scene(folder)


@case("scene.json", "not UTF-8")
def scene_json_not_utf8(tmp_path):
    folder = scene_folder(tmp_path)
    (folder / "scene.json").write_bytes(b'{"name": "d\xe9mo"}')
    return lambda: read_scene(folder)


@case("scene.json", "expected a JSON object")
def scene_json_a_list(tmp_path):
    folder = scene_folder(tmp_path)
    (folder / "scene.json").write_text("[1, 2]")
    return lambda: read_scene(folder)


@case("scene.json", "[name]: missing key")
def scene_json_without_name(tmp_path):
    return edit_meta(tmp_path, lambda d: d.pop("name"))


@case("scene.json", "[format_version]")
def format_version_string(tmp_path):
    return edit_meta(tmp_path, set_key("format_version", "2"))


@case("scene.json", "[format_version]: format_version 2 is not one")
def format_version_newer(tmp_path):
    return edit_meta(tmp_path, set_key("format_version", 2))


@case("scene.json", "[format_version]: expected an integer")
def format_version_fraction(tmp_path):
    return edit_meta(tmp_path, set_key("format_version", 1.5))


@case("scene.json", "[name]: expected a string")
def name_a_number(tmp_path):
    return edit_meta(tmp_path, set_key("name", 7))


@case("scene.json", "[name]: scene name is empty")
def name_empty(tmp_path):
    return edit_meta(tmp_path, set_key("name", "  "))


@case("scene.json", "[classes]: expected a list")
def classes_a_string(tmp_path):
    return edit_meta(tmp_path, set_key("classes", "chair"))


@case("scene.json", "[classes]: item 1 must be a str")
def classes_with_a_number(tmp_path):
    return edit_meta(tmp_path, set_key("classes", ["chair", 3]))


@case("scene.json", "[classes]: class names repeat")
def classes_repeated(tmp_path):
    return edit_meta(tmp_path, set_key("classes", ["chair", "chair", "bed"]))


@case("scene.json", "up_axis")
def up_axis_unknown(tmp_path):
    return edit_meta(tmp_path, set_key("up_axis", "up"))


@case("scene.json", "[depth_scale]: must be > 0")
def depth_scale_zero(tmp_path):
    return edit_meta(tmp_path, set_key("depth_scale", 0))


@case("scene.json", "[depth_scale]: must be > 0")
def depth_scale_negative(tmp_path):
    return edit_meta(tmp_path, set_key("depth_scale", -1000.0))


@case("scene.json", "[depth_scale]: expected a number")
def depth_scale_string(tmp_path):
    return edit_meta(tmp_path, set_key("depth_scale", "1000"))


@case("scene.json", "[depth_scale]: must be finite")
def depth_scale_overflow(tmp_path):
    folder = scene_folder(tmp_path)
    text = (
        (folder / "scene.json").read_text().replace('"depth_scale": 1000.0', '"depth_scale": 1e400')
    )
    (folder / "scene.json").write_text(text)
    return lambda: read_scene(folder)


@case("scene.json", "[n_frames]: says 5 frames")
def n_frames_disagrees(tmp_path):
    return edit_meta(tmp_path, set_key("n_frames", 5))


@case("scene.json", "nested too deeply")
def scene_json_nested_deeply(tmp_path):
    folder = scene_folder(tmp_path)
    (folder / "scene.json").write_text('{"name": ' + "[" * 100_000 + "]" * 100_000 + "}")
    return lambda: read_scene(folder)


# --------------------------------------------------------------------- mesh and labels


@case("mesh.ply", "malformed or truncated")
def mesh_truncated(tmp_path):
    folder = scene_folder(tmp_path)
    data = (folder / "mesh.ply").read_bytes()
    (folder / "mesh.ply").write_bytes(data[: len(data) // 2])
    return lambda: read_scene(folder)


@case("mesh.ply", "[face]: face")
def mesh_face_out_of_range(tmp_path):
    folder = scene_folder(tmp_path)
    ascii_ply = (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\n"
        "property double z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n"
    )
    (folder / "mesh.ply").write_text(ascii_ply)
    (folder / "mesh_labels.npz").unlink()
    return lambda: read_scene(folder)


@case("mesh.ply", "[vertex]: vertex 1 has non-finite")
def mesh_nan_vertex(tmp_path):
    folder = scene_folder(tmp_path)
    ascii_ply = (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\n"
        "property double z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n"
    )
    (folder / "mesh.ply").write_text(ascii_ply)
    (folder / "mesh_labels.npz").unlink()
    return lambda: read_scene(folder)


@case("mesh_labels.npz", "cannot read npz")
def labels_truncated(tmp_path):
    folder = scene_folder(tmp_path)
    data = (folder / "mesh_labels.npz").read_bytes()
    (folder / "mesh_labels.npz").write_bytes(data[: len(data) // 2])
    return lambda: read_scene(folder)


@case("mesh_labels.npz", "[instance_id]: missing array")
def labels_without_instances(tmp_path):
    return edit_labels(tmp_path, lambda a: a.pop("instance_id"))


@case("mesh_labels.npz", "[instance_id]: labels must be integers")
def labels_float_instances(tmp_path):
    return edit_labels(tmp_path, lambda a: a.update(instance_id=a["instance_id"] + 0.5))


@case("mesh_labels.npz", "[class_id]: (49,) labels for 50 vertices")
def labels_wrong_length(tmp_path):
    return edit_labels(tmp_path, lambda a: a.update(class_id=a["class_id"][:-1]))


@case("mesh_labels.npz", "[class_id]: class id 7 but scene.json lists 3 classes")
def labels_unknown_class(tmp_path):
    def change(a):
        a["class_id"] = a["class_id"].copy()
        a["class_id"][4] = 7

    return edit_labels(tmp_path, change)


@case("mesh_labels.npz", "[instance_id]: label -3 < -1")
def labels_below_none(tmp_path):
    def change(a):
        a["instance_id"] = a["instance_id"].copy()
        a["instance_id"][0] = -3

    return edit_labels(tmp_path, change)


@case("mesh_labels.npz", "[face_class_id]: (79,) labels for 80 faces")
def face_labels_wrong_length(tmp_path):
    return edit_labels(tmp_path, lambda a: a.update(face_class_id=np.zeros(79, np.int32)))


@case("mesh_labels.npz", "cannot read npz")
def labels_pickled_object(tmp_path):
    folder = scene_folder(tmp_path)
    np.savez(
        folder / "mesh_labels.npz",
        instance_id=np.array([{"a": 1}] * 50, dtype=object),
        class_id=np.zeros(50, np.int32),
    )
    return lambda: read_scene(folder)


# --------------------------------------------------------------------- frame index


@case("index.parquet", "cannot read parquet")
def index_not_parquet(tmp_path):
    folder = scene_folder(tmp_path)
    (folder / "frames" / "index.parquet").write_bytes(b"PAR1 garbage")
    return lambda: read_scene(folder)


@case("index.parquet", "[columns]: missing columns ['fx']")
def index_without_fx(tmp_path):
    return edit_index_inplace(tmp_path, lambda t: t.drop(columns=["fx"]))


@case("index.parquet", "[valid]: column must hold booleans")
def valid_as_string(tmp_path):
    return edit_index_inplace(tmp_path, lambda t: t.assign(valid=t["valid"].map(str)))


@case("index.parquet", "[frame_id]: column must hold integers")
def frame_id_fraction(tmp_path):
    return edit_index_inplace(tmp_path, lambda t: t.assign(frame_id=t["frame_id"] + 0.5))


@case("index.parquet", "[frame_id]: row 1: frame id 0 appears twice")
def frame_id_repeated(tmp_path):
    return edit_index_inplace(tmp_path, lambda t: t.assign(frame_id=0))


@case("index.parquet", "[width]: column must hold integers")
def width_fraction(tmp_path):
    return edit_index_inplace(tmp_path, lambda t: t.assign(width=t["width"] + 0.5))


@case("index.parquet", "Intrinsics.fx must be finite")
def fx_nan(tmp_path):
    return edit_index_inplace(tmp_path, lambda t: t.assign(fx=np.nan))


@case("index.parquet", "[fx]: column must hold numbers")
def fx_strings(tmp_path):
    return edit_index_inplace(tmp_path, lambda t: t.assign(fx=t["fx"].map(str)))


@case("index.parquet", "focal lengths must be positive")
def fx_negative(tmp_path):
    return edit_index_inplace(tmp_path, lambda t: t.assign(fx=-t["fx"]))


@case("index.parquet", "[T_world_from_cam]: row 0 (frame 0): T_world_from_cam has 15 values")
def pose_15_values(tmp_path):
    def change(t):
        t["T_world_from_cam"] = [list(v)[:15] for v in t["T_world_from_cam"]]
        return t

    return edit_index_inplace(tmp_path, change)


@case("index.parquet", "[T_world_from_cam]: row 0 (frame 0): valid frame whose pose has NaN")
def pose_nan_on_valid_frame(tmp_path):
    def change(t):
        t["T_world_from_cam"] = [[np.nan] * 16 for _ in range(len(t))]
        return t

    return edit_index_inplace(tmp_path, change)


@case("index.parquet", "[timestamp]: row 0 (frame 0): timestamp is not finite")
def timestamp_infinite(tmp_path):
    return edit_index_inplace(tmp_path, lambda t: t.assign(timestamp=np.inf))


@case("index.parquet", "[color_path]: row 0 (frame 0): expected a path string")
def color_path_number(tmp_path):
    return edit_index_inplace(tmp_path, lambda t: t.assign(color_path=[7] * len(t)))


def retarget(tmp_path, column, path_for):
    folder = scene_folder(tmp_path)
    index = folder / "frames" / "index.parquet"
    table = pd.read_parquet(index)
    table.loc[0, column] = path_for(folder)
    table.to_parquet(index, index=False)
    return lambda: read_scene(folder)


@case("index.parquet", "[color_path]: path '/etc/hostname' is absolute")
def color_path_absolute(tmp_path):
    return retarget(tmp_path, "color_path", lambda folder: "/etc/hostname")


@case("index.parquet", "[depth_path]: path '../../outside.png' leaves its folder")
def depth_path_escapes(tmp_path):
    return retarget(tmp_path, "depth_path", lambda folder: "../../outside.png")


@case("index.parquet", "[color_path]: path 'frames/color/link.png' resolves to")
def color_path_symlink_out(tmp_path):
    outside = tmp_path / "secret.png"
    cv2.imwrite(str(outside), np.zeros((24, 32, 3), np.uint8))

    def link(folder):
        os.symlink(outside, folder / "frames" / "color" / "link.png")
        return "frames/color/link.png"

    return retarget(tmp_path, "color_path", link)


@case(
    "index.parquet", "[instance_path]: row 0 (frame 0): image 'frames/instance/gone.png' not found"
)
def instance_image_missing(tmp_path):
    return retarget(tmp_path, "instance_path", lambda folder: "frames/instance/gone.png")


@case("000000.png", "depth image is 16x12, but frame 0's intrinsics say 32x24")
def depth_wrong_size(tmp_path):
    folder = scene_folder(tmp_path)
    cv2.imwrite(str(folder / "frames" / "depth" / "000000.png"), np.ones((12, 16), np.uint16))
    return lambda: read_scene(folder)


@case("000010.png", "instance image is 64x48")
def instance_wrong_size(tmp_path):
    folder = scene_folder(tmp_path)
    cv2.imwrite(str(folder / "frames" / "instance" / "000010.png"), np.ones((48, 64), np.uint16))
    return lambda: read_scene(folder)


@case("000000.png", "depth image must be a 16-bit single-channel PNG")
def depth_eight_bit(tmp_path):
    folder = scene_folder(tmp_path)
    cv2.imwrite(str(folder / "frames" / "depth" / "000000.png"), np.ones((24, 32), np.uint8))
    return lambda: read_scene(folder)


@case("000000.png", "not a readable image")
def color_not_an_image(tmp_path):
    folder = scene_folder(tmp_path)
    (folder / "frames" / "color" / "000000.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    return lambda: read_scene(folder)


@case("objects.parquet", "cannot read parquet")
def truth_not_parquet(tmp_path):
    folder = scene_folder(tmp_path)
    (folder / "truth" / "objects.parquet").write_text("not parquet")
    return lambda: read_scene(folder)


@case("mesh.ply", "resolves to")
def mesh_symlinked_out_of_the_scene(tmp_path):
    folder = scene_folder(tmp_path)
    outside = tmp_path / "elsewhere.ply"
    (folder / "mesh.ply").rename(outside)
    os.symlink(outside, folder / "mesh.ply")
    return lambda: read_scene(folder)


@case("index.parquet", "resolves to")
def frames_folder_symlinked_out_of_the_scene(tmp_path):
    folder = scene_folder(tmp_path)
    (folder / "frames").rename(tmp_path / "frames_elsewhere")
    os.symlink(tmp_path / "frames_elsewhere", folder / "frames")
    return lambda: read_scene(folder)


# --------------------------------------------------------------------- COCO


def coco_file(tmp_path, change):
    data = coco_dict()
    change(data)
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(data))
    return path


@case("gt.json", "[annotations[0].image_id]: expected an integer, got None")
def coco_image_id_null(tmp_path):
    path = coco_file(tmp_path, lambda d: d["annotations"][0].update(image_id=None))
    return lambda: read_coco(path)


@case("gt.json", "[images[0].id]: expected an integer")
def coco_id_overflow(tmp_path):
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(coco_dict()).replace('"id": 1,', '"id": 1e400,', 1))
    return lambda: read_coco(path)


@case("gt.json", "[annotations[0].category_id]: expected an integer, got 'a'")
def coco_category_string(tmp_path):
    path = coco_file(tmp_path, lambda d: d["annotations"][0].update(category_id="a"))
    return lambda: read_coco(path)


@case("gt.json", "[annotations[1].bbox]: bbox is not numeric")
def coco_bbox_string(tmp_path):
    path = coco_file(tmp_path, lambda d: d["annotations"][1].update(bbox=[0, 0, "w", 3]))
    return lambda: read_coco(path)


@case("gt.json", "[annotations]: expected a list")
def coco_annotations_object(tmp_path):
    path = coco_file(tmp_path, lambda d: d.update(annotations={"a": 1}))
    return lambda: read_coco(path)


@case("gt.json", "[images[1]]: expected a JSON object")
def coco_image_not_object(tmp_path):
    path = coco_file(tmp_path, lambda d: d["images"].__setitem__(1, 5))
    return lambda: read_coco(path)


@case("gt.json", "[images[0].width]: expected an integer, got 'abc'")
def coco_width_string(tmp_path):
    path = coco_file(tmp_path, lambda d: d["images"][0].update(width="abc"))
    return lambda: read_coco(path)


@case("gt.json", "[annotations[0].iscrowd]: expected an integer")
def coco_iscrowd_string(tmp_path):
    path = coco_file(tmp_path, lambda d: d["annotations"][0].update(iscrowd="yes"))
    return lambda: read_coco(path)


@case("gt.json", "[annotations[0].area]: must be finite")
def coco_area_nan(tmp_path):
    path = coco_file(tmp_path, lambda d: d["annotations"][0].update(area=float("nan")))
    return lambda: read_coco(path)


@case("gt.json", "[categories[0].name]: expected a string")
def coco_category_name_null(tmp_path):
    path = coco_file(tmp_path, lambda d: d["categories"][0].update(name=None))
    return lambda: read_coco(path)


@case("gt.json", "not UTF-8")
def coco_not_utf8(tmp_path):
    path = tmp_path / "gt.json"
    path.write_bytes(json.dumps(coco_dict()).encode().replace(b"a.png", b"\xff.png"))
    return lambda: read_coco(path)


@case("gt.json", "nested too deeply")
def coco_nested_deeply(tmp_path):
    path = tmp_path / "gt.json"
    path.write_text('{"images": ' + "[" * 100_000 + "]" * 100_000 + "}")
    return lambda: read_coco(path)


def results_file(tmp_path, entries):
    path = tmp_path / "results.json"
    path.write_text(json.dumps(entries))
    return path


RESULT = {"image_id": 1, "category_id": 1, "bbox": [1, 2, 3, 4], "score": 0.5}


@case("results.json", "a COCO result file is a JSON list")
def results_not_a_list(tmp_path):
    path = results_file(tmp_path, {"a": RESULT})
    return lambda: read_coco_results(path)


@case("results.json", "[[0].score]: score is not a number: 'high'")
def results_score_string(tmp_path):
    path = results_file(tmp_path, [{**RESULT, "score": "high"}])
    return lambda: read_coco_results(path)


@case("results.json", "[[1].image_id]: expected an integer, got 1.5")
def results_image_id_fraction(tmp_path):
    path = results_file(tmp_path, [RESULT, {**RESULT, "image_id": 1.5}])
    return lambda: read_coco_results(path)


@case("results.json", "[[0].category_id]: expected an integer, got None")
def results_category_null(tmp_path):
    path = results_file(tmp_path, [{**RESULT, "category_id": None}])
    return lambda: read_coco_results(path)


@case("results.json", "[[0].score]: score is not a number: True")
def results_score_bool(tmp_path):
    path = results_file(tmp_path, [{**RESULT, "score": True}])
    return lambda: read_coco_results(path)


# --------------------------------------------------------------------- TUM


def tum_sequence(tmp_path):
    root = tmp_path / "rgbd_dataset_freiburg1_x"
    write_tum_sequence(root, np.random.default_rng(0), n=5)
    return root


@case("rgb.txt", "is absolute")
def tum_absolute_image(tmp_path):
    root = tum_sequence(tmp_path)
    lines = (root / "rgb.txt").read_text().splitlines()
    stamp = lines[1].split()[0]
    lines[1] = f"{stamp} /etc/hostname"
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    return lambda: read_tum_rgbd(root)


@case("depth.txt:3", "leaves its folder")
def tum_image_escapes(tmp_path):
    root = tum_sequence(tmp_path)
    lines = (root / "depth.txt").read_text().splitlines()
    lines[2] = f"{lines[2].split()[0]} ../../depth.png"
    (root / "depth.txt").write_text("\n".join(lines) + "\n")
    return lambda: read_tum_rgbd(root)


@case("groundtruth.txt:3", "pose has non-finite values")
def tum_nan_pose(tmp_path):
    root = tum_sequence(tmp_path)
    lines = (root / "groundtruth.txt").read_text().splitlines()
    fields = lines[2].split()
    fields[1] = "nan"
    lines[2] = " ".join(fields)
    (root / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    return lambda: read_tum_rgbd(root)


@case(".png", "depth image must be a 16-bit single-channel PNG (5000 per metre), got mode L")
def tum_depth_8_bit(tmp_path):
    import cv2

    root = tum_sequence(tmp_path)
    first = (root / "depth.txt").read_text().splitlines()
    rel = next(line.split()[1] for line in first if line and not line.startswith("#"))
    (root / rel).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(root / rel), np.full((480, 640), 200, np.uint8))  # an 8-bit depth
    return lambda: read_tum_rgbd(root)


@case("rgb.txt", "not UTF-8")
def tum_not_utf8(tmp_path):
    root = tum_sequence(tmp_path)
    (root / "rgb.txt").write_bytes((root / "rgb.txt").read_bytes() + b"1.0 rgb/\xff.png\n")
    return lambda: read_tum_rgbd(root)


@case("rgb.txt:2", "timestamp")
def tum_timestamp_text(tmp_path):
    root = tum_sequence(tmp_path)
    lines = (root / "rgb.txt").read_text().splitlines()
    lines[1] = "soon rgb/x.png"
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    return lambda: read_tum_rgbd(root)


# --------------------------------------------------------------------- COLMAP


def colmap_model(tmp_path, image_line=None):
    camera = random_camera(np.random.default_rng(1))
    write_colmap(tmp_path / "sparse", camera, image_line)
    return tmp_path / "sparse"


@case("images.txt:2", "quaternion norm")
def colmap_nan_pose(tmp_path):
    model = colmap_model(tmp_path, "7 nan nan nan nan 0 0 0 1 img.png")
    return lambda: read_colmap_model(model)


@case("images.txt:2", "translation is not finite")
def colmap_nan_translation(tmp_path):
    model = colmap_model(tmp_path, "7 1 0 0 0 nan 0 0 1 img.png")
    return lambda: read_colmap_model(model)


@case("images.txt:2", "image id: expected an integer")
def colmap_image_id_text(tmp_path):
    model = colmap_model(tmp_path, "seven 1 0 0 0 0 0 0 1 img.png")
    return lambda: read_colmap_model(model)


@case("cameras.txt:1", "width")
def colmap_width_text(tmp_path):
    model = colmap_model(tmp_path)
    (model / "cameras.txt").write_text("1 PINHOLE wide 480 500 500 320 240\n")
    return lambda: read_colmap_model(model)


@case("cameras.txt:1", "focal lengths must be positive")
def colmap_negative_focal(tmp_path):
    model = colmap_model(tmp_path)
    (model / "cameras.txt").write_text("1 PINHOLE 640 480 -500 500 320 240\n")
    return lambda: read_colmap_model(model)


@case("images.txt:4", "image id 7 appears twice")
def colmap_duplicate_image(tmp_path):
    model = colmap_model(tmp_path)
    text = (model / "images.txt").read_text()
    lines = text.splitlines()
    (model / "images.txt").write_text("\n".join([*lines, lines[1], ""]) + "\n")
    return lambda: read_colmap_model(model)


@case("points3D.txt:2", "point id: expected an integer")
def colmap_point_id_text(tmp_path):
    model = colmap_model(tmp_path)
    (model / "points3D.txt").write_text("# points\nthree 0.5 1.5 2.5 255 128 0 0.7 7 0\n")
    return lambda: read_colmap_model(model)


@case("points3D.txt:2", "point colour R G B must be integers in 0-255")
def colmap_colour_out_of_range(tmp_path):
    model = colmap_model(tmp_path)
    (model / "points3D.txt").write_text("# points\n3 0.5 1.5 2.5 300 128 0 0.7 7 0\n")
    return lambda: read_colmap_model(model)


@case("images.txt:2", "leaves its folder")
def colmap_image_name_escapes(tmp_path):
    model = colmap_model(tmp_path, "7 1 0 0 0 0 0 0 1 ../../../etc/hostname")
    (tmp_path / "images").mkdir()
    return lambda: read_colmap_model(model).to_scene("x", image_root=tmp_path / "images")


# --------------------------------------------------------------------- KITTI


@case("calib.txt", "[P2]: missing projection matrix")
def kitti_calib_without_p2(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text("P0: " + " ".join(["1"] * 12) + "\n")
    return lambda: read_calib(path)


@case("label.txt:1", "not finite")
def kitti_label_nan(tmp_path):
    path = tmp_path / "label.txt"
    path.write_text(KITTI_LINE.replace("1.67", "nan") + "\n")
    return lambda: read_object_labels(path)


@case("label.txt:1", "occluded")
def kitti_occluded_fraction(tmp_path):
    path = tmp_path / "label.txt"
    fields = KITTI_LINE.split()
    fields[2] = "0.5"
    path.write_text(" ".join(fields) + "\n")
    return lambda: read_object_labels(path)


@case("label.txt:1", "Car: dimension h must be positive, got -1.67")
def kitti_negative_height(tmp_path):
    path = tmp_path / "label.txt"
    path.write_text(KITTI_LINE.replace(" 1.67 ", " -1.67 ") + "\n")
    return lambda: read_object_labels(path)


@case("track.txt:1", "frame / track id")
def kitti_track_id_text(tmp_path):
    path = tmp_path / "track.txt"
    path.write_text("0 one " + KITTI_LINE + "\n")
    return lambda: read_tracking_labels(path)


@case("label.txt", "not UTF-8")
def kitti_not_utf8(tmp_path):
    path = tmp_path / "label.txt"
    path.write_bytes(KITTI_LINE.replace("Car", "C\xe4r").encode("latin-1") + b"\n")
    return lambda: read_object_labels(path)


# --------------------------------------------------------------------- models


@case("model.safetensors [head.weight]", "1 of 6 values are not finite")
def model_weights_nan(tmp_path):
    import torch

    from workbench.dataio.models import read_model, write_model

    weights = {"head.weight": torch.tensor([[1.0, 2.0, float("nan")], [0.0, 1.0, 2.0]]), "head.bias": torch.zeros(2)}  # fmt: skip
    write_model(tmp_path / "m", weights, {"task": "detector", "config": {}, "classes": ["a", "b"]})
    return lambda: read_model(tmp_path / "m")


# --------------------------------------------------------------------- BOP


@case("scene_gt.json", "[0[0].obj_id]: expected an integer")
def bop_obj_id_string(tmp_path):
    gt = write_bop(tmp_path / "s", np.eye(3))
    gt["0"][0]["obj_id"] = "five"
    (tmp_path / "s" / "scene_gt.json").write_text(json.dumps(gt))
    return lambda: read_bop_scene(tmp_path / "s")


@case("scene_camera.json", "[0.cam_K]: expected a list of 9 numbers")
def bop_cam_k_short(tmp_path):
    write_bop(tmp_path / "s", np.eye(3))
    (tmp_path / "s" / "scene_camera.json").write_text(json.dumps({"0": {"cam_K": [1, 2, 3]}}))
    return lambda: read_bop_scene(tmp_path / "s")


@case("scene_camera.json", "[abc]: image ids must be integers")
def bop_image_key_text(tmp_path):
    write_bop(tmp_path / "s", np.eye(3))
    K = [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1]
    (tmp_path / "s" / "scene_camera.json").write_text(json.dumps({"abc": {"cam_K": K}}))
    return lambda: read_bop_scene(tmp_path / "s")


@case("scene_gt.json", "[0]: expected a list")
def bop_instances_not_list(tmp_path):
    write_bop(tmp_path / "s", np.eye(3))
    (tmp_path / "s" / "scene_gt.json").write_text(json.dumps({"0": {"obj_id": 1}}))
    return lambda: read_bop_scene(tmp_path / "s")


@case("scene_camera.json", "[0.depth_scale]: must be > 0")
def bop_depth_scale_zero(tmp_path):
    write_bop(tmp_path / "s", np.eye(3))
    K = [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1]
    (tmp_path / "s" / "scene_camera.json").write_text(
        json.dumps({"0": {"cam_K": K, "depth_scale": 0}})
    )
    return lambda: read_bop_scene(tmp_path / "s")


@case("models_info.json", "expected a JSON object")
def bop_models_info_list(tmp_path):
    path = tmp_path / "models_info.json"
    path.write_text("[1, 2]")
    return lambda: read_models_info(path)


# --------------------------------------------------------------------- ScanNet


@case("segs.json", "[segIndices]")
def scannet_segments_text(tmp_path):
    scan = write_scannet(
        tmp_path, np.random.default_rng(0), [random_pose(np.random.default_rng(1))]
    )
    path = next(scan.glob("*segs.json"))
    edit_json(path, lambda d: d.update(segIndices=["a"] * 12))
    return lambda: read_scannet(scan)


@case("aggregation.json", "[segGroups[0].segments]")
def scannet_group_segments_text(tmp_path):
    scan = write_scannet(
        tmp_path, np.random.default_rng(0), [random_pose(np.random.default_rng(1))]
    )
    path = next(scan.glob("*aggregation.json"))
    edit_json(path, lambda d: d["segGroups"][0].update(segments="0, 2"))
    return lambda: read_scannet(scan)


@case("aggregation.json", "[segGroups[1].objectId]: expected an integer")
def scannet_object_id_null(tmp_path):
    scan = write_scannet(
        tmp_path, np.random.default_rng(0), [random_pose(np.random.default_rng(1))]
    )
    path = next(scan.glob("*aggregation.json"))
    edit_json(path, lambda d: d["segGroups"][1].update(objectId=None))
    return lambda: read_scannet(scan)


@case("intrinsic_color.txt", "not a number")
def scannet_intrinsics_text(tmp_path):
    scan = write_scannet(
        tmp_path, np.random.default_rng(0), [random_pose(np.random.default_rng(1))]
    )
    (scan / "intrinsic" / "intrinsic_color.txt").write_text(" ".join(["x"] * 16))
    return lambda: read_scannet(scan)


# --------------------------------------------------------------------- units off by 1000


@case("000000.npz", "[points]: the points' median range is 50000 m")
def lidar_scan_in_millimetres(tmp_path):
    from workbench.dataio.lidar import read_scan, read_scan_index, write_scan, write_scan_index

    rel = write_scan(tmp_path, 0, np.array([[50_000.0, 0, 0], [0, 50_000.0, 0], [0, 0, 50_000.0]]))
    write_scan_index(tmp_path, [(0, 0.0, rel, np.eye(4))])
    return lambda: read_scan(tmp_path, read_scan_index(tmp_path).iloc[0])


@case("scene.json", "[depth_scale]: frame 0's median depth")
def depth_in_millimetres_read_as_metres(tmp_path):
    from workbench.dataio.frame_images import first_depth_checked

    folder = scene_folder(tmp_path)
    edit_json(folder / "scene.json", set_key("depth_scale", 1e-3))
    return lambda: first_depth_checked(read_scene(folder))


@case("priors.json", "[classes.person.mean]")
def size_priors_in_millimetres(tmp_path):
    from workbench.pipelines.worksite import check_priors_units
    from workbench.structs import ClassSize, SizePriors

    priors = SizePriors({"person": ClassSize(np.array([600.0, 500.0, 1800.0]), np.ones(3), 4)})
    return lambda: check_priors_units(priors, tmp_path / "priors.json")


# --------------------------------------------------------------------- the test


def test_corpus_is_large():
    assert len(CASES) >= 60


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_is_a_named_error(tmp_path, name):
    build, file, field = CASES[name]
    call = build(tmp_path)
    with pytest.raises(DataFormatError) as info:
        call()
    message = str(info.value)
    assert file in message, message
    assert field in message, message
