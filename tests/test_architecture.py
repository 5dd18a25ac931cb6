"""Package rules from docs/architecture.md, checked on the source with ast.

Layers, bottom up (a module may import its own layer's peers and anything below, never
above): transforms < structs < core (camera, boxes, image_boxes, box_table, detection_table,
render, palette) < dataio (files) and stages (labels, detect, lift, fuse, evaluate, ...) <
executors < pipelines < viz < cli. Between the stages an explicit allow-list, with no cycle
between packages. Stages take arrays and tables: they import neither dataio nor anything
above them. Nothing but the command line imports viz. There is no import cycle between
modules, and the drivers (pipelines) write no files themselves: dataio does.

Cost: about 6 s on one test worker.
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
    "transforms", "structs", "camera", "boxes", "box_table", "detection_table", "render",
    "palette", "captions", "image_boxes", "colmap_cameras", "config",
}  # fmt: skip
STAGES = {"labels", "detect", "lift", "fuse", "evaluate", "models", "pose", "sfm"}
# Which other stages each stage may import: a DAG (labels and evaluate at the bottom, the
# detectors above the models they run, the fusion above the lifting it reads).
STAGE_IMPORTS = {
    "labels": set(),
    "evaluate": set(),
    "pose": set(),
    "lift": {"labels"},
    "models": {"evaluate", "lift"},
    "detect": {"models"},
    "fuse": {"labels", "lift"},
    "sfm": {"evaluate"},
}
# Function-level imports are for optional or slow dependencies only (and the command line,
# which imports per command to start fast); these are neither.
EAGER = ("cv2", "scipy", "tqdm", "numpy", "pandas", "workbench")
MAX_LINES = 500

# Which top-level parts each part may import (besides itself).
ALLOWED = {
    "transforms": set(),
    "palette": set(),
    "captions": set(),
    "structs": {"transforms"},
    "camera": {"transforms", "structs"},
    "boxes": {"transforms", "structs", "camera"},
    "image_boxes": {"transforms", "structs", "camera", "boxes"},
    "box_table": {"transforms", "structs"},
    "detection_table": set(),
    "config": set(),
    "render": {"transforms", "structs", "camera"},
    "colmap_cameras": {"structs"},
    "dataio": CORE,
    **{stage: CORE | STAGE_IMPORTS[stage] for stage in STAGES},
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


def package_graph(files: dict[str, Path]) -> dict[str, set[str]]:
    """top-level part -> the other parts its modules import (workbench.lift.rays -> lift)."""
    graph: dict[str, set[str]] = {}
    for name, targets in import_graph(files).items():
        if name == "workbench":
            continue
        graph.setdefault(part_of(name), set()).update(
            part_of(t) for t in targets if part_of(t) != part_of(name)
        )
    return graph


def function_level_imports(files: dict[str, Path]) -> list[str]:
    """``path:line module`` of every import inside a function of ``EAGER``'s modules."""
    late = []
    for name, path in files.items():
        if name == "workbench.cli" or name.startswith("workbench.cli."):
            continue
        tree = ast.parse(path.read_text())
        top = {id(node) for node in tree.body}
        for node in ast.walk(tree):
            if not isinstance(node, ast.Import | ast.ImportFrom) or id(node) in top:
                continue
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
            )
            late += [f"{name}:{node.lineno} {n}" for n in names if n.split(".")[0] in EAGER]
    return late


WRITERS = {
    "write_text", "write_bytes", "to_parquet", "to_csv", "savez", "savez_compressed", "save",
    "imwrite", "dump", "atomic_directory", "owned_file", "save_file", "mkdir", "copyfile",
    "rmtree", "unlink",
}  # fmt: skip


def file_writes(path: Path) -> list[int]:
    """Lines of ``path`` that call a file writer (``WRITERS``) or open a file for writing."""
    lines = []
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.Call):
            continue
        func = node.func
        name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
        mode = [a.value for a in node.args[1:2] if isinstance(a, ast.Constant)]
        if name in WRITERS or (
            name == "open" and any("w" in str(m) or "a" in str(m) for m in mode)
        ):
            lines.append(node.lineno)
    return lines


def test_no_package_level_cycle():
    """Packages form a DAG (detect -> models -> lift, fuse -> lift; never back)."""
    assert find_cycle(package_graph(modules())) is None, find_cycle(package_graph(modules()))


def test_no_import_cycle():
    assert find_cycle(import_graph(modules())) is None, find_cycle(import_graph(modules()))


def test_no_module_imports_a_layer_above_it():
    assert layer_violations(modules()) == []


def test_function_level_imports_only_for_slow_or_optional_dependencies():
    assert function_level_imports(modules()) == []


def test_the_drivers_write_no_files():
    """pipelines/ calls dataio's writers; every write (atomic, owned) happens there."""
    writes = {
        str(path.relative_to(PACKAGE)): file_writes(path)
        for path in sorted((PACKAGE / "pipelines").rglob("*.py"))
    }
    assert {k: v for k, v in writes.items() if v} == {}


def test_the_checks_catch_a_cycle_and_an_upward_import(tmp_path):
    """The rules fail when broken: a stage importing a pipeline, and camera <-> structs."""
    files = modules()
    upward = tmp_path / "upward.py"
    upward.write_text("from workbench.pipelines.labels import main\n")
    broken = dict(files)
    broken["workbench.lift.upward"] = upward
    assert any("(lift) imports workbench.pipelines.labels" in p for p in layer_violations(broken))
    back = tmp_path / "structs.py"
    back.write_text(
        files["workbench.structs"].read_text() + "\nfrom workbench.camera import project\n"
    )
    graph = import_graph({**files, "workbench.structs": back})
    assert set(find_cycle(graph)) >= {"workbench.structs", "workbench.camera"}
    # A stage outside its allow-list, a package cycle, a late import, a write in a driver.
    sideways = tmp_path / "sideways.py"
    sideways.write_text("from workbench.fuse.merge import merge_views\n")
    assert any("(lift) imports workbench.fuse" in p for p in layer_violations({**files, "workbench.lift.sideways": sideways}))  # fmt: skip
    packages = package_graph({**files, "workbench.lift.sideways": sideways})
    assert set(find_cycle(packages)) >= {"lift", "fuse"}
    late = tmp_path / "late.py"
    late.write_text("def f():\n    import scipy.spatial\n    import torch\n")
    assert function_level_imports({"workbench.lift.late": late}) == ["workbench.lift.late:2 scipy.spatial"]  # fmt: skip
    writer = tmp_path / "writer.py"
    writer.write_text("def f(t, p):\n    t.to_parquet(p)\n    open(p, 'w')\n    open(p)\n")
    assert file_writes(writer) == [2, 3]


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
