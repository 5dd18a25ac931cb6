"""Recordings are valid .rrd files: read back with rerun's own reader and checked."""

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


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rec")
    scene_dir = data_recipes.run("indoor_rooms", tmp / "scene", preset="tiny", progress=False)
    record = tmp / "labels.rrd"
    assert (
        cli(
            [
                "labels",
                str(scene_dir),
                "--out",
                str(tmp / "labels"),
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
    for entity in ("/world/mesh", "/world/camera", "/world/camera/image", "/world/camera/image/rgb", "/world/camera/image/depth",
                   "/world/camera/image/instance", "/world/camera/image/control_points", "/world/camera/image/boxes/kept",
                   "/world/labels/kept", "/counts/kept"):  # fmt: skip
        assert entity in paths, entity
    timelines = {str(c) for c in schema.index_columns()}
    assert any("frame" in t for t in timelines) and any("sweep_offset_deg" in t for t in timelines)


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
    assert {"/world/mesh", "/world/truth", "/world/camera/image/rgb"} <= set(schema.entity_paths())
    cameras = entity_rows(record, "/world/camera", "Transform3D:translation")
    assert len(cameras) == len(read_scene(out).frames)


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
    for entity in ("/world/mesh", "/world/merged", "/world/rays", "/world/hits", "/world/view_boxes",
                   "/world/camera/image/detections", "/world/camera/image/reprojected"):  # fmt: skip
        assert entity in paths, entity
    objects = pd.read_parquet(tmp_path / "bp" / "objects.parquet")
    merged = entity_rows(record, "/world/merged", "Boxes3D:half_sizes")
    assert list(merged.values()) == [len(objects)]
