"""Owned, locked, atomic outputs: what a writer may replace, and what a killed or concurrent
run leaves behind.

Kills are simulated in a child process that patches one step of the commit to call
``os._exit`` (no finally blocks run, as with SIGKILL); no timing is involved.

Cost: under 1 s on one test worker.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from workbench.dataio import atomic
from workbench.dataio.atomic import (
    MARKER,
    atomic_directory,
    check_output_dir,
    check_output_file,
    is_recording,
    output_kind,
    output_lock,
    owned_file,
    recover,
    tidy,
)
from workbench.dataio.errors import OutputError

REPO = Path(__file__).resolve().parents[2]


def write_output(path: Path, kind: str, text: str) -> None:
    with atomic_directory(path, kind) as tmp:
        (tmp / "data.txt").write_text(text)


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# --------------------------------------------------------------------- ownership


def test_new_output_carries_the_marker_and_nothing_else_is_left(tmp_path):
    write_output(tmp_path / "out", "labels", "one")
    assert output_kind(tmp_path / "out") == "labels"
    assert listing(tmp_path) == ["out"]
    assert listing(tmp_path / "out") == [MARKER, "data.txt"]


def test_own_output_is_replaced(tmp_path):
    write_output(tmp_path / "out", "labels", "one")
    write_output(tmp_path / "out", "labels", "two")
    assert (tmp_path / "out" / "data.txt").read_text() == "two"
    assert listing(tmp_path) == ["out"]


def test_empty_folder_is_accepted(tmp_path):
    (tmp_path / "out").mkdir()
    write_output(tmp_path / "out", "scene", "x")
    assert output_kind(tmp_path / "out") == "scene"


def test_users_folder_is_refused_and_kept(tmp_path):
    user = tmp_path / "thesis"
    user.mkdir()
    (user / "chapter1.tex").write_text("years of work")
    with pytest.raises(
        OutputError, match="thesis: --out exists and was not written by the workbench"
    ):
        write_output(user, "labels", "x")
    assert (user / "chapter1.tex").read_text() == "years of work"
    assert listing(tmp_path) == ["thesis"]


def test_output_of_another_kind_is_refused(tmp_path):
    write_output(tmp_path / "scene", "scene", "mesh")
    with pytest.raises(OutputError, match="is a scene folder, not a back-projection output"):
        write_output(tmp_path / "scene", "backprojection", "x")
    assert (tmp_path / "scene" / "data.txt").read_text() == "mesh"


def test_file_and_symlink_targets_are_refused(tmp_path):
    (tmp_path / "file").write_text("keep")
    with pytest.raises(OutputError, match="exists and is not a folder"):
        write_output(tmp_path / "file", "scene", "x")
    write_output(tmp_path / "real", "scene", "x")
    os.symlink(tmp_path / "real", tmp_path / "link")
    with pytest.raises(OutputError, match="is a symbolic link"):
        write_output(tmp_path / "link", "scene", "y")
    assert (tmp_path / "file").read_text() == "keep"


def test_forged_marker_of_unknown_kind_is_not_ours(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / MARKER).write_text('{"format": "workbench-output", "kind": "everything"}')
    (folder / "user.txt").write_text("mine")
    assert output_kind(folder) is None
    with pytest.raises(OutputError, match="not written by the workbench"):
        write_output(folder, "labels", "x")


@pytest.mark.parametrize(
    "relation, message",
    [
        ("same", "is an input of this run"),
        ("parent", "contains an input of this run"),
        ("child", "lies inside an input of this run"),
    ],
)
def test_outputs_touching_an_input_are_refused(tmp_path, relation, message):
    scene = tmp_path / "data" / "scene"
    write_output(scene, "scene", "input")
    out = {"same": scene, "parent": tmp_path / "data", "child": scene / "bp"}[relation]
    with pytest.raises(OutputError, match=message):
        check_output_dir(out, "backprojection", [scene])
    assert (scene / "data.txt").read_text() == "input"


def test_output_files_replace_only_what_they_recognise(tmp_path):
    target = tmp_path / "run.rrd"
    target.write_text("notes")
    with pytest.raises(OutputError, match="is not a rerun recording the workbench wrote"):
        check_output_file(target, (), is_recording, "--record", "rerun recording")
    target.write_bytes(b"RRF2" + b"\0" * 12)
    with owned_file(target, (), is_recording, "--record", "rerun recording") as tmp:
        tmp.write_bytes(b"RRF2new")
    assert target.read_bytes() == b"RRF2new"
    with pytest.raises(OutputError, match="is or lies inside an input"):
        check_output_file(tmp_path / "in.json", [tmp_path / "in.json"])
    assert listing(tmp_path) == ["run.rrd"]


# --------------------------------------------------------------------- locking


def test_second_writer_fails_with_a_clear_message(tmp_path):
    write_output(tmp_path / "out", "labels", "old")
    with output_lock(tmp_path / "out"):
        with pytest.raises(
            OutputError, match=r"another workbench run is writing this output \(pid"
        ):
            write_output(tmp_path / "out", "labels", "new")
    assert (tmp_path / "out" / "data.txt").read_text() == "old"
    assert listing(tmp_path) == ["out"]  # the lock file goes with its holder
    write_output(tmp_path / "out", "labels", "new")
    assert (tmp_path / "out" / "data.txt").read_text() == "new"


def test_lock_held_by_another_process_is_refused_and_released_when_it_dies(tmp_path):
    target = tmp_path / "out"
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(f"""
            import sys, time
            from workbench.dataio.atomic import output_lock
            with output_lock({str(target)!r}):
                print("locked", flush=True)
                sys.stdin.read()
        """)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(OutputError, match=f"pid {holder.pid}"):
            write_output(target, "labels", "x")
    finally:
        holder.kill()  # SIGKILL: no clean-up runs, the kernel drops the lock
        holder.wait()
    write_output(target, "labels", "after")
    assert (target / "data.txt").read_text() == "after"


# --------------------------------------------------------------------- kills and recovery


def run_killed(target: Path, patch: str) -> None:
    """Write ``target`` in a child whose ``patch`` makes it exit hard part-way."""
    code = "\n".join(
        [
            "import os",
            "from pathlib import Path",
            "from workbench.dataio import atomic",
            patch,
            f"with atomic.atomic_directory(Path({str(target)!r}), 'labels') as tmp:",
            "    (tmp / 'data.txt').write_text('new')",
        ]
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 17, result.stderr


KILLS = {
    "while writing": "atomic.commit_directory = lambda tmp, target: os._exit(17)",
    "after the exchange": "atomic.shutil.rmtree = lambda *a, **k: os._exit(17)",
    "between the two renames": textwrap.dedent("""
        atomic._exchange = lambda a, b: False
        calls = []
        real_rename = os.rename
        def rename(a, b):
            calls.append(a)
            if len(calls) == 2:
                os._exit(17)
            real_rename(a, b)
        atomic.os.rename = rename
    """),
}


@pytest.mark.parametrize("when", sorted(KILLS))
def test_killed_commit_leaves_a_complete_output_and_the_next_run_cleans_up(tmp_path, when):
    target = tmp_path / "out"
    write_output(target, "labels", "old")
    run_killed(target, KILLS[when])
    left = listing(tmp_path)
    if when == "between the two renames":
        # The only window of the fallback: the old output sits beside its name.
        assert "out" not in left and any(".out.old-" in n for n in left)
        done = recover(target)  # what the next run does first, under the lock
        assert [line.split()[0] for line in done] == ["restored", "removed"]
        assert (target / "data.txt").read_text() == "old"
    else:
        expected = "new" if when == "after the exchange" else "old"
        assert (target / "data.txt").read_text() == expected
        assert any(n.startswith(".out.tmp-") for n in left)  # left by the killed run
        with pytest.warns(UserWarning, match="left by a killed run"):
            write_output(target, "labels", "next")
    write_output(target, "labels", "next")
    assert (target / "data.txt").read_text() == "next"
    assert listing(tmp_path) == ["out"]


def test_the_next_run_of_any_kind_removes_what_a_killed_run_left(tmp_path):
    target = tmp_path / "out"
    write_output(target, "labels", "old")
    run_killed(target, KILLS["while writing"])
    (tmp_path / ".out.lock").write_text("99999999\n")  # the killed writer's lock file
    assert any(n.startswith(".out.tmp-") for n in listing(tmp_path))
    # A run that only checks its output (a labels run that skips an unchanged scene) tidies.
    with pytest.warns(UserWarning, match="left by a killed run"):
        check_output_dir(target, "labels")
    assert listing(tmp_path) == ["out"] and (target / "data.txt").read_text() == "old"
    # While a live run holds the output, its temporaries are its own: nothing is touched.
    with atomic.atomic_directory(target, "labels") as tmp:
        (tmp / "data.txt").write_text("live")
        assert tidy(target) == [] and tmp.exists()


def test_exchange_keeps_the_target_in_place_at_every_instant(tmp_path, monkeypatch):
    """With RENAME_EXCHANGE there is no instant without an output: the old one is removed
    only after the new one is in place."""
    target = tmp_path / "out"
    write_output(target, "labels", "old")
    seen = []
    real_rmtree = atomic.shutil.rmtree

    def rmtree(path, *args, **kwargs):
        seen.append((target / "data.txt").read_text())
        real_rmtree(path, *args, **kwargs)

    monkeypatch.setattr(atomic.shutil, "rmtree", rmtree)
    write_output(target, "labels", "new")
    assert seen == ["new"]


def test_recover_leaves_foreign_lookalikes_alone(tmp_path):
    write_output(tmp_path / "out", "labels", "x")
    foreign = tmp_path / ".out.tmp-1-deadbeef"
    foreign.mkdir()
    (foreign / "user.txt").write_text("not ours: no marker")
    recover(tmp_path / "out")
    assert (foreign / "user.txt").exists()


def test_fallback_without_exchange_replaces_and_leaves_nothing(tmp_path, monkeypatch):
    """File systems without RENAME_EXCHANGE: two renames, same result."""
    monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)
    write_output(tmp_path / "out", "labels", "old")
    write_output(tmp_path / "out", "labels", "new")
    assert (tmp_path / "out" / "data.txt").read_text() == "new"
    assert listing(tmp_path) == ["out"]
