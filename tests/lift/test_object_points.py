"""The geometric lifting (lift.ground, lift.object_points, lift.size_priors): the ground plane
against a known floor, the closeness yaw against an L whose minimum-area rectangle is wrong,
the expected size against scipy's truncated normal, and whole boxes against a box standing
on a floor whose depth image Open3D ray-casts exactly.

Cost: about 2 s on one test worker."""

import math

import numpy as np
import open3d as o3d
import pandas as pd
import pytest
from scipy.stats import truncnorm

from workbench.boxes import iou_3d_upright
from workbench.dataio.errors import DataFormatError, OutputError
from workbench.dataio.size_priors_file import read_size_priors, write_size_priors
from workbench.labels.fitting import min_area_yaw
from workbench.lift import rgbd
from workbench.lift.ground import depth_points, fit_ground_plane
from workbench.lift.object_points import (
    PointLiftConfig,
    closeness_yaw,
    expected_size,
    object_points,
    upright_box,
)
from workbench.lift.size_priors import ClassSize, priors_from_truth
from workbench.structs import Camera, Distortion, Intrinsics
from workbench.transforms import pose_from_Rt

K = Intrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)
CAM_FROM_BASE = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
CAMERA = Camera(K, Distortion(), pose_from_Rt(CAM_FROM_BASE, [0.0, 0.0, 1.0]))


def _rotz(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _depth_of(boxes, camera=CAMERA):
    """Exact z-depth of upright boxes (centre, size, yaw) on a floor at z = 0, by Open3D."""
    scene = o3d.t.geometry.RaycastingScene()
    floor = o3d.geometry.TriangleMesh.create_box(20.0, 20.0, 0.01).translate((-10.0, -10.0, -0.01))
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(floor))
    for centre, size, yaw in boxes:
        mesh = o3d.geometry.TriangleMesh.create_box(*size).translate(-np.asarray(size) / 2)
        mesh.rotate(_rotz(yaw), center=(0, 0, 0)).translate(centre)
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    cam = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, float)], -1).reshape(
        -1, 3
    )
    T = camera.T_world_from_cam
    dirs = cam @ T[:3, :3].T
    rays = np.hstack([np.repeat(T[None, :3, 3], len(dirs), 0), dirs]).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    depth = np.where(np.isfinite(t), t, 0.0).reshape(K.height, K.width)  # t along a z = 1 ray
    return depth.astype(np.float32)


def _box_2d(centre, size, yaw, camera=CAMERA):
    from workbench.camera import project
    from workbench.structs import Box3D

    uv, _ = project(camera, Box3D.from_upright(centre, size, yaw).corners())
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])


def test_ground_plane_is_the_floor_not_the_wall():
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(0, 5, 3000), rng.uniform(-1, 1, 3000), rng.normal(0.2, 0.003, 3000)])  # fmt: skip
    wall = np.column_stack([rng.uniform(0, 5, 5000), np.full(5000, 1.3), rng.uniform(0, 2.5, 5000)])  # fmt: skip
    plane = fit_ground_plane(np.vstack([floor, wall]))
    assert plane.normal[2] > 0.999
    np.testing.assert_allclose(
        plane.height(floor), floor[:, 2] - 0.2, atol=1e-3
    )  # the plane z = 0.2
    np.testing.assert_allclose(plane.height(np.array([[2.5, 0.0, 0.5]])), [0.3], atol=2e-3)
    assert plane.noise == pytest.approx(0.003, rel=0.3)
    assert fit_ground_plane(wall) is None and fit_ground_plane(np.zeros((2, 3))) is None
    assert fit_ground_plane(np.vstack([floor, wall]), seed=3).normal[2] > 0.999


def test_closeness_yaw_recovers_a_corner_seen_from_outside():
    yaw = 0.5
    long = np.column_stack([np.linspace(-0.3, 0.3, 100), np.full(100, -0.1)])
    short = np.column_stack([np.full(50, -0.3), np.linspace(-0.1, 0.1, 50)])
    L = np.vstack([long, short]) @ _rotz(yaw)[:2, :2].T
    assert closeness_yaw(L) == pytest.approx(yaw, abs=math.radians(1.01))
    assert abs(min_area_yaw(L) - yaw) > math.radians(10)  # the hypotenuse's rectangle ties


