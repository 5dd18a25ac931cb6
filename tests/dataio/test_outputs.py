"""The workflows' output folders (``dataio.outputs``): round trips, refusals of folders of
another kind or not ours, and unknown table names.

Cost: under 1 s on one test worker."""

import pandas as pd
import pytest

from workbench.dataio.backprojection import write_backprojection
from workbench.dataio.errors import DataFormatError
from workbench.dataio.outputs import (
    OUTPUT_TABLES,
    read_mono3d,
    read_output_folder,
    read_worksite,
    write_mono3d,
    write_output_folder,
    write_worksite,
)


def table(n=3):
    return pd.DataFrame({"frame_id": range(n), "value": [0.5 * k for k in range(n)]})


@pytest.mark.parametrize("kind", sorted(OUTPUT_TABLES))
def test_every_kind_round_trips(tmp_path, kind):
    tables = {name: table(k + 1) for k, name in enumerate(OUTPUT_TABLES[kind])}
    summary = {"n": 3, "path": tmp_path}  # paths are written as text
    write_output_folder(tmp_path / "out", kind, tables, summary)
    back = read_output_folder(tmp_path / "out", kind)
    assert back.kind == kind and set(back.tables) == set(tables)
    for name, value in tables.items():
        pd.testing.assert_frame_equal(back.tables[name], value)
    assert back.summary == {"n": 3, "path": str(tmp_path)}


def test_a_missing_table_is_left_out(tmp_path):
    write_mono3d(tmp_path / "out", {"boxes": table(), "states": table(), "evaluation": None}, {})
    assert set(read_mono3d(tmp_path / "out").tables) == {"boxes", "states"}


def test_readers_refuse_other_folders(tmp_path):
    write_worksite(tmp_path / "ws", {"model": table()}, {})
    with pytest.raises(DataFormatError, match="a worksite output, expected a mono3d output"):
        read_mono3d(tmp_path / "ws")
    write_backprojection(tmp_path / "bp", pd.DataFrame({"faces": []}), table(), {})
    with pytest.raises(DataFormatError, match="a backprojection output, expected a worksite"):
        read_worksite(tmp_path / "bp")
    (tmp_path / "plain").mkdir()
    with pytest.raises(DataFormatError, match="not a workbench output"):
        read_worksite(tmp_path / "plain")


def test_unknown_table_names_and_foreign_folders_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"no tables named \['nope'\]"):
        write_worksite(tmp_path / "out", {"nope": table()}, {})
    assert not (tmp_path / "out").exists()
    (tmp_path / "theirs").mkdir()
    (tmp_path / "theirs" / "notes.txt").write_text("keep me")
    with pytest.raises(Exception, match="theirs"):
        write_worksite(tmp_path / "theirs", {"model": table()}, {})
    assert (tmp_path / "theirs" / "notes.txt").read_text() == "keep me"
