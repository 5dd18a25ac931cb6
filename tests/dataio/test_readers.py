"""Readers on small files written in the formats' own layouts, including bad input.

Cost: under 1 s on one test worker."""

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from tests.helpers import random_camera, random_pose
from workbench.camera import invert_pose, matrix_to_quat, project, transform_points
from workbench.dataio import DataFormatError
from workbench.dataio.bop import read_bop_scene
from workbench.dataio.coco import (
    CocoDataset,
    read_coco,
    read_coco_results,
    results_to_detections,
    write_coco,
    write_coco_results,
)
from workbench.dataio.colmap import read_colmap_model
from workbench.dataio.kitti import (
    box_from_kitti,
    read_calib,
    read_object_labels,
    read_tracking_labels,
)
from workbench.dataio.ply import write_ply_mesh
from workbench.dataio.scannet import read_scannet
from workbench.dataio.tum import associate, read_trajectory, read_tum_rgbd
from workbench.structs import Distortion, Mesh

# ----------------------------------------------------------------------------- ScanNet


def write_scannet(tmp_path, rng, poses):
    scan = tmp_path / "scene0000_00"
    scan.mkdir()
    vertices = rng.normal(size=(12, 3))
    write_ply_mesh(
        scan / "scene0000_00_vh_clean_2.ply",
        Mesh(vertices, [[0, 1, 2], [3, 4, 5]], np.full((12, 3), 128)),
    )
    seg_indices = [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]
    (scan / "scene0000_00_vh_clean_2.0.010000.segs.json").write_text(
        json.dumps({"sceneId": "scene0000_00", "segIndices": seg_indices})
    )
    groups = [
        {"id": 0, "objectId": 0, "segments": [0, 2], "label": "chair"},
        {"id": 1, "objectId": 1, "segments": [1], "label": "table"},
    ]
    (scan / "scene0000_00.aggregation.json").write_text(
        json.dumps({"sceneId": "scene0000_00", "segGroups": groups})
    )
    (scan / "intrinsic").mkdir()
    np.savetxt(
        scan / "intrinsic" / "intrinsic_color.txt",
        np.array([[1170.2, 0, 647.8, 0], [0, 1170.2, 483.8, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
    )
    (scan / "pose").mkdir()
    (scan / "color").mkdir()
    for i, T in enumerate(poses):
        (scan / "pose" / f"{i}.txt").write_text(
            "\n".join(" ".join(repr(float(v)) for v in row) for row in T)
        )
        cv2.imwrite(str(scan / "color" / f"{i}.jpg"), np.zeros((968, 1296, 3), np.uint8))
    return scan


def test_scannet_labels_poses_and_invalid_frames(tmp_path, rng):
    good = random_pose(rng)
    invalid = np.full((4, 4), -np.inf)
    scan = write_scannet(tmp_path, rng, [good, invalid, good])
    scene = read_scannet(scan)
    assert scene.name == "scene0000_00" and scene.classes == ("chair", "table")
    assert scene.mesh.instance_id.tolist() == [0, 0, 0, 1, 1, 1, 0, 0, 0, -1, -1, -1]
    assert scene.mesh.class_id.tolist() == [0, 0, 0, 1, 1, 1, 0, 0, 0, -1, -1, -1]
    assert [f.valid for f in scene.frames] == [True, False, True]
    assert scene.frames[0].camera.intrinsics.width == 1296
    np.testing.assert_allclose(scene.frames[0].camera.T_world_from_cam, good, atol=1e-12)
    assert scene.frames[0].color_path == "color/0.jpg"


def test_scannet_pose_not_a_rotation(tmp_path, rng):
    bad = random_pose(rng)
    bad[:3, :3] *= 1.5
    scan = write_scannet(tmp_path, rng, [bad])
    with pytest.raises(DataFormatError, match=r"pose/0.txt: not a rotation"):
        read_scannet(scan)


def test_scannet_missing_keys_and_counts(tmp_path, rng):
    scan = write_scannet(tmp_path, rng, [random_pose(rng)])
    (scan / "scene0000_00.aggregation.json").write_text(json.dumps({"sceneId": "x"}))
    with pytest.raises(DataFormatError, match=r"aggregation.json \[segGroups\]: missing key"):
        read_scannet(scan)
    scan2 = (
        write_scannet(tmp_path / "b", rng, [random_pose(rng)])
        if (tmp_path / "b").mkdir() is None
        else None
    )
    (scan2 / "scene0000_00_vh_clean_2.0.010000.segs.json").write_text(
        json.dumps({"segIndices": [0, 1]})
    )
    with pytest.raises(
        DataFormatError, match=r"segs.json \[segIndices\]: 2 segment indices for 12 mesh vertices"
    ):
        read_scannet(scan2)
    (scan2 / "pose" / "0.txt").write_text("1 0 0\n0 1 0")
    (scan2 / "scene0000_00_vh_clean_2.0.010000.segs.json").write_text(
        json.dumps({"segIndices": [0] * 12})
    )
    with pytest.raises(DataFormatError, match=r"pose/0.txt: 6 numbers, expected 16"):
        read_scannet(scan2)


# ----------------------------------------------------------------------------- TUM


def write_tum(root, rng, n=20):
    root.mkdir(parents=True)
    t0 = 1305031229.0
    rgb = t0 + np.arange(n) * (1 / 30)
    depth = rgb + rng.uniform(-0.004, 0.004, n)
    gt_t = t0 - 0.5 + np.arange(int((n / 30 + 1) * 100)) * 0.01
    (root / "rgb.txt").write_text(
        "# color images\n" + "".join(f"{t:.6f} rgb/{t:.6f}.png\n" for t in rgb)
    )
    (root / "depth.txt").write_text(
        "# depth\n" + "".join(f"{t:.6f} depth/{t:.6f}.png\n" for t in depth)
    )
    lines = []
    for t in gt_t:
        angle = 0.3 * (t - t0)
        lines.append(
            f"{t:.4f} {t - t0:.6f} 0 1 0 0 {np.sin(angle / 2):.9f} {np.cos(angle / 2):.9f}\n"
        )
    (root / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n" + "".join(lines))
    return rgb, depth


def test_tum_association_and_interpolation(tmp_path, rng):
    rgb, depth = write_tum(tmp_path / "rgbd_dataset_freiburg1_test", rng)
    scene = read_tum_rgbd(tmp_path / "rgbd_dataset_freiburg1_test")
    assert len(scene.frames) == 20 and all(f.valid for f in scene.frames)
    assert scene.frames[0].camera.distortion == Distortion(0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
    for f, stamp in zip(scene.frames, rgb, strict=True):
        assert f.depth_path == f"depth/{depth[np.argmin(np.abs(depth - stamp))]:.6f}.png"
        t = f.timestamp - 1305031229.0
        np.testing.assert_allclose(f.camera.T_world_from_cam[:3, 3], [t, 0, 1], atol=1e-5)
        yaw = np.arctan2(f.camera.T_world_from_cam[1, 0], f.camera.T_world_from_cam[0, 0])
        assert abs(yaw - 0.3 * t) < 1e-6


def test_tum_associate_is_greedy_one_to_one():
    pairs = associate([0.0, 0.01, 0.5], [0.004, 0.012, 0.9], max_difference=0.02)
    assert pairs == [(0, 0), (1, 1)]


def test_tum_bad_lines(tmp_path, rng):
    write_tum(tmp_path / "seq", rng)
    gt = tmp_path / "seq" / "groundtruth.txt"
    lines = gt.read_text().splitlines()
    gt.write_text("\n".join([*lines[:3], "1305031229.5 1 2 3 0 0 0", *lines[3:]]))
    with pytest.raises(
        DataFormatError, match=r"groundtruth.txt:4: TUM pose .* has 7 fields, expected 8"
    ):
        read_trajectory(gt)
    gt.write_text("\n".join([*lines[:3], "1305031229.5 1 2 3 0 0 0 2", *lines[3:]]))
    with pytest.raises(
        DataFormatError, match=r"groundtruth.txt:4: quaternion norm 2.0000 is not 1"
    ):
        read_trajectory(gt)


# ----------------------------------------------------------------------------- KITTI


KITTI_LINE = "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57"


def test_kitti_labels_and_box_convention(tmp_path):
    (tmp_path / "l.txt").write_text(KITTI_LINE + "\n" + KITTI_LINE + " 0.9\n")
    labels = read_object_labels(tmp_path / "l.txt")
    assert len(labels) == 2 and np.isnan(labels["score"][0]) and labels["score"][1] == 0.9
    box = box_from_kitti(1.67, 1.87, 3.69, -16.53, 2.39, 58.49, 1.57)
    # KITTI's own corner construction (devkit): x = +-l/2, y in {0, -h}, z = +-w/2, then Ry.
    l, h, w, ry = 3.69, 1.67, 1.87, 1.57  # noqa: E741
    xs = np.array([l, l, -l, -l, l, l, -l, -l]) / 2
    ys = np.array([0, 0, 0, 0, -h, -h, -h, -h])
    zs = np.array([w, -w, -w, w, w, -w, -w, w]) / 2
    R = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    devkit = (R @ np.vstack([xs, ys, zs])).T + [-16.53, 2.39, 58.49]
    ours = box.corners()
    assert sorted(map(tuple, np.round(ours, 9))) == sorted(map(tuple, np.round(devkit, 9)))


def test_kitti_wrong_field_counts(tmp_path):
    (tmp_path / "l.txt").write_text(KITTI_LINE + "\n" + " ".join(KITTI_LINE.split()[:14]) + "\n")
    with pytest.raises(
        DataFormatError, match=r"l.txt:2: KITTI object label has 14 fields, expected 15 or 16"
    ):
        read_object_labels(tmp_path / "l.txt")
    (tmp_path / "t.txt").write_text("0 1 " + KITTI_LINE + " 0.5 0.5\n")
    with pytest.raises(
        DataFormatError, match=r"t.txt:1: KITTI tracking label has 19 fields, expected 17 or 18"
    ):
        read_tracking_labels(tmp_path / "t.txt")
    (tmp_path / "c.txt").write_text("P2: 1 2 3\n")
    with pytest.raises(DataFormatError, match=r"c.txt:1: P2 has 3 values, expected 12"):
        read_calib(tmp_path / "c.txt")
    (tmp_path / "x.txt").write_text(KITTI_LINE.replace("1.85", "abc") + "\n")
    with pytest.raises(DataFormatError, match=r"x.txt:1: label values: could not convert"):
        read_object_labels(tmp_path / "x.txt")


# ----------------------------------------------------------------------------- BOP


def write_bop(scene_dir, R):
    scene_dir.mkdir(parents=True)
    K = [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1]
    (scene_dir / "scene_camera.json").write_text(
        json.dumps({"0": {"cam_K": K, "depth_scale": 1.0}})
    )
    gt = {"0": [{"cam_R_m2c": list(np.ravel(R)), "cam_t_m2c": [10.0, -20.0, 800.0], "obj_id": 5}]}
    (scene_dir / "scene_gt.json").write_text(json.dumps(gt))
    return gt


def test_bop_scene_in_metres(tmp_path, rng):
    write_bop(tmp_path / "000001", np.eye(3))
    scene = read_bop_scene(tmp_path / "000001")
    row = scene.gt.iloc[0]
    assert row.obj_id == 5 and np.allclose(row.t, [0.01, -0.02, 0.8])
    assert scene.cameras[0].intrinsics.fx == 572.4


def test_bop_missing_key_and_bad_rotation(tmp_path):
    gt = write_bop(tmp_path / "a", np.eye(3))
    del gt["0"][0]["obj_id"]
    (tmp_path / "a" / "scene_gt.json").write_text(json.dumps(gt))
    with pytest.raises(DataFormatError, match=r"scene_gt.json \[0\[0\].obj_id\]: missing key"):
        read_bop_scene(tmp_path / "a")
    write_bop(tmp_path / "b", np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(
        DataFormatError, match=r"scene_gt.json \[0\[0\].cam_R_m2c\]: not a rotation, det"
    ):
        read_bop_scene(tmp_path / "b")


# ----------------------------------------------------------------------------- COCO


def coco_dict():
    return {
        "images": [
            {"id": 1, "file_name": "a.png", "width": 640, "height": 480},
            {"id": 2, "file_name": "b.png", "width": 640, "height": 480},
        ],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 3,
                "bbox": [10, 20, 30, 40],
                "area": 1200,
                "iscrowd": 0,
            },
            {"id": 2, "image_id": 2, "category_id": 3, "bbox": [0, 0, 5, 5], "iscrowd": 1},
        ],
        "categories": [{"id": 3, "name": "chair", "supercategory": "furniture"}],
    }


def test_coco_round_trip(tmp_path):
    (tmp_path / "gt.json").write_text(json.dumps(coco_dict()))
    data = read_coco(tmp_path / "gt.json")
    assert isinstance(data, CocoDataset) and len(data.annotations) == 2
    assert data.annotations["area"].tolist() == [1200.0, 25.0]
    write_coco(tmp_path / "out.json", data)
    again = read_coco(tmp_path / "out.json")
    for a, b in (
        (data.images, again.images),
        (data.annotations, again.annotations),
        (data.categories, again.categories),
    ):
        pd.testing.assert_frame_equal(a, b)
    results = pd.DataFrame(
        {
            "image_id": [1],
            "category_id": [3],
            "x": [1.0],
            "y": [2.0],
            "w": [3.0],
            "h": [4.0],
            "score": [0.5],
        }
    )
    write_coco_results(tmp_path / "res.json", results)
    back = read_coco_results(tmp_path / "res.json", data)
    pd.testing.assert_frame_equal(back, results)
    det = results_to_detections(back, data.categories)
    # COCO's x = 1 is the corner of pixel column 1, which is 0.5 in pixel-centre coordinates.
    assert det.iloc[0][["class", "x1", "y1", "x2", "y2"]].tolist() == ["chair", 0.5, 1.5, 3.5, 5.5]


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d["annotations"][0].pop("bbox"), r"\[annotations\[0\].bbox\]: missing key"),
        (
            lambda d: d["annotations"][1].update(bbox=[0, 0, -1, 5]),
            r"\[annotations\[1\].bbox\]: bbox has negative width",
        ),
        (lambda d: d["annotations"][1].update(image_id=9), r"image_id 9 is not in images"),
        (lambda d: d.pop("categories"), r"\[categories\]: missing key"),
        (lambda d: d["annotations"][1].update(id=1), r"duplicate annotation id 1"),
    ],
)
def test_coco_bad_ground_truth(tmp_path, mutate, message):
    data = coco_dict()
    mutate(data)
    (tmp_path / "gt.json").write_text(json.dumps(data))
    with pytest.raises(DataFormatError, match=message):
        read_coco(tmp_path / "gt.json")


def test_coco_bad_results(tmp_path):
    (tmp_path / "gt.json").write_text(json.dumps(coco_dict()))
    gt = read_coco(tmp_path / "gt.json")
    (tmp_path / "r.json").write_text(
        '[{"image_id": 1, "category_id": 3, "bbox": [0, 0, 1, 1], "score": NaN}]'
    )
    with pytest.raises(DataFormatError, match=r"r.json \[\[0\].score\]: score is not finite"):
        read_coco_results(tmp_path / "r.json", gt)
    (tmp_path / "r.json").write_text(
        '[{"image_id": 7, "category_id": 3, "bbox": [0, 0, 1, 1], "score": 0.5}]'
    )
    with pytest.raises(DataFormatError, match=r"image_id 7 is not in the ground truth"):
        read_coco_results(tmp_path / "r.json", gt)
    (tmp_path / "r.json").write_text(
        '[{"image_id": 1, "category_id": 3, "bbox": [0, 0, 1, 1], "score": 0.5'
    )
    with pytest.raises(DataFormatError, match=r"r.json:1: invalid JSON"):
        read_coco_results(tmp_path / "r.json", gt)


# ----------------------------------------------------------------------------- COLMAP


def write_colmap(model_dir, camera, image_line_override=None):
    model_dir.mkdir()
    K, d = camera.intrinsics, camera.distortion
    # COLMAP's principal point is measured from the image corner: +0.5 px.
    (model_dir / "cameras.txt").write_text(
        "# Camera list\n"
        f"1 OPENCV {K.width} {K.height} {K.fx!r} {K.fy!r} {K.cx + 0.5!r} {K.cy + 0.5!r} {d.k1!r} {d.k2!r} {d.p1!r} {d.p2!r}\n"
    )
    T = camera.T_cam_from_world
    qx, qy, qz, qw = (float(v) for v in matrix_to_quat(T[:3, :3]))
    T = T.tolist()
    line = f"7 {qw!r} {qx!r} {qy!r} {qz!r} {T[0][3]!r} {T[1][3]!r} {T[2][3]!r} 1 img 007.png"
    (model_dir / "images.txt").write_text(
        f"# Image list\n{image_line_override or line}\n100.0 200.0 -1 10 20 3\n"
    )
    (model_dir / "points3D.txt").write_text("# points\n3 0.5 1.5 2.5 255 128 0 0.7 7 0\n")


def test_colmap_model_matches_camera_and_pixel_convention(tmp_path, rng):
    camera = random_camera(rng, Distortion(-0.1, 0.02, 0.001, -0.002, 0.0))
    write_colmap(tmp_path / "sparse", camera)
    model = read_colmap_model(tmp_path / "sparse")
    frame = model.frames()[0]
    assert frame.frame_id == 7 and frame.color_path == "img 007.png"
    assert frame.camera.intrinsics == camera.intrinsics
    np.testing.assert_allclose(frame.camera.T_world_from_cam, camera.T_world_from_cam, atol=1e-12)
    points = transform_points(camera.T_world_from_cam, rng.uniform([-1, -1, 2], [1, 1, 6], (20, 3)))
    np.testing.assert_allclose(
        project(frame.camera, points)[0], project(camera, points)[0], atol=1e-9
    )
    assert model.images.iloc[0].n_points2d == 2
    assert model.points3d.iloc[0][["x", "y", "z"]].tolist() == [0.5, 1.5, 2.5]
    scene = model.to_scene("sparse")
    assert scene.mesh.n_vertices == 1 and scene.frames[0] == frame


def test_colmap_bad_input(tmp_path, rng):
    camera = random_camera(rng)
    write_colmap(tmp_path / "a", camera, image_line_override="7 2 0 0 0 0 0 0 1 img.png")
    with pytest.raises(DataFormatError, match=r"images.txt:2: quaternion norm 2 is not 1"):
        read_colmap_model(tmp_path / "a")
    write_colmap(tmp_path / "b", camera)
    (tmp_path / "b" / "cameras.txt").write_text(
        "1 OPENCV_FISHEYE 640 480 500 500 320 240 0 0 0 0\n"
    )
    with pytest.raises(
        DataFormatError, match=r"cameras.txt:1: camera model OPENCV_FISHEYE is not supported"
    ):
        read_colmap_model(tmp_path / "b")
    write_colmap(tmp_path / "c", camera, image_line_override="7 1 0 0 0 0 0 0 2 img.png")
    with pytest.raises(DataFormatError, match=r"images.txt:2: camera id 2 is not in cameras.txt"):
        read_colmap_model(tmp_path / "c")
    (tmp_path / "c" / "cameras.txt").write_text("1 PINHOLE 640 480 500 500 320\n")
    with pytest.raises(DataFormatError, match=r"cameras.txt:1: PINHOLE takes 4 parameters, got 3"):
        read_colmap_model(tmp_path / "c")


def test_invert_pose_used_by_colmap_is_consistent(rng):
    T = random_pose(rng)
    np.testing.assert_allclose(invert_pose(invert_pose(T)), T, atol=1e-12)
