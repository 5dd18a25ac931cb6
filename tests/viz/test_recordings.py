"""Recordings are valid .rrd files: read back with rerun's own reader and checked.

Cost: about 4 s on one test worker."""

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

import data_recipes
from workbench.cli import main as cli
from workbench.dataio.scene_folder import read_scene

rr_chunk = pytest.importorskip("rerun.chunk")


def entity_rows(path, entity, column):
    """{frame: number of instances of `column`} logged at `entity`, over all chunks."""
    store = rr_chunk.RrdReader(str(path)).store()
    out = {}
    for chunk in store.stream().to_chunks():
        if chunk.entity_path != entity:
            continue
        table = pa.Table.from_batches([chunk.to_record_batch()])
        frames = (
            table.column("frame").to_pylist()
            if "frame" in table.column_names
            else [None] * table.num_rows
        )
        values = (
            table.column(column).to_pylist()
            if column in table.column_names
            else [None] * table.num_rows
        )
        for frame, value in zip(frames, values, strict=True):
            if column in table.column_names:
                out[frame] = len(value) if value is not None else 0
            else:
                out.setdefault(frame, 0)  # a Clear: nothing shown
    return out


def column_values(path, entity, column) -> list:
    """Every value of ``column`` logged at ``entity`` (flattened over rows)."""
    store = rr_chunk.RrdReader(str(path)).store()
    values = []
    for chunk in store.stream().to_chunks():
        if chunk.entity_path != entity:
            continue
        table = pa.Table.from_batches([chunk.to_record_batch()])
        if column in table.column_names:
            for value in table.column(column).to_pylist():
                values += value if isinstance(value, list) else [value]
    return values


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rec")
    scene_dir = data_recipes.run("indoor_rooms", tmp / "scene", preset="tiny", progress=False)
    record = tmp / "labels.rrd"
    # The thesis' yaw sweep (not the default calipers), whose table gets its own timeline.
    (tmp / "sweep.json").write_text('{"fit": {"method": "sweep"}}')
    assert (
        cli(
            [
                "labels",
                str(scene_dir),
                "--out",
                str(tmp / "labels"),
                "--config",
                str(tmp / "sweep.json"),
                "--quiet",
                "--record",
                str(record),
            ]
        )
        == 0
    )
    scene = read_scene(scene_dir)
    return scene, tmp / "labels" / scene.name, record


def test_label_recording_layout(labelled):
    scene, _, record = labelled
    schema = rr_chunk.RrdReader(str(record)).store().schema()
    paths = set(schema.entity_paths())
    for entity in ("/world/mesh/structure", "/world/mesh/objects", "/world/truth", "/world/camera",
                   "/world/camera/image", "/world/camera/image/rgb", "/world/camera/image/control_points",
                   "/world/camera/image/boxes/kept", "/world/labels/kept", "/counts/kept", "/about"):  # fmt: skip
        assert entity in paths, entity
    # Review recordings stay small: colour as JPEG, no depth or instance images.
    assert "/world/camera/image/depth" not in paths and "/world/camera/image/instance" not in paths
    media = column_values(record, "/world/camera/image/rgb", "EncodedImage:media_type")
    assert media and set(media) == {"image/jpeg"}
    about = " ".join(column_values(record, "/about", "TextDocument:text"))
    assert f"frames recorded: all {len(scene.frames)} frames" in about
    assert "vermillion" in about and "structure" in about
    timelines = {str(c) for c in schema.index_columns()}
    assert any("frame" in t for t in timelines) and any("sweep_offset_deg" in t for t in timelines)
    # Of the two timelines, the recording opens on the frames.
    from tests.viz.opening import check_opening, read_blueprint

    check_opening(read_blueprint(record), scene=scene)


def test_boxes_per_frame_equal_kept_labels(labelled):
    _, labels_dir, record = labelled
    frame_labels = pd.read_parquet(labels_dir / "frame_labels.parquet")
    kept = frame_labels.groupby("frame_id")["kept"].sum().to_dict()
    logged = entity_rows(record, "/world/camera/image/boxes/kept", "Boxes2D:half_sizes")
    assert set(logged) == set(kept)
    assert all(logged[f] == kept[f] for f in kept)
    points = entity_rows(record, "/world/camera/image/control_points", "Points2D:positions")
    assert all(points[f] == 9 * kept[f] for f in kept)
    counts = entity_rows(record, "/counts/kept", "Scalars:scalars")
    counts.pop(None)  # the series' static style (colour, name)
    assert len(counts) == len(kept)


def test_scene_recording_from_recipe(tmp_path):
    out = tmp_path / "scene"
    record = tmp_path / "scene.rrd"
    assert (
        cli(
            [
                "recipe",
                "reef_survey",
                "--preset",
                "tiny",
                "--out",
                str(out),
                "--quiet",
                "--record",
                str(record),
            ]
        )
        == 0
    )
    schema = rr_chunk.RrdReader(str(record)).store().schema()
    assert {"/world/mesh/objects", "/world/truth", "/world/camera/image/rgb", "/about"} <= set(
        schema.entity_paths()
    )
    cameras = entity_rows(record, "/world/camera", "Transform3D:translation")
    assert len(cameras) == len(read_scene(out).frames)
    from tests.viz.opening import check_opening, read_blueprint

    check_opening(read_blueprint(record), scene=read_scene(out))


