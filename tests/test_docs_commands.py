"""The commands of the README and docs/ work as written (after `make setup` and the README's
`source .venv/bin/activate`): every one is extracted from the pages' bash blocks; each
`workbench` command parses with the real argument parser, each `make` target exists, each
script, module and notebook named is there; and the runnable ones (concrete paths, no
placeholders) run, in order per page, on the tiny presets of the scenes they name.

Cost: about 65 s on one test worker."""

from __future__ import annotations

import glob
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
BLOCK = re.compile(r"```(?:bash|sh)\n(.*?)```", re.S)
PROGRAMS = ("workbench", "make", "python", "marimo", "rerun", "source")
# A scene path of the docs: data/scenes/<recipe>_s<seed> or scenes/<recipe>.
SCENE_PATH = re.compile(
    r"^(?:data/)?scenes/(indoor_rooms|reef_survey|worksite_rgbd|harbour)(?:_s(\d+))?$"
)


def documented_commands() -> list[tuple[str, int, list[str]]]:
    """(page, line, words) of every command in the pages' bash blocks: continuation lines
    joined, comments dropped."""
    found = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        for block in BLOCK.finditer(text):
            first_line = text[: block.start(1)].count("\n") + 1
            joined, start = "", None
            for offset, line in enumerate(block.group(1).splitlines()):
                start = first_line + offset if start is None else start
                if line.rstrip().endswith("\\"):
                    joined += line.rstrip()[:-1] + " "
                    continue
                words = shlex.split(joined + line, comments=True)
                if words and words[0] in PROGRAMS:
                    found.append((page.relative_to(REPO).as_posix(), start, words))
                joined, start = "", None
    return found


COMMANDS = documented_commands()


def _id(command) -> str:
    return f"{command[0]}:{command[1]}"


def make_targets() -> set[str]:
    text = (REPO / "Makefile").read_text(encoding="utf-8")
    targets = set()
    for line in text.splitlines():
        match = re.match(r"^([A-Za-z0-9_. -]+):(?!=)", line)
        if match:
            targets.update(match.group(1).split())
    return targets


def test_the_pages_hold_commands():
    pages = {page for page, _, _ in COMMANDS}
    assert len(COMMANDS) > 60 and {"README.md", "docs/workflows/worksite.md"} <= pages


@pytest.mark.parametrize("command", COMMANDS, ids=_id)
def test_a_documented_command_is_valid_as_written(command):
    from workbench.cli import build_parser

    page, line, words = command
    where = f"{page}:{line}: {' '.join(words)}"
    program, args = words[0], words[1:]
    if program == "workbench":
        # "..." stands for more inputs of the same kind; the parser sees one.
        args = ["INPUT" if a == "..." else a for a in args]
        try:
            build_parser(args[0] if args else None).parse_args(args)
        except SystemExit as stop:
            assert stop.code == 0, f"{where}: the workbench command refuses it"
    elif program == "make":
        targets = [a for a in args if "=" not in a]
        assert set(targets) <= make_targets(), f"{where}: no such make target"
    elif program == "python":
        if args[0] == "-m":
            module = REPO / Path(*args[1].split("."))
            assert module.with_suffix(".py").is_file() or (module / "__init__.py").is_file(), where
        else:
            assert (REPO / args[0]).is_file(), f"{where}: no such script"
    elif program == "marimo":
        assert args[0] in ("run", "edit") and (REPO / args[1]).exists(), where
    elif program == "source":
        assert args == [".venv/bin/activate"], where
    # rerun FILE.rrd opens what another command wrote: nothing to check on its own.


def _runnable(words: list[str]) -> bool:
    """A workbench command with concrete arguments: no placeholder (SCENE, MODEL, ...), no
    elided inputs, nothing under models/ (the tests train no full models) nor a file that
    only a user has (results.json, gt.json, cameras.xml, images, boards)."""
    if words[0] != "workbench" or len(words) < 2:
        return False
    if words[1] in ("import", "export", "calibrate", "reconstruct", "train", "detect", "evaluate"):
        return False
    for word in words[2:]:
        if (
            word == "..."
            or re.fullmatch(r"[A-Z][A-Z_]+\.*", word)
            or word.startswith(("models/", "path/"))
        ):
            return False
        if word.endswith((".json", ".xml")) and not word.startswith("--") and "priors" not in word:
            return False
    return True


def _tiny(words: list[str], root: Path) -> list[str]:
    """The command on tiny presets: every scene it names is made first (the tiny preset of
    its recipe and seed) unless the command itself makes it; globs expanded."""
    import data_recipes

    words = ["tiny" if (w == "default" and words[k - 1] == "--preset") else w for k, w in enumerate(words)]  # fmt: skip
    out = {words[k + 1] for k, w in enumerate(words[:-1]) if w == "--out"}
    expanded = []
    for word in words[1:]:
        match = SCENE_PATH.match(word)
        if match and word not in out and not (root / word / "scene.json").exists():
            recipe, seed = match.group(1), int(match.group(2) or 0)
            data_recipes.run(recipe, root / word, preset="tiny", seed=seed, progress=False)
        if word == "data/scenes/*" and not glob.glob(word, root_dir=root):
            # What `make labels` (the line before it on its page) leaves there, in tiny.
            for recipe in ("indoor_rooms", "worksite_rgbd"):
                data_recipes.run(recipe, root / "data/scenes" / f"{recipe}_s0", preset="tiny", progress=False)  # fmt: skip
        if any(c in word for c in "*?["):
            expanded += sorted(glob.glob(word, root_dir=root)) or [word]
        else:
            expanded.append(word)
    return expanded


def _missing_input(args: list[str], root: Path) -> bool:
    """Whether a path the command reads (a positional argument with a folder in it, not an
    option's value) is absent."""
    for k, word in enumerate(args[1:], 1):
        if "/" in word and not args[k - 1].startswith("--") and not (root / word).exists():
            return True
    return False


@pytest.mark.slow
def test_the_runnable_commands_run_on_the_tiny_presets(tmp_path, monkeypatch):
    """Each page's concrete workbench commands, in order, in one folder: what an earlier
    command writes (a scene, labels, priors) a later one reads."""
    from workbench.cli import main

    monkeypatch.chdir(tmp_path)
    ran = []
    for page in sorted({page for page, _, _ in COMMANDS}):
        root = tmp_path / page.replace("/", "_")
        root.mkdir()
        monkeypatch.chdir(root)
        for _, line, words in (c for c in COMMANDS if c[0] == page):
            if words[:3] == ["python", "-m", "data_recipes.preview"]:
                # The preview writes a picture of the scenes an earlier line made.
                done = subprocess.run([sys.executable, *words[1:]], cwd=root, capture_output=True, text=True)  # fmt: skip
                assert done.returncode == 0, f"{page}:{line}: {done.stderr[-2000:]}"
                ran.append(f"{page}:{line}")
                continue
            if not _runnable(words):
                continue
            args = _tiny(words, root)
            if _missing_input(args, root):  # made by a command that does not run here
                continue
            code = main([*args, "--quiet"] if "--quiet" not in args else args)
            assert code == 0, f"{page}:{line}: exit {code}: {' '.join(words)}"
            ran.append(f"{page}:{line}")
    print("ran:", ", ".join(ran))
    pages = {r.split(":")[0] for r in ran}
    assert {"docs/recipes.md", "docs/recordings.md", "docs/workflows/worksite.md", "docs/workflows/labels.md"} <= pages, ran  # fmt: skip
