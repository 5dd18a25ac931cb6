"""The label pipeline's reasons, each with its value, occlusion measured both ways, and labels
against the generator's truth on clean and degraded scenes, with and without the floor.

Cost: about 2 s on one test worker."""

from dataclasses import replace

import numpy as np

from data_recipes import indoor_rooms
from data_recipes.common import box as box_mesh
from data_recipes.common import look_at, placed, scene_mesh
from workbench.box_table import boxes_from_table
from workbench.boxes import iou_3d
from workbench.dataio.scene_folder import read_scene
from workbench.labels.pipeline import LabelConfig, label_scene
from workbench.render import Renderer
from workbench.structs import Camera, Distortion, Frame, Intrinsics, Mesh, Scene

INTR = Intrinsics(300, 300, 159.5, 119.5, 320, 240)


def cube_scene(frames_poses, with_occluder=False):
    """A 1 m cube object (instance 0, class 'crate') on the origin, an optional wall in front."""
    parts = [(placed(box_mesh((1, 1, 1), 2), t=(0, 0, 0.5)), 0, 0)]
    if with_occluder:
        parts.append((placed(box_mesh((0.2, 3, 3), 1), t=(1.6, 0, 1.5)), 1, 1))
    vertices, faces, inst, cls, n = [], [], [], [], 0
    for (v, f), i, c in parts:
        vertices.append(v)
        faces.append(f + n)
        inst.append(np.full(len(v), i))
        cls.append(np.full(len(v), c))
        n += len(v)
    mesh = Mesh(
        np.vstack(vertices), np.vstack(faces), None, np.concatenate(inst), np.concatenate(cls)
    )
    frames = [
        Frame(i, Camera(INTR, Distortion(), T), valid=valid)
        for i, (T, valid) in enumerate(frames_poses)
    ]
    return Scene("cubes", mesh, tuple(frames), ("crate", "wall"))


def test_each_reason_with_its_value():
    eye = np.array([4.0, 0.0, 0.5])
    poses = [
        (look_at(eye, [0, 0, 0.5]), True),  # kept
        (look_at(eye, [8, 0, 0.5]), True),  # looking away: behind the camera
        (look_at(eye, [0, 2.8, 0.5]), True),  # centre outside the image
        (look_at(eye, [0, 1.8, 0.5]), True),  # centre in, corners out
        (np.full((4, 4), -np.inf), False),  # invalid pose
        (look_at([60.0, 0, 0.5], [0, 0, 0.5]), True),  # far away: too small
    ]
    result = label_scene(cube_scene(poses), LabelConfig(min_box_px=10))
    reasons = result.frame_labels.set_index("frame_id")["reason"].to_dict()
    assert reasons == {
        0: "kept",
        1: "behind_camera",
        2: "centre_outside",
        3: "corners_outside",
        4: "invalid_pose",
        5: "too_small",
    }
    rows = result.frame_labels.set_index("frame_id")
    assert rows.loc[1, "reason_value"] < 0  # centre z in the camera frame
    assert rows.loc[2, "reason_value"] > 0  # px outside
    assert rows.loc[3, "reason_value"] < 5  # corners inside
    assert rows.loc[5, "reason_value"] < 10  # the box's shorter side, px
    kept = rows.loc[0]
    assert kept.kept and kept.visible_fraction_depth > 0.99 and kept.visible_fraction_mask > 0.3
    assert kept.corners_in_image == 8


def test_occlusion_is_measured_both_ways():
    eye = np.array([4.0, 0.0, 0.5])
    scene = cube_scene([(look_at(eye, [0, 0, 0.5]), True)], with_occluder=True)
    # The wall stands between camera and cube, hiding it (the wall is instance 1).
    result = label_scene(scene, LabelConfig(size_ratio_range=(0.5, 2.0)))
    row = result.frame_labels.set_index("object_id").loc[0]
    assert row.reason == "occluded"
    assert row.visible_fraction_depth < 0.05 and row.visible_fraction_mask < 0.05
    assert row.reason_value > 0.95


