"""Metashape cameras.xml (dataio.metashape): a recipe scene's cameras written and read back
within 1e-9, Metashape's camera model against OpenCV's projection of the same points (the
swapped tangential terms, the principal point's offset from the image centre, B1), the
chunk transform, disabled and unaligned cameras left out with their reason, and what the
workbench's model cannot hold refused by name; the import and export commands.

Cost: about 2 s on one test worker."""

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

import data_recipes
from workbench.camera import project
from workbench.cli import main
from workbench.dataio.errors import DataFormatError
from workbench.dataio.metashape import metashape_cameras_text, read_metashape_cameras
from workbench.dataio.scene_folder import read_scene
from workbench.structs import Camera, Distortion, Intrinsics

SENSOR = """<sensor id="0" label="cam" type="frame"><resolution width="640" height="480"/>
<calibration type="frame" class="adjusted"><resolution width="640" height="480"/>
<f>500.0</f><cx>3.5</cx><cy>-2.25</cy><b1>1.5</b1>{extra}<k1>-0.1</k1><k2>0.02</k2><k3>0.001</k3>
<p1>0.0012</p1><p2>-0.0007</p2></calibration></sensor>"""


def _xml(extra="", cameras=None, chunk_transform=""):
    pose = "1 0 0 0.5 0 1 0 -0.25 0 0 1 2 0 0 0 1"
    cameras = (
        cameras or f'<camera id="0" sensor_id="0" label="a"><transform>{pose}</transform></camera>'
    )
    return (f'<?xml version="1.0"?><document version="1.5.0"><chunk><sensors>{SENSOR.format(extra=extra)}'
            f"</sensors><cameras>{cameras}</cameras>{chunk_transform}</chunk></document>")  # fmt: skip


def test_metashapes_model_is_opencvs_with_the_names_swapped(tmp_path):
    path = tmp_path / "cameras.xml"
    path.write_text(_xml())
    (frame,) = read_metashape_cameras(path).frames
    K, d = frame.camera.intrinsics, frame.camera.distortion
    assert (K.fx, K.fy, K.cx, K.cy) == (501.5, 500.0, 320 + 3.5 - 0.5, 240 - 2.25 - 0.5)
    assert (d.p1, d.p2) == (-0.0007, 0.0012)  # OpenCV's p1 is Metashape's P2
    # Metashape's formula, written out, against the workbench's (OpenCV's) projection.
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-0.8, 0.8, 50), rng.uniform(-0.6, 0.6, 50), rng.uniform(1.5, 4, 50)])  # fmt: skip
    x, y = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    r2 = x**2 + y**2
    radial = 1 - 0.1 * r2 + 0.02 * r2**2 + 0.001 * r2**3
    P1, P2 = 0.0012, -0.0007
    xd = x * radial + P1 * (r2 + 2 * x**2) + 2 * P2 * x * y
    yd = y * radial + P2 * (r2 + 2 * y**2) + 2 * P1 * x * y
    u = 640 * 0.5 + 3.5 + xd * (500 + 1.5) - 0.5  # Metashape's corner origin to pixel centres
    v = 480 * 0.5 - 2.25 + yd * 500 - 0.5
    camera = Camera(K, d, np.eye(4))
    uv, _ = project(camera, X)
    np.testing.assert_allclose(uv, np.column_stack([u, v]), atol=1e-9)
    matrix = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1]])
    cv, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), matrix, np.array([d.k1, d.k2, d.p1, d.p2, d.k3]))  # fmt: skip
    np.testing.assert_allclose(cv.reshape(-1, 2), uv, atol=1e-9)


