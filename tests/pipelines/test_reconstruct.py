"""Reconstruction of a generated reef against its truth (poses and mesh), then the
back-projection stage on the reconstructed scene; bad inputs end in one line.

Cost: about 1 s on one test worker."""

import json

import numpy as np
import pandas as pd
import pytest

from data_recipes import reef_survey
from workbench.cli import main
from workbench.dataio.camera_file import camera_json_text
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.reconstruction import read_reconstruction, write_reconstruction
from workbench.dataio.scene_folder import read_scene
from workbench.dataio.summary_json import json_ready
from workbench.detect.oracle import NoisyOracle
from workbench.evaluate.poses import (
    aligned_pose_errors,
    apply_similarity,
    relative_camera_pose,
    relative_pose_error,
    surface_distances,
)
from workbench.image_boxes import boxes_to_coco
from workbench.pipelines import backprojection as bp
from workbench.pipelines.reconstruct import ReconstructConfig, reconstruct
from workbench.transforms import transform_points


@pytest.fixture(scope="module")
def reef(tmp_path_factory):
    folder = tmp_path_factory.mktemp("reef") / "scene"
    config = reef_survey.PRESETS["tiny"]
    reef_survey.main(type(config)(**{**config.__dict__, "progress": False}), folder)
    return read_scene(folder)


def images_of(scene, ids):
    return [frame_image_path(scene, scene.frame(i), "color") for i in ids]


def test_two_views_half_a_metre_apart_in_metres(reef, tmp_path):
    # frames 0 and 4: the left camera 0.5 m apart along the survey line (the stereo pair's
    # 0.12 m at 2.2 m altitude is too short a baseline for two views alone: README)
    camera = reef.frame(0).camera
    result, images = reconstruct(images_of(reef, [0, 4]), camera, ReconstructConfig(baseline=0.5))
    truth = relative_camera_pose(
        reef.frame(0).camera.T_world_from_cam, reef.frame(4).camera.T_world_from_cam
    )
    estimated = relative_camera_pose(*(f.camera.T_world_from_cam for f in result.scene.frames))
    rotation, direction = relative_pose_error(estimated, truth)
    assert rotation < 1.0 and direction < 2.0
    assert np.linalg.norm(estimated[:3, 3]) == pytest.approx(0.5)
    assert result.report["scale"] == "metres (baseline 0.5 m)"
    # the surface, placed by the true first camera, lies on the true seabed and corals
    world = transform_points(reef.frame(0).camera.T_world_from_cam, result.scene.mesh.vertices)
    distances = surface_distances(world, reef.mesh.vertices, reef.mesh.faces)
    assert np.median(distances) < 0.05
    out = write_reconstruction(
        tmp_path / "recon", result.scene, images, result.points, result.images, result.report
    )
    back = read_reconstruction(out)
    assert back.report == json_ready(result.report) and len(back.images) == 2
    scene = read_scene(out)
    assert [f.frame_id for f in scene.frames] == [0, 1] and scene.mesh.n_faces > 50
    points = pd.read_parquet(out / "reconstruction" / "points.parquet")
    assert set(points["reason"]) <= {"", "behind camera", "reprojection", "isolated"}


def test_many_views_against_the_true_poses_and_mesh(reef, capsys):
    camera = reef.frame(0).camera
    ids = [0, 2, 4, 6]  # the left camera along the line
    result, _ = reconstruct(
        images_of(reef, ids), camera, ReconstructConfig(backend="pycolmap"), bars=True
    )
    assert len(result.scene.frames) == 4 and not result.report["unregistered"]
    # The mapping's bar counted every registered image as it went.
    assert "images registered: 100%" in capsys.readouterr().err
    estimated = np.array([f.camera.T_world_from_cam for f in result.scene.frames])
    truth = np.array(
        [reef.frame(ids[f.frame_id]).camera.T_world_from_cam for f in result.scene.frames]
    )
    errors = aligned_pose_errors(estimated, truth)
    size = np.linalg.norm(np.ptp(truth[:, :3, 3], axis=0))
    assert np.median(errors["position"]) < 0.01 * size
    assert np.median(errors["rotation_deg"]) < 1.0
    world = apply_similarity(errors["S"], result.scene.mesh.vertices)
    assert np.median(surface_distances(world, reef.mesh.vertices, reef.mesh.faces)) < 0.03