def test_depth_estimate_matches_true_visible_fraction_on_clean_scene(tmp_path):
    base = indoor_rooms.PRESETS["tiny"]
    config = replace(base, degradations=base.degradations.off(), n_frames=6, progress=False)
    out = indoor_rooms.main(config, tmp_path / "clean")
    scene = read_scene(out)
    result = label_scene(
        scene, LabelConfig(max_occluded_fraction=1.0, size_ratio_range=(0.01, 100))
    )
    clean, _, _ = indoor_rooms.build_scene(config)
    errors_depth, errors_mask = [], []
    pad = 400
    for frame in scene.frames:
        K = frame.camera.intrinsics
        big = Intrinsics(K.fx, K.fy, K.cx + pad, K.cy + pad, K.width + 2 * pad, K.height + 2 * pad)
        full = Renderer(clean["vertices"], clean["faces"], clean["face_instance"]).render(
            Camera(big, Distortion(), frame.camera.T_world_from_cam), with_rgb=False
        )
        in_image = full.instance_id[pad : pad + K.height, pad : pad + K.width]
        for row in result.frame_labels[
            (result.frame_labels["frame_id"] == frame.frame_id)
            & result.frame_labels["visible_fraction_depth"].notna()
        ].itertuples():
            alone_faces = clean["faces"][clean["face_instance"] == row.object_id]
            alone = Renderer(clean["vertices"], alone_faces).render(
                Camera(big, Distortion(), frame.camera.T_world_from_cam), with_rgb=False
            )
            n_alone = (alone.face_id >= 0).sum()
            if n_alone < 50:
                continue
            truth = (in_image == row.object_id).sum() / n_alone
            errors_depth.append(abs(row.visible_fraction_depth - truth))
            errors_mask.append(abs(row.visible_fraction_mask - truth))
    assert len(errors_depth) >= 5
    assert max(errors_depth) < 0.05
    assert np.mean(errors_mask) > np.mean(errors_depth)  # the vertex test is the rougher one


def test_against_generator_truth_clean_and_degraded():
    """The default fit (calipers, floor-standing boxes extended to the floor) on the default
    room (seed 0), without and with the degradations, and without the floor extension."""
    base = indoor_rooms.PRESETS["default"]
    ious = {}
    for label, degradations, config in (
        ("clean", base.degradations.off(), LabelConfig()),
        ("degraded", base.degradations, LabelConfig()),
        ("degraded, no floor", base.degradations, LabelConfig(floor=None)),
        ("thin legs", base.degradations.only("thin_legs"), LabelConfig()),
    ):
        room = replace(base, degradations=degradations, n_frames=1, progress=False)
        clean, degraded, truth = indoor_rooms.build_scene(room)
        mesh = scene_mesh(degraded)
        scene = Scene("truth-check", mesh, (), indoor_rooms.CLASSES, "+z")
        result = label_scene(scene, config)
        ours = dict(zip(result.objects["object_id"], boxes_from_table(result.objects), strict=True))
        ious[label] = [
            iou_3d(ours[o], b)
            for o, b in zip(truth["object_id"], boxes_from_table(truth), strict=True)
        ]
    # Clean: the reconstruction is the generator's mesh, so calipers give the true box.
    assert min(ious["clean"]) > 0.999
    # All degradations on, boxes as fitted (README table: calipers median 0.68-0.77 over
    # seeds 0-4; the loss is mostly the legs' missing lower half, which shortens every box).
    assert 0.65 < np.median(ious["degraded, no floor"]) < 0.8
    # Down to the floor, the legs' loss is undone entirely, and most of the rest with it.
    assert min(ious["thin legs"]) > 0.99
    assert np.median(ious["degraded"]) > np.median(ious["degraded, no floor"]) + 0.08


def test_calipers_survive_missing_bottoms_and_uneven_density_pca_does_not():
    """Two rows of the README table, on seeds 0-1: where PCA's axis drifts, the exact
    minimum footprint stays on the true box."""
    from workbench.labels.fitting import FitConfig
    from workbench.labels.pipeline import extract_objects, fit_objects

    base = replace(indoor_rooms.PRESETS["default"], n_frames=1, progress=False)
    for name in ("uneven_density", "missing_bottoms"):
        per_method = {}
        for method in ("pca", "min_area"):
            values = []
            for seed in (0, 1):
                config = replace(base, seed=seed, degradations=base.degradations.only(name))
                _, degraded, truth = indoor_rooms.build_scene(config)
                mesh = scene_mesh(degraded)
                scene = Scene("t", mesh, (), indoor_rooms.CLASSES, "+z")
                objects = extract_objects(scene)
                fit_objects(objects, scene, LabelConfig(fit=FitConfig(method=method)))
                ours = {o.object_id: o.box for o in objects}
                values += [
                    iou_3d(ours[o], b)
                    for o, b in zip(truth["object_id"], boxes_from_table(truth), strict=True)
                ]
            per_method[method] = np.percentile(values, 10)
        assert per_method["min_area"] > 0.99
        assert per_method["pca"] <= per_method["min_area"]
        if name == "uneven_density":  # README table: PCA's 10th percentile 0.55 over 5 seeds
            assert per_method["pca"] < 0.9, per_method