@pytest.mark.parametrize("observed", [0.05, 0.25, 0.3, 0.6])
def test_expected_size_is_the_truncated_normal_mean(observed):
    mean, std = np.array([0.3]), np.array([0.04])
    a = (observed - mean[0]) / std[0]
    reference = truncnorm.mean(a, np.inf, loc=mean[0], scale=std[0])
    np.testing.assert_allclose(expected_size(np.array([observed]), mean, std), [max(reference, observed)], rtol=1e-6)  # fmt: skip
    # Without spread: the larger of the two.
    assert expected_size(np.array([observed]), mean, np.zeros(1))[0] == pytest.approx(max(observed, 0.3), abs=1e-3)  # fmt: skip


def test_a_box_seen_corner_on_is_recovered_without_a_prior():
    centre, size, yaw = np.array([3.0, 0.2, 0.45]), np.array([0.6, 0.5, 0.9]), math.radians(35)
    depth = _depth_of([(centre, size, yaw)])
    ground = fit_ground_plane(depth_points(CAMERA, depth, 4)[0])
    assert ground.offset == pytest.approx(0.0, abs=1e-3)
    config = PointLiftConfig(robust_fraction=0.0)
    points, noise, why = object_points(CAMERA, depth, _box_2d(centre, size, yaw), ground, config)
    assert why == "" and noise == pytest.approx(0.0, abs=1e-3)
    assert points[:, 2].min() > 0.005  # the floor is gone
    box = upright_box(points, CAMERA.T_world_from_cam[:3, 3][None], ground, None, config, noise)
    iou = iou_3d_upright(box.center[None], box.size[None], np.array([box.yaw]), centre[None], size[None], np.array([yaw]))  # fmt: skip
    assert iou[0] > 0.85


def test_the_prior_completes_the_hidden_side_of_a_box_seen_face_on():
    centre, size, yaw = np.array([3.0, 0.0, 0.45]), np.array([0.6, 0.4, 0.9]), 0.0
    depth = _depth_of([(centre, size, yaw)])
    ground = fit_ground_plane(depth_points(CAMERA, depth, 4)[0])
    config = PointLiftConfig(robust_fraction=0.0)
    points, noise, _ = object_points(CAMERA, depth, _box_2d(centre, size, yaw), ground, config)
    origin = CAMERA.T_world_from_cam[:3, 3][None]
    shell = upright_box(points, origin, ground, None, config, noise)
    prior = ClassSize(np.array([0.6, 0.4, 0.9]), np.array([0.02, 0.02, 0.02]), 5)
    full = upright_box(points, origin, ground, prior, config, noise)

    def iou(b):
        return iou_3d_upright(b.center[None], b.size[None], np.array([b.yaw]), centre[None], size[None], np.array([yaw]))[0]  # fmt: skip

    assert iou(shell) < 0.3 < 0.8 < iou(full)
    # It grew away from the camera: the front face stays where it was seen.
    assert full.center[0] - full.size[0] / 2 == pytest.approx(centre[0] - size[0] / 2, abs=0.03)  # fmt: skip


def test_the_nearer_of_two_objects_in_one_box_and_the_reasons():
    near = (np.array([2.5, 0.0, 0.3]), np.array([0.3, 0.3, 0.6]), 0.0)
    far = (np.array([3.6, 0.1, 0.5]), np.array([1.0, 1.0, 1.0]), 0.0)
    depth = _depth_of([near, far])
    ground = fit_ground_plane(depth_points(CAMERA, depth, 4)[0])
    b2 = _box_2d(*near)
    b2 = b2 + np.array([-8, -8, 8, 0])  # a loose box that takes in the far object behind
    points, _, why = object_points(CAMERA, depth, b2, ground, PointLiftConfig())
    assert why == "" and points[:, 0].max() < 2.5 + 0.2
    _, _, why = object_points(CAMERA, np.zeros_like(depth), b2, ground, PointLiftConfig())
    assert why.startswith("too few depth points (0 < 20)")


def test_an_occluder_is_not_taken_for_an_object_beyond_the_sensor_range():
    occluder = (np.array([2.5, 0.0, 0.35]), np.array([0.4, 0.4, 0.7]), 0.0)
    hidden = (np.array([5.0, 0.0, 0.6]), np.array([0.8, 0.8, 1.2]), 0.0)
    depth = _depth_of([occluder, hidden])
    ground = fit_ground_plane(depth_points(CAMERA, depth, 4)[0])
    depth[depth > 4.0] = (
        0  # the sensor's range: the far object and the floor beyond it are not measured
    )
    config = PointLiftConfig()
    _, _, why = object_points(CAMERA, depth, _box_2d(*hidden), ground, config)
    assert why.startswith("no object at the box's foot (the nearest stands 2.")
    points, _, why = object_points(CAMERA, depth, _box_2d(*hidden), ground, PointLiftConfig(cluster="mode"))  # fmt: skip
    assert why == "" and points[:, 0].max() < 2.8  # the depth mode takes the occluder
    points, _, why = object_points(CAMERA, depth, _box_2d(*occluder), ground, config)
    assert why == "" and 2.25 < points[:, 0].min() < 2.35


