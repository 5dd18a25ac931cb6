"""Package rules from ARCHITECTURE.md, checked on the source with ast."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "workbench"
HEAVY = ("cv2", "open3d", "torch", "kornia", "pandas", "scipy", "rerun", "marimo", "pyarrow")


def imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def module_files():
    return sorted(PACKAGE.rglob("*.py"))


def test_only_viz_imports_rerun_and_nothing_imports_marimo():
    for path in module_files():
        rel = path.relative_to(PACKAGE)
        for name in imports_of(path):
            root = name.split(".")[0]
            assert root != "marimo", f"{rel} imports marimo"
            if root == "rerun":
                assert rel.parts[0] == "viz", f"{rel} imports rerun outside workbench/viz"


def test_nothing_depends_on_viz_and_core_depends_on_no_stage():
    core = {"structs.py", "camera.py", "boxes.py"}
    for path in module_files():
        rel = path.relative_to(PACKAGE)
        for name in imports_of(path):
            if not name.startswith("workbench."):
                continue
            target = name.split(".")[1]
            # Orchestrators (the command line, like the notebooks) may use viz; stages may not.
            if rel.parts[0] not in ("viz", "cli.py"):
                assert target != "viz", f"{rel} depends on viz"
            if str(rel) in core:
                assert target in {"structs", "camera", "boxes"}, f"core module {rel} imports {name}"


def test_import_workbench_core_stays_light():
    code = (
        "import sys, workbench, workbench.structs, workbench.camera, workbench.boxes, workbench.dataio;"
        f"print([m for m in sys.modules if m.split('.')[0] in {HEAVY!r}])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
