"""What a live viewer opens on: the blueprint a stage's ``log_*`` sends (the notebooks'
embedded viewers get only that one, not the .rrd file's default blueprint), read back from
the stream. Used by the stage tests that have a stage result at hand."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa


def live_blueprint(log, path: Path) -> dict:
    """Run ``log(rec)`` on a stream saved to ``path`` with no default blueprint and read
    back what it sent: {"timeline": the time panel's timeline, "views": the view kinds,
    "eye": (position, look target) of the 3D view or None}; {} when it sent none."""
    import rerun as rr

    rec = rr.RecordingStream("workbench_live_check", send_properties=False)
    rec.save(str(path))
    try:
        log(rec)
    finally:
        rec.flush()
        rec.disconnect()
    return read_blueprint(path)


def read_blueprint(path: Path) -> dict:
    """The last blueprint an .rrd file holds, as ``live_blueprint`` returns it."""
    import rerun.chunk as rr_chunk

    reader = rr_chunk.RrdReader(str(path))
    if not reader.blueprints():
        return {}
    found = {"timeline": None, "views": set(), "eye": None}
    for chunk in reader.store(store=reader.blueprints()[-1]).stream().to_chunks():
        row = pa.Table.from_batches([chunk.to_record_batch()]).to_pylist()[-1]
        if chunk.entity_path == "/time_panel" and row.get("TimePanelBlueprint:timeline"):
            found["timeline"] = row["TimePanelBlueprint:timeline"][0]
        if "ViewBlueprint:class_identifier" in row:
            found["views"].add(row["ViewBlueprint:class_identifier"][0])
        if chunk.entity_path.endswith("/EyeControls3D"):
            position = np.array(row["EyeControls3D:position"][0], np.float64)
            target = np.array(row["EyeControls3D:look_target"][0], np.float64)
            found["eye"] = (position, target)
    return found


def check_opening(found: dict, views=("3D", "2D"), scene=None) -> None:
    """The live viewer got a blueprint on the ``frame`` timeline with ``views``; with a
    ``scene`` (mesh and truth), its 3D eye sees at least one object box unoccluded."""
    assert found, "the stage's log function sent no blueprint: the live viewer has no layout"
    assert found["timeline"] == "frame", found["timeline"]
    assert set(views) <= found["views"], found["views"]
    if scene is not None:
        from tests.viz.test_blueprints import _boxes_seen

        assert found["eye"] is not None, "the 3D view has no eye"
        assert _boxes_seen(scene, *found["eye"]), "the live 3D view opens on no object box"
