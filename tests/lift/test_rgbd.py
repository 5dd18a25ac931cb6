"""RGB-D lifting: Eq. 1-3 against hand-computed anchors, carving against a per-voxel loop,
the geometric box against a cube whose depth image is known in closed form.

Cost: under 1 s on one test worker."""

import math

import numpy as np
import pytest

from workbench.boxes import iou_3d_matrix
from workbench.lift import rgbd
from workbench.structs import Box3D, Camera, Distortion, Intrinsics
from workbench.transforms import pose_from_Rt

K = Intrinsics(300.0, 310.0, 159.5, 119.5, 320, 240)
# Camera looking along world +x, level, 1 m above the floor (OpenCV axes: x right, y down).
CAM_FROM_BASE = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)


def _camera(yaw=0.0, position=(0.0, 0.0, 1.0)):
    c, s = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return Camera(K, Distortion(), pose_from_Rt(Rz @ CAM_FROM_BASE, position))


def test_anchor_is_eq_1_to_3():
    depth = np.full((240, 320), 2.0, np.float32)
    depth[60:70, 110:120] = 0  # holes are ignored
    box = np.array([[100.0, 50.0, 140.0, 130.0]])
    a = rgbd.frustum_anchors(box, depth, _camera())
    z = 2.0
    assert a.depth[0] == pytest.approx(z)
    assert a.side[0] == pytest.approx(max(z * 40 / 300, z * 80 / 310))  # Eq. 1
    np.testing.assert_allclose(
        a.center_cam[0],
        [z / 300 * (120 - 159.5), z / 310 * (90 - 119.5), z],  # Eq. 2-3
    )
    assert a.reason[0] == "" and a.n_pixels[0] == 41 * 81 - 100


def test_anchor_median_uses_the_mask_and_refuses_with_reasons():
    depth = np.zeros((240, 320), np.float32)
    depth[50:131, 100:141] = 5.0  # background
    depth[80:100, 110:130] = 1.5  # the object
    mask = np.zeros((240, 320), bool)
    mask[80:100, 110:130] = True
    boxes = np.array([[100.0, 50, 140, 130], [100.0, 50, 140, 130], [200.0, 10, 230, 30], [0.0, 50, 40, 90]])  # fmt: skip
    a = rgbd.frustum_anchors(boxes, depth, _camera(), [mask, None, None, None], border_px=2)
    assert a.depth[0] == pytest.approx(1.5) and a.depth[1] == pytest.approx(5.0)
    assert a.reason[2].startswith("too few depth pixels (0 < 20)")
    assert a.reason[3].startswith("truncated")
    assert np.isnan(a.side[2]) and list(a.valid) == [True, True, False, False]


def test_anchor_errors():
    with pytest.raises(ValueError, match="depth is"):
        rgbd.frustum_anchors(np.zeros((1, 4)), np.zeros((10, 10)), _camera())
    with pytest.raises(ValueError, match="not finite"):
        rgbd.frustum_anchors(np.full((1, 4), np.nan), np.zeros((240, 320)), _camera())
    with pytest.raises(ValueError, match="masks"):
        rgbd.frustum_anchors(np.zeros((2, 4)), np.zeros((240, 320)), _camera(), [None])


def _carve_loop(box, depth, camera, grid, band_voxels):
    """Reference: one voxel at a time with the plain pinhole formulas."""
    T_cam = np.linalg.inv(camera.T_world_from_cam)
    state = np.full((grid,) * 3, rgbd.UNKNOWN, np.uint8)
    voxel = box.size[0] / grid
    for a in range(grid):
        for b in range(grid):
            for c in range(grid):
                local = (np.array([a, b, c]) + 0.5) / grid - 0.5
                p = box.R @ (local * box.size) + box.center
                X, Y, Z = T_cam[:3, :3] @ p + T_cam[:3, 3]
                if Z <= 0:
                    continue
                u = round(K.fx * X / Z + K.cx)
                v = round(K.fy * Y / Z + K.cy)
                if not (0 <= u < K.width and 0 <= v < K.height) or depth[v, u] <= 0:
                    continue
                d = depth[v, u]
                if Z < d - band_voxels * voxel:
                    state[a, b, c] = rgbd.FREE
                elif abs(Z - d) <= band_voxels * voxel:
                    state[a, b, c] = rgbd.OCCUPIED
                else:
                    state[a, b, c] = rgbd.OCCLUDED
    return state


