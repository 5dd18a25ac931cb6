"""The procedural recipes: determinism, exact truth, degradations, scene folders.

Cost: about 5 s on one test worker."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import data_recipes
from data_recipes import harbour, indoor_rooms, reef_survey, worksite_rgbd
from data_recipes.common import Degradation
from workbench.box_table import boxes_from_table
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color, read_depth, read_instance
from workbench.dataio.scene_folder import read_scene


def folder_bytes(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.mark.parametrize("name", data_recipes.RECIPES)
def test_frame_count_is_the_frames_a_recipe_renders(name, tmp_path):
    config = data_recipes.config_for(name, "tiny", 3, progress=False)
    scene = read_scene(data_recipes.load(name).main(config, tmp_path / "scene"))
    views = len({frame.timestamp for frame in scene.frames})  # a stereo pair is one view
    assert data_recipes.frame_count(name, config) == views


def test_render_scenes_makes_only_the_missing_ones_as_a_recipe_run_does(tmp_path, capsys):
    present = data_recipes.run("harbour", tmp_path / "harbour_tiny_s1", preset="tiny", seed=1, progress=False)  # fmt: skip
    before = folder_bytes(present)
    missing = tmp_path / "worksite_rgbd_tiny_s2"
    messages = []
    assert data_recipes.render_scenes([present, missing], say=messages.append) == [missing]
    assert folder_bytes(present) == before
    direct = data_recipes.run("worksite_rgbd", tmp_path / "direct", preset="tiny", seed=2, progress=False)  # fmt: skip
    assert folder_bytes(missing) == folder_bytes(direct)
    # One bar over all the frames to render (the tiny worksite's 8), beside the scene's own.
    bars = capsys.readouterr().err
    assert "1 scene: 100%" in bars and "8/8" in bars, bars[-500:]
    assert messages[0].endswith("up to date (scene.json present)")
    assert "rendered (1 of 1, 8 frames)" in messages[1]


def test_render_scenes_checks_every_name_before_the_first_render(tmp_path):
    with pytest.raises(ValueError, match="harbour_big_s1: recipe 'harbour' has no preset 'big'"):
        data_recipes.render_scenes([tmp_path / "harbour_tiny_s0", tmp_path / "harbour_big_s1"])
    with pytest.raises(ValueError, match="reef_s0: not a scene name"):
        data_recipes.scene_of_folder("reef_s0")
    assert not (tmp_path / "harbour_tiny_s0").exists()
    assert data_recipes.scene_of_folder("data/indoor_rooms_train_s12") == (
        "indoor_rooms",
        "train",
        12,
    )
    assert data_recipes.scene_of_folder("reef_survey_s0") == ("reef_survey", "default", 0)


@pytest.mark.parametrize("name", data_recipes.RECIPES)
def test_same_seed_same_bytes_different_seed_differs(name, tmp_path):
    a = data_recipes.run(name, tmp_path / "a", preset="tiny", seed=1, progress=False)
    b = data_recipes.run(name, tmp_path / "b", preset="tiny", seed=1, progress=False)
    c = data_recipes.run(name, tmp_path / "c", preset="tiny", seed=2, progress=False)
    bytes_a, bytes_b = folder_bytes(a), folder_bytes(b)
    assert bytes_a.keys() == bytes_b.keys() and len(bytes_a) > 10
    assert bytes_a == bytes_b
    bytes_c = folder_bytes(c)
    assert bytes_c["mesh.ply"] != bytes_a["mesh.ply"]
    scene = read_scene(a)
    assert scene.truth is not None and len(scene.frames) >= 4
    moving = set()
    if (a / "truth" / "tracks.parquet").exists():  # people in the worksite, ships in the harbour
        import pandas as pd

        moving = set(pd.read_parquet(a / "truth" / "tracks.parquet")["object_id"])
    assert len(set(scene.truth["object_id"]) | moving) >= 5
    frame = scene.frames[0]
    depth = read_depth(frame_image_path(scene, frame, "depth"), scene.depth_scale)
    instance = read_instance(frame_image_path(scene, frame, "instance"))
    assert (
        depth.shape
        == instance.shape
        == (frame.camera.intrinsics.height, frame.camera.intrinsics.width)
    )
    assert (depth > 0).mean() > 0.3
    known = set(scene.truth["object_id"]) | moving
    assert set(np.unique(instance)) - {-1} <= known


def object_vertices(recipe, config):
    if recipe is indoor_rooms:
        clean, _, truth = recipe.build_scene(config)
        return clean["vertices"], clean["vertex_instance"], truth
    if recipe is reef_survey:
        mesh, truth, _ = recipe.build_scene(config)
        return mesh["vertices"], mesh["vertex_instance"], truth
    mesh, truth, added, _ = recipe.build_scene(config)
    vertices = np.vstack([mesh["vertices"], added.vertices])
    instance = np.concatenate(
        [mesh["vertex_instance"], np.full(len(added.vertices), added.instance_id)]
    )
    return vertices, instance, truth


@pytest.mark.parametrize(
    "recipe", [indoor_rooms, reef_survey, worksite_rgbd], ids=lambda r: r.__name__.split(".")[-1]
)
def test_truth_boxes_are_exact(recipe):
    config = recipe.PRESETS["tiny"]
    vertices, instance, truth = object_vertices(recipe, config)
    for box, object_id in zip(boxes_from_table(truth), truth["object_id"], strict=True):
        local = (vertices[instance == object_id] - box.center) @ box.R
        half = box.size / 2
        assert np.all(np.abs(local) <= half + 1e-9)  # contains every clean vertex
        for axis in range(3):  # and each face touches them within 1 mm
            assert half[axis] - local[:, axis].max() < 1e-3
            assert local[:, axis].min() + half[axis] < 1e-3


def test_indoor_objects_do_not_interpenetrate_and_sizes_in_range():
    from workbench.boxes import iou_3d_matrix

    for seed in range(3):
        config = replace(indoor_rooms.PRESETS["default"], seed=seed)
        _, _, truth = indoor_rooms.build_scene(config)
        boxes = boxes_from_table(truth)
        iou = iou_3d_matrix(boxes, boxes)
        np.fill_diagonal(iou, 0)
        assert iou.max() == 0.0
        for row in truth.itertuples(index=False):
            (lx, hx), (ly, hy), (lz, hz) = indoor_rooms.SIZE_RANGES[row[2]]
            assert lz - 1e-9 <= row.sz <= hz + 0.02
        assert set(truth["symmetry"]) <= {"1", "2", "4", "continuous"}


def test_indoor_degradations_are_switchable():
    base = indoor_rooms.PRESETS["tiny"]
    off = replace(base, degradations=base.degradations.off())
    clean, degraded, _ = indoor_rooms.build_scene(off)
    np.testing.assert_array_equal(clean["vertices"], degraded["vertices"])
    assert len(clean["faces"]) == len(degraded["faces"])
    bottoms = replace(base, degradations=base.degradations.only("missing_bottoms"))
    clean_b, degraded_b, _ = indoor_rooms.build_scene(bottoms)
    assert len(degraded_b["faces"]) < len(clean_b["faces"])
    # Only downward-facing object faces were removed.
    from data_recipes.common import face_normals

    n_clean = face_normals(clean_b["vertices"], clean_b["faces"])
    down = (n_clean[:, 2] < -0.9) & (clean_b["face_instance"] >= 0)
    assert len(clean_b["faces"]) - len(degraded_b["faces"]) <= down.sum()
    noise = replace(
        base, degradations=replace(base.degradations.off(), vertex_noise=Degradation(True, 0.01))
    )
    clean_n, degraded_n, _ = indoor_rooms.build_scene(noise)
    assert 0.005 < np.std(degraded_n["vertices"] - clean_n["vertices"]) < 0.015


def test_indoor_single_object_setting(tmp_path):
    """The thesis' SIXD-like renders: one couch seen from a random side in every frame,
    anywhere in the image, with unlabelled clutter and random light; the default rooms'
    draws are untouched by the new options."""
    from workbench.camera import project

    config = replace(indoor_rooms.PRESETS["single"], n_frames=8, width=160, height=120,
                     subdivisions=1, progress=False)  # fmt: skip
    clean, _, truth = indoor_rooms.build_scene(config)
    assert list(truth["class"]) == ["couch"] and not truth["against_wall"].iloc[0]
    assert (clean["face_instance"] < 0).sum() > 0  # room and clutter, unlabelled
    scene = read_scene(indoor_rooms.main(config, tmp_path / "single"))
    centre = truth[["cx", "cy", "cz"]].to_numpy()
    seen, offsets = [], []
    for frame in scene.frames:
        uv, valid = project(frame.camera, centre)
        seen.append(bool(valid[0]))
        offsets.append(np.linalg.norm(uv[0] - [79.5, 59.5]))
        distance = np.linalg.norm(frame.camera.center - centre[0])
        assert 2.0 < distance < 6.0
    assert all(seen) and max(offsets) > 5.0  # always in front, not always at the centre
    images = [read_color(frame_image_path(scene, f, "color")) for f in scene.frames[:2]]
    assert not np.array_equal(images[0].mean(axis=(0, 1)), images[1].mean(axis=(0, 1)))
    default = indoor_rooms.PRESETS["tiny"]
    _, _, base = indoor_rooms.build_scene(default)
    _, _, same = indoor_rooms.build_scene(replace(default, random_lighting=True))
    assert base.equals(same)
    with pytest.raises(ValueError, match="views must be"):
        replace(default, views="orbit")


def test_indoor_single_object_is_one_known_object():
    """The thesis' setting is one object of known mesh in random textures: another seed
    moves and recolours the couch but keeps its size and its mesh in its own frame."""
    config = replace(indoor_rooms.PRESETS["single"], n_frames=2, width=80, height=60,
                     subdivisions=1, progress=False)  # fmt: skip

    def couch(seed):
        clean, _, truth = indoor_rooms.build_scene(replace(config, seed=seed))
        row = truth.iloc[0]
        mine = clean["vertex_instance"] == 0
        R = np.asarray(row["R"]).reshape(3, 3)
        local = (clean["vertices"][mine] - row[["cx", "cy", "cz"]].to_numpy(float)) @ R
        return row, local, clean["face_albedo"][clean["face_instance"] == 0]

    (a, local_a, colour_a), (b, local_b, colour_b) = couch(1), couch(2)
    np.testing.assert_allclose(
        a[["sx", "sy", "sz"]].to_numpy(float), b[["sx", "sy", "sz"]].to_numpy(float)
    )
    np.testing.assert_allclose(local_a, local_b, atol=1e-9)
    assert not np.array_equal(colour_a, colour_b)
    assert abs(a["cx"] - b["cx"]) + abs(a["yaw"] - b["yaw"]) > 0.1  # placed anew
    _, _, category = indoor_rooms.build_scene(replace(config, seed=2, object_seed=None))
    assert abs(category["sx"].iloc[0] - b["sx"]) > 1e-6  # without a seed, a new couch


def test_indoor_single_object_colours_change_every_frame(tmp_path):
    """The thesis renders its object in a random texture in every view: the couch's
    chromaticity (the light is white, so it changes only with the colour) differs from
    frame to frame, and stays put without ``appearance_per_frame``."""
    config = replace(indoor_rooms.PRESETS["single"], n_frames=3, width=160, height=120,
                     subdivisions=1, progress=False)  # fmt: skip

    def chromaticities(config, name):
        scene = read_scene(indoor_rooms.main(config, tmp_path / name))
        out = []
        for frame in scene.frames:
            rgb = read_color(frame_image_path(scene, frame, "color")).astype(float)
            mine = read_instance(frame_image_path(scene, frame, "instance")) == 0
            mean = rgb[mine].mean(axis=0)
            out.append(mean / mean.sum())
        return np.array(out)

    per_frame = chromaticities(config, "per_frame")
    assert np.abs(np.diff(per_frame, axis=0)).max() > 0.02
    per_scene = chromaticities(replace(config, appearance_per_frame=False), "per_scene")
    assert np.abs(np.diff(per_scene, axis=0)).max() < 0.01


def test_reef_frames_are_a_distorted_stereo_pair(tmp_path):
    out = data_recipes.run("reef_survey", tmp_path / "reef", preset="tiny", progress=False)
    scene = read_scene(out)
    left, right = scene.frames[0], scene.frames[1]
    assert left.camera.distortion.k1 < -0.2
    baseline = np.linalg.norm(left.camera.center - right.camera.center)
    assert baseline == pytest.approx(0.12)
    labels = np.load(out / "mesh_labels.npz")
    coral = labels["face_class_id_true"] >= 0
    error = np.mean(labels["face_class_id"][coral] != labels["face_class_id_true"][coral])
    config = reef_survey.PRESETS["tiny"]
    assert error >= config.segmentation.missed_patch_rate  # the missed patches alone
    mesh, _, predicted = reef_survey.build_scene(config)
    np.testing.assert_array_equal(labels["face_class_id"], predicted)
    np.testing.assert_array_equal(labels["face_class_id_true"], mesh["face_class"])


def test_worksite_odometry_drifts_and_object_appears(tmp_path):
    config = replace(worksite_rgbd.PRESETS["tiny"], n_frames=12)
    out = worksite_rgbd.main(config, tmp_path / "ws")
    scene = read_scene(out)
    import pandas as pd

    true = pd.read_parquet(out / "truth" / "poses.parquet")
    drift = [
        np.linalg.norm(np.asarray(t).reshape(4, 4)[:3, 3] - f.camera.T_world_from_cam[:3, 3])
        for t, f in zip(true["T_world_from_cam"], scene.frames, strict=True)
    ]
    assert drift[0] == 0 and drift[-1] > 0
    first = int(scene.truth["first_frame"].max())
    added_id = int(scene.truth.loc[scene.truth["first_frame"].idxmax(), "object_id"])
    assert 0 < first < 12
    mesh_ids = set(np.unique(scene.mesh.instance_id)) - {-1}
    assert added_id not in mesh_ids  # the prior map predates the added object
    tracks = pd.read_parquet(out / "truth" / "tracks.parquet")
    assert len(tracks) == 12 * config.n_people


def test_harbour_tracks_lidar_and_timeline(tmp_path):
    import pandas as pd

    from workbench.dataio.lidar import read_scan, read_scan_index
    from workbench.structs import Box3D

    config = harbour.PRESETS["tiny"]
    out = harbour.main(config, tmp_path / "hb")
    scene = read_scene(out)
    tracks = pd.read_parquet(out / "truth" / "tracks.parquet")
    _, _, objects = harbour.build_scene(config)
    assert len(objects) == config.n_ships + config.n_small_craft  # all found clear tracks
    assert len(tracks) == config.n_frames * len(objects)
    index = read_scan_index(out)
    assert index["frame_id"].tolist() == [f.frame_id for f in scene.frames]
    assert index["timestamp"].tolist() == [f.timestamp for f in scene.frames]  # one timeline
    meshes = {obj.instance_id: (obj, track) for obj, track, _ in objects}
    hits = 0
    for row in index.itertuples(index=False):
        scan = read_scan(out, row._asdict())
        world = scan.points_world()
        boxes = tracks[tracks["frame_id"] == row.frame_id].set_index("object_id")
        for object_id in set(np.unique(scan.truth_instance)) & set(boxes.index):
            b = boxes.loc[object_id]
            box = Box3D.from_upright([b.cx, b.cy, b.cz], [b.sx, b.sy, b.sz], b.yaw)
            local = (world[scan.truth_instance == object_id] - box.center) @ box.R
            assert np.all(np.abs(local) <= box.size / 2 + 5 * config.lidar_range_std + 1e-3)
            hits += 1
        # The box is tight around the posed mesh (exact truth).
        for object_id, (obj, track) in meshes.items():
            x, y, heading = track.pose(row.timestamp)
            b = boxes.loc[object_id]
            assert np.isclose(b.yaw, heading) and np.isclose(b.cz - b.sz / 2, 0.0, atol=1e-9)
            c, s = np.cos(heading), np.sin(heading)
            world = obj.vertices @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + [x, y, 0]
            box = Box3D.from_upright([b.cx, b.cy, b.cz], [b.sx, b.sy, b.sz], b.yaw)
            local = (world - box.center) @ box.R
            np.testing.assert_allclose(np.abs(local).max(axis=0), box.size / 2, atol=1e-6)
        assert (scan.truth_instance < 0).mean() < 0.2  # the sea returns little
    assert hits > 0