def test_lift_detections_geometric_and_carved():
    centre, size, yaw = np.array([3.0, 0.2, 0.45]), np.array([0.6, 0.5, 0.9]), math.radians(35)
    depth = _depth_of([(centre, size, yaw)])
    b = _box_2d(centre, size, yaw)
    dets = pd.DataFrame({"det_id": [0, 1], "frame_id": [0, 0], "class": ["bin", "bin"], "score": [0.9, 0.8],
                         "x1": [b[0], 10.0], "y1": [b[1], 10.0], "x2": [b[2], 12.0], "y2": [b[3], 12.0]})  # fmt: skip
    lift = rgbd.lift_detections(CAMERA, dets, depth, None, rgbd.RgbdLiftConfig(), "geometric")
    assert lift.ground is not None and lift.carving is None
    assert lift.table["reason"][0] == "" and lift.points[0].shape[1] == 3
    assert lift.table["reason"][1].startswith("too few depth pixels")
    assert lift.points[1] is None and np.isnan(lift.table["cx"][1])
    carved = rgbd.lift_detections(CAMERA, dets, depth, None, rgbd.RgbdLiftConfig(), "carved")
    assert carved.carving is not None and carved.points is None


def test_configs_refuse_bad_values():
    with pytest.raises(ValueError, match="max_points"):
        PointLiftConfig(max_points=2)
    with pytest.raises(ValueError, match="floor_sigmas"):
        PointLiftConfig(floor_sigmas=float("nan"))
    with pytest.raises(ValueError, match="ground"):
        rgbd.RgbdLiftConfig(ground="plane")
    with pytest.raises(ValueError, match="cluster"):
        PointLiftConfig(cluster="largest")


def test_priors_from_truth_and_the_file_round_trip(tmp_path):
    truth = pd.DataFrame({"class": ["bin", "bin", "cone"], "sx": [0.5, 0.4, 0.38], "sy": [0.6, 0.5, 0.38], "sz": [0.9, 1.0, 0.73]})  # fmt: skip
    priors = priors_from_truth([truth], ("s1",))
    np.testing.assert_allclose(priors.get("bin").mean, [0.55, 0.45, 0.95])
    np.testing.assert_allclose(priors.get("bin").std, [0.05, 0.05, 0.05])
    assert priors.get("cone").count == 1 and priors.get("person") is None
    path = tmp_path / "priors.json"
    write_size_priors(path, priors)
    back = read_size_priors(path)
    np.testing.assert_allclose(back.get("bin").mean, priors.get("bin").mean)
    assert back.sources == ("s1",)
    write_size_priors(path, priors)  # its own file is replaced
    foreign = tmp_path / "notes.json"
    foreign.write_text("{}")
    with pytest.raises(OutputError):
        write_size_priors(foreign, priors)
    with pytest.raises(ValueError, match="no box"):
        priors_from_truth([truth.iloc[:0]])


@pytest.mark.parametrize(
    ("entry", "match"),
    [
        ({"mean": [0.5, 0.6, 1.0], "std": [0, 0, 0], "count": 2}, "length must be >= width"),
        ({"mean": [0.5, 0.4], "std": [0, 0, 0], "count": 2}, "expected 3 numbers"),
        ({"mean": [0.5, 0.4, float("nan")], "std": [0, 0, 0], "count": 2}, "finite"),
        ({"mean": [0.5, 0.4, 1.0], "std": [0, 0, 0]}, "count"),
    ],
)
def test_bad_priors_files_are_named(tmp_path, entry, match):
    import json

    path = tmp_path / "priors.json"
    path.write_text(json.dumps({"written_by": "workbench size priors", "classes": {"bin": entry}}))
    with pytest.raises(DataFormatError, match=match) as error:
        read_size_priors(path)
    assert "priors.json" in str(error.value) and "classes.bin" in str(error.value)
