"""The ray-cast renderer against its geometry: projected vertices on their faces, depth as the
hit's z, labels, normals and colour, movable objects that occlude, and input errors.

Cost: under 1 s on one test worker."""

import numpy as np
import pytest

from tests.helpers import random_rotation
from workbench.camera import pixel_rays, pose_from_Rt, project, transform_points
from workbench.render import MovableMesh, Renderer, ShadingConfig
from workbench.structs import Camera, Distortion, Intrinsics

GOPRO = Distortion(-0.28, 0.09, 0.0005, -0.0004, -0.012)


def plane_mesh(n=12, size=4.0):
    """A flat square grid in z = 0 with n x n cells (triangles much larger than a pixel)."""
    xs = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(xs, xs)
    vertices = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, 1:].ravel(),
        idx[1:, :-1].ravel(),
    )
    faces = np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return vertices, faces


def tilted_camera(distortion, rng, width=320, height=240):
    # Above the plane looking down at it from 2.5 m, a little tilted and turned.
    R_down = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    from scipy.spatial.transform import Rotation

    R = R_down @ Rotation.from_euler("xyz", rng.uniform(-0.2, 0.2, 3)).as_matrix()
    intr = Intrinsics(210.0, 210.0, (width - 1) / 2, (height - 1) / 2, width, height)
    return Camera(
        intr, distortion, pose_from_Rt(R, [rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 2.5])
    )


@pytest.mark.parametrize("distortion", [Distortion(), GOPRO], ids=["pinhole", "gopro"])
def test_projected_vertices_land_on_their_faces(distortion, rng):
    vertices, faces = plane_mesh()
    renderer = Renderer(vertices, faces, np.arange(len(faces)))
    camera = tilted_camera(distortion, rng)
    frame = renderer.render(camera, with_rgb=False)
    uv, valid = project(camera, vertices)
    K = camera.intrinsics
    pix = np.round(uv).astype(int)
    interior = (np.abs(vertices[:, :2]) < 1.99).all(axis=1)  # a mesh-border pixel may miss
    inside = (
        interior
        & valid
        & (pix[:, 0] >= 1)
        & (pix[:, 0] < K.width - 1)
        & (pix[:, 1] >= 1)
        & (pix[:, 1] < K.height - 1)
    )
    assert inside.sum() > 50
    for v in np.flatnonzero(inside):
        face = frame.face_id[pix[v, 1], pix[v, 0]]
        ring = np.flatnonzero((faces == v).any(axis=1))
        assert face in ring, (v, face, ring)


@pytest.mark.parametrize("distortion", [Distortion(), GOPRO], ids=["pinhole", "gopro"])
def test_depth_equals_z_of_the_rays_hit(distortion, rng):
    vertices, faces = plane_mesh(n=4)
    renderer = Renderer(vertices, faces)
    camera = tilted_camera(distortion, rng)
    frame = renderer.render(camera, with_rgb=False)
    K = camera.intrinsics
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    uv = np.column_stack([u.ravel(), v.ravel()]).astype(float)
    # Independent path: unit rays from the camera model, intersected with z = 0 analytically.
    origins, directions = pixel_rays(camera, uv)
    s = -origins[:, 2] / directions[:, 2]
    hits = origins + s[:, None] * directions
    z_cam = transform_points(camera.T_cam_from_world, hits)[:, 2]
    on_plane = (np.abs(hits[:, :2]) < 1.99).all(axis=1)
    depth = frame.depth.ravel()
    assert on_plane.sum() > 1000
    np.testing.assert_allclose(depth[on_plane], z_cam[on_plane], rtol=2e-6)
    assert np.all(depth[~(np.abs(hits[:, :2]) < 2.01).all(axis=1)] == 0)


def test_labels_normals_and_colour(rng):
    vertices, faces = plane_mesh(n=2)
    renderer = Renderer(
        vertices,
        faces,
        np.full(len(faces), 7),
        np.full(len(faces), 3),
        np.full((len(faces), 3), 0.5),
    )
    camera = tilted_camera(Distortion(), rng)
    frame = renderer.render(camera, np.random.default_rng(0), ShadingConfig(noise_std=0))
    hit = frame.depth > 0
    assert set(np.unique(frame.instance_id[hit])) == {7} and set(
        np.unique(frame.class_id[hit])
    ) == {3}
    assert np.all(frame.instance_id[~hit] == -1) and np.all(frame.face_id[~hit] == -1)
    normals = frame.normal[hit]
    np.testing.assert_allclose(
        normals, np.broadcast_to([0, 0, 1], normals.shape), atol=1e-6
    )  # faces the camera
    assert frame.rgb.dtype == np.uint8 and frame.rgb[hit].mean() > 20 and frame.rgb[~hit].max() == 0


def test_movable_object_occludes_and_is_labelled(rng):
    vertices, faces = plane_mesh(n=2)
    renderer = Renderer(vertices, faces, np.zeros(len(faces)))
    cube_v = np.array([[x, y, z] for x in (-0.2, 0.2) for y in (-0.2, 0.2) for z in (0, 0.4)])
    from scipy.spatial import ConvexHull

    cube_f = ConvexHull(cube_v).simplices
    obj = MovableMesh(cube_v, cube_f, instance_id=5, class_id=1)
    camera = tilted_camera(Distortion(), rng)
    T = pose_from_Rt(random_rotation(rng) if False else np.eye(3), [0.3, -0.2, 0.0])
    frame = renderer.render(camera, movable=[(obj, T)], with_rgb=False)
    on_obj = frame.instance_id == 5
    assert on_obj.sum() > 100
    # The cube's top is 0.4 m above the plane: nearer than the plane where it is seen.
    uv, _ = project(camera, transform_points(T, [[0, 0, 0.4]]))
    u, v = np.round(uv[0]).astype(int)
    assert frame.instance_id[v, u] == 5
    plane_only = renderer.render(camera, with_rgb=False)
    assert frame.depth[v, u] < plane_only.depth[v, u] - 0.3


def test_renderer_input_errors():
    with pytest.raises(ValueError, match="vertices must be"):
        Renderer(np.zeros((3, 2)), [[0, 1, 2]])
    with pytest.raises(ValueError, match="out of range"):
        Renderer(np.zeros((3, 3)), [[0, 1, 5]])
    renderer = Renderer(*plane_mesh(2))
    bad = Camera(Intrinsics(100, 100, 50, 50, 100, 100), T_world_from_cam=np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="non-finite"):
        renderer.render(bad)