def test_the_chunk_transform_and_left_out_cameras(tmp_path):
    c, s = math.cos(0.3), math.sin(0.3)
    rotation = f"{c} {-s} 0 {s} {c} 0 0 0 1"
    chunk = f"<transform><rotation>{rotation}</rotation><translation>1 2 3</translation><scale>2.5</scale></transform>"  # fmt: skip
    pose = "1 0 0 0.5 0 1 0 -0.25 0 0 1 2 0 0 0 1"
    cameras = (f'<camera id="0" sensor_id="0" label="a"><transform>{pose}</transform></camera>'
               '<camera id="1" sensor_id="0" label="b"/>'
               f'<camera id="2" sensor_id="0" label="c" enabled="false"><transform>{pose}</transform></camera>')  # fmt: skip
    path = tmp_path / "cameras.xml"
    path.write_text(_xml(cameras=cameras, chunk_transform=chunk))
    result = read_metashape_cameras(path)
    assert result.skipped == (("b", "not aligned (no transform)"), ("c", "disabled in Metashape"))
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    T = result.frames[0].camera.T_world_from_cam
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], 2.5 * R @ [0.5, -0.25, 2] + [1, 2, 3], atol=1e-12)


@pytest.mark.parametrize(
    ("extra", "key"),
    [
        ("<k4>0.001</k4>", "sensor 0.k4"),
        ("<b2>0.3</b2>", "sensor 0.b2"),
        ("<p3>0.1</p3>", "sensor 0.p3"),
    ],
)
def test_what_the_model_cannot_hold_is_refused_by_name(tmp_path, extra, key):
    path = tmp_path / "cameras.xml"
    path.write_text(_xml(extra=extra))
    with pytest.raises(DataFormatError, match="cannot hold it") as error:
        read_metashape_cameras(path)
    assert "cameras.xml" in str(error.value) and f"[{key}]" in str(error.value)


def test_bad_files_are_named(tmp_path):
    path = tmp_path / "cameras.xml"
    path.write_text(_xml().replace("0 0 1 2 0 0 0 1", "0 0 1 2 0 0 0"))
    with pytest.raises(
        DataFormatError, match=r"\[camera a.transform\]: expected 16 finite numbers"
    ):
        read_metashape_cameras(path)
    path.write_text('<!DOCTYPE x [<!ENTITY a "aaaa">]>' + _xml())
    with pytest.raises(DataFormatError, match="entities"):
        read_metashape_cameras(path)
    path.write_text("<document>")
    with pytest.raises(DataFormatError, match="not XML"):
        read_metashape_cameras(path)
    path.write_text(_xml())
    with pytest.raises(DataFormatError, match=r"no image 'a'"):
        read_metashape_cameras(path, images=tmp_path)


def test_a_recipe_scene_round_trips_through_cameras_xml(tmp_path):
    folder = data_recipes.run("indoor_rooms", tmp_path / "room", preset="tiny", seed=0, progress=False)  # fmt: skip
    scene = read_scene(folder, load_mesh=False)
    xml = tmp_path / "cameras.xml"
    assert main(["export", "metashape", str(folder), "--out", str(xml), "--quiet"]) == 0
    assert (
        main(["export", "metashape", str(folder), "--out", str(xml), "--quiet"]) == 0
    )  # its own file
    photos = folder / Path(scene.frames[0].color_path).parent  # Metashape labels are file names
    back = read_metashape_cameras(xml, images=photos)
    assert len(back.frames) == len([f for f in scene.frames if f.valid])
    valid = [f for f in scene.frames if f.valid]
    for before, after in zip(valid, back.frames, strict=True):
        np.testing.assert_allclose(after.camera.T_world_from_cam, before.camera.T_world_from_cam, atol=1e-9)  # fmt: skip
        a, b = after.camera.intrinsics, before.camera.intrinsics
        np.testing.assert_allclose([a.fx, a.fy, a.cx, a.cy], [b.fx, b.fy, b.cx, b.cy], atol=1e-9)
        assert (a.width, a.height) == (b.width, b.height)
        assert after.camera.distortion == before.camera.distortion
        assert after.color_path == Path(before.color_path).name
    # And the import command builds a scene folder of it, with the mesh exported beside it.
    out = tmp_path / "imported"
    code = main(["import", "metashape", str(xml), "--images", str(photos), "--mesh-file", str(folder / "mesh.ply"), "--out", str(out), "--quiet"])  # fmt: skip
    assert code == 0
    imported = read_scene(out)
    assert len(imported.frames) == len(valid) and len(imported.mesh.faces) > 0
    # A file the workbench did not write is never replaced.
    foreign = tmp_path / "mine.xml"
    foreign.write_text("<document/>")
    assert main(["export", "metashape", str(folder), "--out", str(foreign), "--quiet"]) == 2
    assert foreign.read_text() == "<document/>"
    assert (
        main(["import", "metashape", str(xml), "--out", str(tmp_path / "x"), "--quiet"]) == 2
    )  # no --images