def test_backprojection_recording(tmp_path):
    scene_dir = data_recipes.run("reef_survey", tmp_path / "reef", preset="tiny", progress=False)
    record = tmp_path / "bp.rrd"
    assert (
        cli(
            [
                "backproject",
                str(scene_dir),
                "--oracle",
                "perfect",
                "--out",
                str(tmp_path / "bp"),
                "--record",
                str(record),
            ]
        )
        == 0
    )
    paths = set(rr_chunk.RrdReader(str(record)).store().schema().entity_paths())
    for entity in ("/world/mesh/objects", "/world/truth", "/about", "/world/merged", "/world/rays", "/world/hits", "/world/view_boxes",
                   "/world/camera/image/detections", "/world/camera/image/reprojected",
                   "/world/segmentation/classes", "/world/segmentation/errors"):  # fmt: skip
        assert entity in paths, entity
    # The segmenter's labels and their errors, one triangle per labelled / wrong face.
    labels = np.load(scene_dir / "mesh_labels.npz")
    predicted, true = labels["face_class_id"], labels["face_class_id_true"]
    wrong = ((true >= 0) & (predicted != true)) | ((true < 0) & (predicted >= 0))
    for entity, n_faces in (("classes", (predicted >= 0).sum()), ("errors", wrong.sum())):
        rows = entity_rows(record, f"/world/segmentation/{entity}", "Mesh3D:vertex_positions")
        assert list(rows.values()) == [3 * n_faces], entity
    objects = pd.read_parquet(tmp_path / "bp" / "objects.parquet")
    merged = entity_rows(record, "/world/merged", "Boxes3D:half_sizes")
    assert list(merged.values()) == [len(objects)]
    # Every frame is recorded unless a step is asked for, and the recording says which.
    cameras = entity_rows(record, "/world/camera", "Transform3D:translation")
    scene = read_scene(scene_dir)
    assert len(cameras) == sum(f.valid for f in scene.frames)
    from tests.viz.opening import check_opening, read_blueprint

    check_opening(read_blueprint(record), scene=scene)
    about = " ".join(column_values(record, "/about", "TextDocument:text"))
    assert f"frames recorded: all {len(scene.frames)} frames" in about


def test_backprojection_recording_with_a_frame_step_says_so(tmp_path, capsys):
    scene_dir = data_recipes.run("reef_survey", tmp_path / "reef", preset="tiny", progress=False)
    record = tmp_path / "bp.rrd"
    args = ["backproject", str(scene_dir), "--oracle", "perfect", "--out", str(tmp_path / "bp")]
    assert cli([*args, "--record", str(record), "--record-frame-step", "3"]) == 0
    n = len(read_scene(scene_dir).frames)
    said = f"{len(range(0, n, 3))} of {n} frames (1 in 3)"
    assert said in capsys.readouterr().err
    assert said in " ".join(column_values(record, "/about", "TextDocument:text"))
    assert len(entity_rows(record, "/world/camera", "Transform3D:translation")) == len(
        range(0, n, 3)
    )


def test_reconstruction_recording(tmp_path):
    from workbench.dataio.frame_images import frame_image_path
    from workbench.pipelines.reconstruct import ReconstructConfig, reconstruct
    from workbench.viz.sfm import error_colors, record_reconstruction

    scene = read_scene(
        data_recipes.run("reef_survey", tmp_path / "reef", preset="tiny", progress=False)
    )
    paths = [frame_image_path(scene, scene.frame(i), "color") for i in (0, 4)]
    result, images = reconstruct(paths, scene.frame(0).camera, ReconstructConfig())
    record = record_reconstruction(result, images, tmp_path / "sfm.rrd")
    paths = set(rr_chunk.RrdReader(str(record)).store().schema().entity_paths())
    for entity in ("/about", "/world/mesh/structure", "/world/points/kept", "/world/camera/image/rgb",
                   "/world/cameras/000000", "/world/cameras/000001"):  # fmt: skip
        assert entity in paths, entity
    kept = result.points[result.points["reason"] == ""]
    colors = column_values(record, "/world/points/kept", "Points3D:colors")
    assert len(colors) == len(kept)
    from tests.viz.opening import check_opening, live_blueprint
    from workbench.viz.sfm import log_reconstruction

    check_opening(live_blueprint(lambda rec: log_reconstruction(rec, result, images), tmp_path / "live.rrd"))  # fmt: skip
    # the colour ramp: 0 px green, the scale and beyond orange
    np.testing.assert_array_equal(error_colors(np.array([0.0, 2.0, 9.0, np.nan])),
                                  [[0, 158, 115], [230, 159, 0], [230, 159, 0], [230, 159, 0]])  # fmt: skip
