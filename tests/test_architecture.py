"""Package rules from docs/architecture.md, checked on the source with ast.

Layers, bottom up (a module may import its own layer's peers and anything below, never
above): transforms < structs < core (camera, boxes, image_boxes, box_table, render, palette) < dataio (files) and
stages (labels, detect, lift, fuse, evaluate, ...) < executors < pipelines < viz < cli.
Stages take arrays and tables: they import neither dataio nor anything above them. Nothing
but the command line imports viz. There is no import cycle between modules.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "workbench"
HEAVY = ("cv2", "open3d", "torch", "kornia", "pandas", "scipy", "rerun", "marimo", "pyarrow")
CORE = {
    "transforms", "structs", "camera", "boxes", "box_table", "render", "palette", "image_boxes",
    "colmap_cameras",
}  # fmt: skip
STAGES = {"labels", "detect", "lift", "fuse", "evaluate", "models", "pose", "sfm"}
MAX_LINES = 500

# Which top-level parts each part may import (besides itself).
ALLOWED = {
    "transforms": set(),
    "palette": set(),
    "structs": {"transforms"},
    "camera": {"transforms", "structs"},
    "boxes": {"transforms", "structs", "camera"},
    "image_boxes": {"transforms", "structs", "camera", "boxes"},
    "box_table": {"transforms", "structs"},
    "render": {"transforms", "structs", "camera"},
    "colmap_cameras": {"structs"},
    "dataio": CORE,
    **{stage: CORE | STAGES for stage in STAGES},
    "executors": set(),
    "pipelines": CORE | STAGES | {"dataio", "executors"},
    "viz": CORE | STAGES | {"dataio"},
    "cli": CORE | STAGES | {"dataio", "executors", "pipelines", "viz"},
}


def part_of(module: str) -> str:
    """workbench.lift.rays -> lift; workbench.camera -> camera."""
    return module.split(".")[1]


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path, top_level_only: bool = False) -> list[tuple[str, int, bool]]:
    """(module, line, at module level) of every workbench import in the file."""
    tree = ast.parse(path.read_text())
    found = []
    module_level = {id(node) for node in tree.body}
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            if name.startswith("workbench."):
                found.append((name, node.lineno, id(node) in module_level))
    return found


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def import_graph(files: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the workbench modules it imports (names resolved to existing modules)."""
    graph = {}
    for name, path in files.items():
        targets = set()
        for imported, _, _ in imports_of(path):
            while imported and imported not in files:
                imported = imported.rpartition(".")[0]
            if imported and imported != name and imported != "workbench":
                targets.add(imported)
        graph[name] = targets
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of the graph as a list of modules, or None (depth-first search)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state:
                cycle = visit(nxt)
                if cycle:
                    return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            cycle = visit(node)
            if cycle:
                return cycle
    return None


def layer_violations(files: dict[str, Path]) -> list[str]:
    problems = []
    for name, path in files.items():
        if name == "workbench":
            continue
        part = part_of(name)
        allowed = ALLOWED.get(part)
        assert allowed is not None, f"{name}: add its part {part!r} to ALLOWED (and the layers)"
        for imported, line, _ in imports_of(path):
            target = part_of(imported)
            if target != part and target not in allowed:
                problems.append(f"{name}:{line} ({part}) imports {imported}")
    return problems


def test_no_import_cycle():
    assert find_cycle(import_graph(modules())) is None, find_cycle(import_graph(modules()))


def test_no_module_imports_a_layer_above_it():
    assert layer_violations(modules()) == []


def test_the_checks_catch_a_cycle_and_an_upward_import(tmp_path):
    """The rules fail when broken: a stage importing a pipeline, and camera <-> structs."""
    files = modules()
    upward = tmp_path / "upward.py"
    upward.write_text("from workbench.pipelines.labels import run\n")
    broken = dict(files)
    broken["workbench.lift.upward"] = upward
    assert any("(lift) imports workbench.pipelines.labels" in p for p in layer_violations(broken))
    back = tmp_path / "structs.py"
    back.write_text(
        files["workbench.structs"].read_text() + "\nfrom workbench.camera import project\n"
    )
    graph = import_graph({**files, "workbench.structs": back})
    assert set(find_cycle(graph)) >= {"workbench.structs", "workbench.camera"}


def test_function_level_imports_only_in_the_command_line():
    """Imports of workbench modules sit at the top of each module (the command line imports
    per command, to start fast)."""
    late = []
    for name, path in modules().items():
        if name == "workbench.cli" or name.startswith("workbench.cli."):
            continue
        late += [
            f"{path.relative_to(PACKAGE)}:{line} {imported}"
            for imported, line, top in imports_of(path)
            if not top
        ]
    assert late == []


def test_only_viz_imports_rerun_and_nothing_imports_marimo():
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE)
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            for name in names:
                root = name.split(".")[0]
                assert root != "marimo", f"{rel} imports marimo"
                if root == "rerun":
                    assert rel.parts[0] == "viz", f"{rel} imports rerun outside workbench/viz"


@pytest.mark.parametrize(
    "path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE))
)
def test_source_files_stay_small(path):
    assert len(path.read_text().splitlines()) <= MAX_LINES


def test_import_workbench_core_stays_light():
    code = (
        "import sys, workbench, workbench.structs, workbench.camera, workbench.boxes, workbench.dataio;"
        f"print([m for m in sys.modules if m.split('.')[0] in {HEAVY!r}])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_every_public_function_of_the_stages_says_what_it_does():
    """Stages, pipelines and readers: every public function, class and method has a
    docstring (shapes and units where arrays are involved)."""
    missing = []
    for part in sorted(STAGES | {"pipelines", "dataio"}):
        for path in sorted((PACKAGE / part).rglob("*.py")) if (PACKAGE / part).is_dir() else []:
            tree = ast.parse(path.read_text())
            for node in tree.body:
                if not isinstance(node, ast.FunctionDef | ast.ClassDef) or node.name.startswith(
                    "_"
                ):
                    continue
                if ast.get_docstring(node) is None:
                    missing.append(f"{path.relative_to(PACKAGE)}: {node.name}")
                if isinstance(node, ast.ClassDef):
                    for item in node.body:
                        public = isinstance(item, ast.FunctionDef) and not item.name.startswith("_")
                        is_property = public and any(
                            isinstance(d, ast.Name) and d.id == "property"
                            for d in item.decorator_list
                        )
                        if public and not is_property and ast.get_docstring(item) is None:
                            missing.append(f"{path.relative_to(PACKAGE)}: {node.name}.{item.name}")
    assert missing == []