def test_backprojection_runs_on_the_reconstructed_scene(reef, tmp_path, capsys):
    camera_file = tmp_path / "camera.json"
    camera_file.write_text(camera_json_text(reef.frame(0).camera))
    recon = tmp_path / "recon"
    ids = [0, 4]
    code = main(["reconstruct", *map(str, images_of(reef, ids)), "--camera", str(camera_file),
                 "--baseline", "0.5", "--classes", *reef.classes, "--out", str(recon), "--quiet"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    # perfect detections on the two source frames, renumbered as the reconstruction's frames
    detections = NoisyOracle("perfect")(reef, bp.truth_boxes(reef))
    detections = detections[detections["frame_id"].isin(ids)]
    xywh = boxes_to_coco(detections[["x1", "y1", "x2", "y2"]].to_numpy())
    category = {name: k + 1 for k, name in enumerate(reef.classes)}
    results = [
        {
            "image_id": ids.index(int(f)),
            "category_id": category[c],
            "bbox": [float(v) for v in box],
            "score": 1.0,
        }
        for f, c, box in zip(detections["frame_id"], detections["class"], xywh, strict=True)
    ]
    results_file = tmp_path / "detections.json"
    results_file.write_text(json.dumps(results))
    out = tmp_path / "bp"
    # the default (faces_cc_whole) follows the mesh's classes, which a reconstruction has
    # not: refused, by name; the paper's first refinement needs none
    code = main(["backproject", str(recon), "--detections", str(results_file), "--out", str(out)])
    assert code == 2 and "the mesh has no classes" in capsys.readouterr().err
    code = main(["backproject", str(recon), "--detections", str(results_file), "--method", "faces",
                 "--out", str(tmp_path / "faces"), "--quiet"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    code = main(["backproject", str(recon), "--detections", str(results_file), "--method", "dense",
                 "--out", str(out), "--quiet"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    objects = pd.read_parquet(out / "objects.parquet")
    assert len(objects)
    # each merged box, placed by the true first camera, sits on a true object of its class:
    # its centre inside that object's bounding sphere
    centres = transform_points(
        reef.frame(0).camera.T_world_from_cam, objects[["cx", "cy", "cz"]].to_numpy()
    )
    for centre, name in zip(centres, objects["class"], strict=True):
        same = reef.truth[reef.truth["class"] == name]
        distance = np.linalg.norm(same[["cx", "cy", "cz"]].to_numpy() - centre, axis=1)
        radius = np.linalg.norm(same[["sx", "sy", "sz"]].to_numpy(), axis=1) / 2
        assert np.any(distance < radius), name


def test_bad_inputs_end_in_one_line(reef, tmp_path, capsys):
    camera_file = tmp_path / "camera.json"
    camera_file.write_text(camera_json_text(reef.frame(0).camera))
    three = [str(p) for p in images_of(reef, [0, 2, 4])]
    cases = [
        (three, "two_view backend takes exactly two images, got 3"),
        ([three[0], three[0]], "the same image is given twice"),
        ([three[0], str(tmp_path / "missing.png")], "missing.png: image not found"),
    ]
    for images, message in cases:
        code = main(
            ["reconstruct", *images, "--camera", str(camera_file), "--out", str(tmp_path / "o")]
        )
        err = capsys.readouterr().err
        assert code == 2 and message in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
    small = tmp_path / "small.json"
    small.write_text(camera_json_text(type(reef.frame(0).camera)(
        type(reef.frame(0).camera.intrinsics)(100, 100, 50, 50, 100, 100))))  # fmt: skip
    code = main(["reconstruct", *three[:2], "--camera", str(small), "--out", str(tmp_path / "o")])
    assert code == 2 and "image is 320x240, the camera 100x100" in capsys.readouterr().err


def test_the_table_i_rows_and_the_pictures_of_a_pair(reef):
    from workbench.dataio.images import read_color
    from workbench.sfm.compare import TABLE_COLUMNS, compare_settings, filter_settings
    from workbench.sfm.plots import draw_matches, filter_panels
    from workbench.sfm.two_view import TwoViewConfig, reconstruct_two_view

    camera = reef.frame(0).camera
    a, b = (read_color(p) for p in images_of(reef, [0, 4]))
    truth = relative_camera_pose(camera.T_world_from_cam, reef.frame(4).camera.T_world_from_cam)
    settings = filter_settings(TwoViewConfig())
    settings["no features"] = TwoViewConfig(fast_threshold=250)
    table = compare_settings(a, b, camera, camera, settings, truth)
    assert list(table.columns) == list(TABLE_COLUMNS) and len(table) == 5
    original = table.iloc[0]
    direct = reconstruct_two_view(a, b, camera, camera, settings["original"])
    assert (
        original["matched"] == direct.counts["matched"]
        and original["inliers"] == direct.counts["inliers"]
    )
    assert original["rotation_error_deg"] == pytest.approx(
        relative_pose_error(direct.T_cam2_from_cam1, truth)[0]
    )
    # the filters cost this small, faint frame most of its features
    assert table["features1"].iloc[1] < 0.5 * original["features1"]
    failed = table.iloc[4]
    assert "0 matches between 0 and 0 features" in failed["status"] and np.isnan(failed["inliers"])
    assert filter_panels(a, TwoViewConfig()).shape == (240, 4 * 320, 3)
    drawn = draw_matches(a, b, direct)
    assert drawn.shape == (240, 640, 3)
    assert (drawn != np.hstack([a, b])).any(axis=2).mean() > 0.01  # lines were drawn


def test_a_known_length_on_the_surface_gives_metres(reef):
    from workbench.sfm.meshing import surface_points

    camera = reef.frame(0).camera
    pixels = np.array([[70.0, 120.0], [250.0, 125.0]])
    truth_points = surface_points(reef.mesh, camera, pixels)
    metres = float(np.linalg.norm(truth_points[1] - truth_points[0]))
    config = ReconstructConfig(known_length=(*pixels.ravel(), metres))
    result, _ = reconstruct(images_of(reef, [0, 4]), camera, config)
    baseline = np.linalg.norm(result.scene.frames[1].camera.T_world_from_cam[:3, 3])
    assert baseline == pytest.approx(0.5, rel=0.05)  # the true distance between the cameras
    assert result.report["scale"].startswith("metres (known length")
    with pytest.raises(ValueError, match=r"pixel \(-500, 0\) is outside the 320x240 image"):
        reconstruct(
            images_of(reef, [0, 4]),
            camera,
            ReconstructConfig(known_length=(-500, 0, 250, 125, 1.0)),
        )
    with pytest.raises(ValueError, match="not both"):
        ReconstructConfig(baseline=1.0, known_length=(0, 0, 1, 1, 1.0))
