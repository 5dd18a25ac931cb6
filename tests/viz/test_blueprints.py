"""Recordings open on the data: the 3D view starts at the first camera, looking at the
objects, with the scene's up axis."""

from dataclasses import replace

import numpy as np

from tests.lift.test_backprojection import two_cube_scene
from workbench.viz import scene_eye


def test_eye_at_the_first_valid_camera_looking_at_the_objects():
    scene = two_cube_scene()
    centres = np.array([[0.0, 0, 0.5], [3.0, 0, 0.5]])
    eye = scene_eye(scene, centres)
    np.testing.assert_allclose(eye["position"], scene.frames[0].camera.center)
    np.testing.assert_allclose(eye["look_target"], [1.5, 0, 0.5])
    np.testing.assert_allclose(eye["eye_up"], [0, 0, 1])


def test_eye_without_objects_looks_at_the_mesh_and_without_frames_is_none():
    scene = two_cube_scene()
    eye = scene_eye(scene)
    np.testing.assert_allclose(eye["look_target"], np.median(scene.mesh.vertices, axis=0))
    assert scene_eye(replace(scene, frames=())) is None