@pytest.mark.parametrize("seed", [0, 1])
def test_carving_equals_a_per_voxel_loop(seed):
    rng = np.random.default_rng(seed)
    camera = _camera(yaw=rng.uniform(-0.5, 0.5), position=(0.2, -0.1, 1.0))
    depth = rng.uniform(1.0, 3.0, (240, 320)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = 0
    heading = rgbd.upright_heading(camera.T_world_from_cam)
    forward = np.array([math.cos(heading), math.sin(heading), 0.0])
    c, s = math.cos(heading), math.sin(heading)
    boxes = [
        Box3D(camera.T_world_from_cam[:3, 3] + forward * dist + [0.0123, 0.0071, -0.3], [side] * 3,
              np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]))
        for dist, side in ((1.8, 0.6), (2.4, 1.0))
    ]  # fmt: skip
    color = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    carving = rgbd.carve(boxes, depth, camera, color, grid_size=7, surface_band_voxels=1.0)
    for i, box in enumerate(boxes):
        ref = _carve_loop(box, depth, camera, 7, 1.0)
        np.testing.assert_array_equal(carving.state[i], ref)
    seen = (carving.state != rgbd.FREE) & (carving.state != rgbd.UNKNOWN)
    assert seen.any() and np.all(carving.rgb[~seen] == 0)


def _cube_depth(center_x, side, camera):
    """Depth of an axis-aligned cube's front face x = center_x - side / 2, seen from a level
    camera at the origin's height looking along +x (closed form: a fronto-parallel plane)."""
    d = center_x - side / 2
    v, u = np.mgrid[0:240, 0:320]
    X = d * (u - K.cx) / K.fx  # camera x = -world y
    Y = d * (v - K.cy) / K.fy  # camera y = -(world z - 1)
    inside = (np.abs(X) <= side / 2) & (np.abs(Y - side / 2) <= side / 2)
    return np.where(inside, d, 0.0).astype(np.float32), inside


@pytest.mark.parametrize("fit", ["aabb", "min_area"])
def test_geometric_box_recovers_a_cube_seen_face_on(fit):
    camera = _camera()
    side, cx = 0.5, 2.0
    depth, inside = _cube_depth(cx, side, camera)
    v, u = np.nonzero(inside)
    box2d = np.array([[u.min() - 0.5, v.min() - 0.5, u.max() + 0.5, v.max() + 0.5]])
    anchors = rgbd.frustum_anchors(box2d, depth, camera)
    cubes = rgbd.anchor_boxes_world(anchors, camera.T_world_from_cam, scale=2.0)
    carving = rgbd.carve(cubes, depth, camera, None, box2d, grid_size=40)
    boxes, reasons = rgbd.carved_boxes(cubes, carving, fit, robust_fraction=0.0)
    truth = Box3D([cx, 0.0, 1.0 - side / 2], [side] * 3)
    assert reasons[0] == ""
    voxel = carving.voxel_size[0]
    np.testing.assert_allclose(boxes[0].size, [side] * 3, atol=2 * voxel)
    np.testing.assert_allclose(boxes[0].center, truth.center, atol=1.5 * voxel)
    assert iou_3d_matrix([boxes[0]], [truth])[0, 0] > 0.8
    # Without completing the hidden side the box is the front face only.
    shell, _ = rgbd.carved_boxes(cubes, carving, fit, robust_fraction=0.0, complete_hidden_side=False)  # fmt: skip
    assert min(shell[0].size) < 3 * voxel


def test_geometric_box_refuses_an_empty_grid():
    camera = _camera()
    cubes = [Box3D([2.0, 0, 1.0], [0.5] * 3)]
    carving = rgbd.carve(cubes, np.zeros((240, 320), np.float32), camera, grid_size=8)
    boxes, reasons = rgbd.carved_boxes(cubes, carving)
    assert boxes == [None] and reasons[0].startswith("too few occupied voxels (0 < 8)")
    assert np.all(carving.state == rgbd.UNKNOWN)


def test_config_errors():
    with pytest.raises(ValueError, match="box_fit"):
        rgbd.RgbdLiftConfig(box_fit="obb")
    with pytest.raises(ValueError, match="grid_size"):
        rgbd.RgbdLiftConfig(grid_size=1)


def test_cube_around_a_box_keeps_its_centre_and_yaw():
    box = Box3D.from_upright([1.0, -2.0, 0.4], [0.6, 0.3, 0.8], 0.7)
    cube = rgbd.cube_around(box, 1.5)
    np.testing.assert_allclose(cube.center, box.center)
    np.testing.assert_allclose(cube.size, [1.2, 1.2, 1.2])
    assert math.isclose(cube.yaw, 0.7)
    # Every corner of the box lies inside the cube (1.5 x its largest side).
    local = (box.corners() - cube.center) @ cube.R
    assert np.all(np.abs(local) <= 0.6 + 1e-12)


def test_refine3d_config_checks_its_anchors():
    from workbench.models.refine3d import Refine3DConfig

    with pytest.raises(ValueError, match="anchors must be 'frustum' or 'geometric'"):
        Refine3DConfig(anchors="mesh")
    with pytest.raises(ValueError, match="anchor_margin must be a number >= 1"):
        Refine3DConfig(anchor_margin=0.8)
    with pytest.raises(ValueError, match="anchor_margin"):
        Refine3DConfig(anchor_margin=float("nan"))
