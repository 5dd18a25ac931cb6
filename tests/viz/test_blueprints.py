"""Recordings open on the data: the 3D view starts at the first camera, looking at the
objects, with the scene's up axis.

Cost: about 1 s on one test worker."""

from dataclasses import replace

import numpy as np
import pytest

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


def _views(container):
    for item in getattr(container, "contents", []):
        if hasattr(item, "contents") and not hasattr(item, "class_identifier"):
            yield from _views(item)
        else:
            yield item


def _eye_of(blueprint):
    views = list(_views(blueprint.root_container))
    view = next(v for v in views if type(v).__name__ == "Spatial3DView")
    eye = view.properties["EyeControls3D"]
    position = np.array(eye.position.as_arrow_array().to_pylist()[0])
    target = np.array(eye.look_target.as_arrow_array().to_pylist()[0])
    return views, view, position, target


def _boxes_seen(scene, position, target, half_angle_deg=30.0) -> list[int]:
    """Object ids whose box centre lies in the eye's view cone and is not hidden behind
    other surface (the first mesh hit on the line of sight lies in the box)."""
    import open3d as o3d

    from workbench.box_table import boxes_from_table

    ray_scene = o3d.t.geometry.RaycastingScene()
    ray_scene.add_triangles(
        o3d.core.Tensor(scene.mesh.vertices.astype(np.float32)),
        o3d.core.Tensor(scene.mesh.faces.astype(np.uint32)),
    )
    forward = (target - position) / np.linalg.norm(target - position)
    seen = []
    for object_id, box in zip(scene.truth["object_id"], boxes_from_table(scene.truth), strict=True):
        offset = box.center - position
        distance = np.linalg.norm(offset)
        direction = offset / distance
        if np.degrees(np.arccos(np.clip(direction @ forward, -1, 1))) > half_angle_deg:
            continue
        ray = np.concatenate([position, direction])[None].astype(np.float32)
        t = float(ray_scene.cast_rays(o3d.core.Tensor(ray))["t_hit"].numpy()[0])
        hit = position + direction * min(t, distance)
        local = box.R.T @ (hit - box.center)
        if np.all(np.abs(local) <= box.size / 2 * 1.1 + 1e-6):
            seen.append(int(object_id))
    return seen


@pytest.mark.parametrize("recipe", ["indoor_rooms", "reef_survey", "worksite_rgbd"])
def test_each_stage_blueprint_opens_on_an_object_box(recipe, tmp_path):
    from types import SimpleNamespace

    import data_recipes
    from workbench.dataio.scene_folder import read_scene
    from workbench.viz import default_blueprint, label_blueprint
    from workbench.viz.backprojection import backprojection_blueprint

    scene = read_scene(data_recipes.run(recipe, tmp_path / recipe, preset="tiny", progress=False))
    centres = scene.truth[["cx", "cy", "cz"]].to_numpy(np.float64)
    blueprints = {
        "labels": label_blueprint(scene, SimpleNamespace(objects=scene.truth)),
        "backprojection": backprojection_blueprint(scene, centres),
        "scene": default_blueprint(scene_eye(scene, centres)),
    }
    for stage, blueprint in blueprints.items():
        views, view_3d, position, target = _eye_of(blueprint)
        kinds = {type(v).__name__ for v in views}
        assert {"Spatial3DView", "Spatial2DView", "TextDocumentView"} <= kinds, stage
        # No depth cloud or image plane over the boxes; the 2D view has the images.
        assert {"- /world/camera/image/depth", "- /world/camera/image/rgb"} <= set(view_3d.contents)
        seen = _boxes_seen(scene, position, target)
        assert seen, f"{recipe} {stage}: the opening 3D view sees no object box"


def test_the_visibility_check_sees_walls(tmp_path):
    """The check above can fail: from outside the indoor room, through its wall, no box is seen."""
    import data_recipes
    from workbench.dataio.scene_folder import read_scene

    scene = read_scene(
        data_recipes.run("indoor_rooms", tmp_path / "r", preset="tiny", progress=False)
    )
    target = np.median(scene.truth[["cx", "cy", "cz"]].to_numpy(np.float64), axis=0)
    inside = scene.frames[0].camera.center
    assert _boxes_seen(scene, inside, target)
    outside = target + np.array([25.0, 0.0, 0.0])
    assert _boxes_seen(scene, outside, target) == []