def test_an_obj_mesh_and_a_wrong_suffix(tmp_path):
    from workbench.dataio.metashape import read_mesh_file

    obj = tmp_path / "model.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n")
    mesh = read_mesh_file(obj)
    assert mesh.vertices.shape == (4, 3) and mesh.faces.tolist() == [[0, 1, 2], [0, 1, 3]]
    with pytest.raises(DataFormatError, match="must be .ply or .obj"):
        read_mesh_file(tmp_path / "model.stl")


def test_text_is_xml_with_the_marker():
    from workbench.dataio.metashape import WRITTEN_BY

    K = Intrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
    from workbench.structs import Frame, Scene

    scene = Scene("s", None, (Frame(0, Camera(K, Distortion(), np.eye(4)), 0.0, "images/a.png"),))
    text = metashape_cameras_text(scene)
    assert (
        text.startswith("<?xml") and f"written_by: {WRITTEN_BY}" in text and 'label="a.png"' in text
    )


def test_face_labels_come_with_the_mesh_and_drive_faces_cc(tmp_path, capsys):
    from workbench.dataio.scene_folder import read_face_labels

    folder = data_recipes.run("reef_survey", tmp_path / "reef", preset="tiny", progress=False)
    reef = read_scene(folder)
    truth_ids = read_face_labels(reef)
    xml = tmp_path / "cameras.xml"
    assert main(["export", "metashape", str(folder), "--out", str(xml), "--quiet"]) == 0
    labels = tmp_path / "faces.txt"
    names = [reef.classes[k] if k >= 0 else "-" for k in truth_ids]
    labels.write_text("class\n" + "\n".join(names) + "\n")
    photos = folder / Path(reef.frames[0].color_path).parent
    out = tmp_path / "imported"
    args = ["import", "metashape", str(xml), "--images", str(photos), "--mesh-file", str(folder / "mesh.ply")]  # fmt: skip
    assert main([*args, "--face-labels", str(labels), "--out", str(out), "--quiet"]) == 0
    imported = read_scene(out)
    ids = read_face_labels(imported)
    back = np.array([imported.classes[k] if k >= 0 else "-" for k in ids])
    np.testing.assert_array_equal(back, names)
    assert set(imported.classes) <= set(reef.classes)
    # The labels drive the class methods on the imported scene (no instance masks: no truth).
    detections = tmp_path / "det.json"
    detections.write_text('[{"image_id": 0, "category_id": 1, "bbox": [100, 80, 60, 50], "score": 0.9}]')  # fmt: skip
    bp = ["backproject", str(out), "--detections", str(detections), "--method", "faces_cc_whole"]
    assert main([*bp, "--out", str(tmp_path / "bp"), "--quiet"]) == 0
    # A file of the wrong length, or labels without the mesh, is refused by name.
    labels.write_text("class\nsea_rods\n")
    capsys.readouterr()
    assert main([*args, "--face-labels", str(labels), "--out", str(tmp_path / "x"), "--quiet"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "faces.txt" in err and f"1 labels for a mesh of {len(reef.mesh.faces)} faces" in err
    bare = ["import", "metashape", str(xml), "--images", str(photos), "--face-labels", str(labels)]
    assert main([*bare, "--out", str(tmp_path / "y"), "--quiet"]) == 2
    assert "need the mesh" in capsys.readouterr().err
