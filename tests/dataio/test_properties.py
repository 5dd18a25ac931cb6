"""Property-based checks (hypothesis): valid scene folders and COCO files, mutated at
random, through the `workbench` command. Whatever the mutation, the command either works
(exit 0) or stops with a named error (exit 2): never an internal error (exit 3), never a
traceback, never a change outside its --out folder.

Cost: about 2 s on one test worker."""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tests.dataio.test_readers import coco_dict
from tests.dataio.test_scene_folder import make_scene
from workbench.cli import main
from workbench.dataio.scene_folder import INDEX_COLUMNS, write_scene

SETTINGS = settings(
    max_examples=int(__import__("os").environ.get("WB_EXAMPLES", 40)),
    deadline=None,
    suppress_health_check=[
        HealthCheck.function_scoped_fixture,
        HealthCheck.too_slow,
        HealthCheck.filter_too_much,
    ],
    derandomize=not __import__("os").environ.get(
        "WB_RANDOM"
    ),  # the same examples on every run: a failure reproduces
)

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=6)
    | st.sampled_from(["..", ".", "/etc", "../x", "chair", "+z"]),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3)
    ),
    max_leaves=6,
)
cell_values = st.one_of(
    st.sampled_from([np.nan, np.inf, -np.inf, -1, 0, 1e300, 2**62, "", "text", None, True]),
    st.sampled_from(["/etc/hostname", "../../x.png", "frames/color/000000.png", "frames"]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**40), max_value=2**40),
)


@pytest.fixture(scope="module")
def template() -> Path:
    folder = Path(tempfile.mkdtemp(prefix="wb-template-"))
    scene, images = make_scene(np.random.default_rng(3))
    write_scene(scene, folder / "scene", images)
    yield folder / "scene"
    shutil.rmtree(folder)


def snapshot(folder: Path, skip: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.is_symlink() and p != skip and skip not in p.parents
    }


def assert_clean_run(args: list[str], root: Path, out: Path, capsys) -> None:
    before = snapshot(root, out)
    code = main([str(a) for a in args])
    err = capsys.readouterr().err
    assert code in (0, 2), err
    assert "internal error" not in err and "Traceback" not in err
    if code == 2:
        assert len(err.strip().splitlines()) == 1, err
    assert snapshot(root, out) == before, "a file outside --out changed"
    siblings = out.parent.iterdir() if out.parent.is_dir() else []
    leftovers = [p.name for p in siblings if p.name.startswith(f".{out.name}.")]
    assert leftovers == [], leftovers


def mutate_json(data, draw):
    """Replace (or delete) one node of a JSON tree at a random path."""
    if isinstance(data, dict) and data and draw(st.booleans()):
        key = draw(st.sampled_from(sorted(data)))
        if draw(st.integers(0, 4)) == 0:
            del data[key]
        else:
            data[key] = mutate_json(data[key], draw)
        return data
    if isinstance(data, list) and data and draw(st.booleans()):
        index = draw(st.integers(0, len(data) - 1))
        data[index] = mutate_json(data[index], draw)
        return data
    return draw(json_values)


@SETTINGS
@given(data=st.data())
def test_mutated_scene_folders_label_or_fail_by_name(template, capsys, data):
    draw = data.draw
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        scene = root / "scene"
        shutil.copytree(template, scene)
        target = draw(st.sampled_from(["scene.json", "index", "labels", "truncate"]))
        if target == "scene.json":
            meta = json.loads((scene / "scene.json").read_text())
            (scene / "scene.json").write_text(json.dumps(mutate_json(meta, draw)))
        elif target == "index":
            path = scene / "frames" / "index.parquet"
            table = pd.read_parquet(path)
            column = draw(st.sampled_from(list(INDEX_COLUMNS)))
            if draw(st.integers(0, 5)) == 0:
                table = table.drop(columns=[column])
            else:
                values = table[column].astype(object).tolist()
                values[draw(st.integers(0, len(values) - 1))] = draw(cell_values)
                table[column] = values
            try:
                table.to_parquet(path, index=False)
            except Exception:  # pyarrow cannot store this mix of types: not a file users make
                assume(False)
        elif target == "labels":
            with np.load(scene / "mesh_labels.npz") as arrays:
                labels = dict(arrays)
            key = draw(st.sampled_from(sorted(labels) + ["face_class_id"]))
            length = draw(st.sampled_from([0, 1, 49, 50, 51, 80]))
            dtype = draw(st.sampled_from([np.int32, np.int64, np.float64, np.uint8, np.bool_]))
            labels[key] = np.asarray(np.random.default_rng(0).integers(-3, 5, length)).astype(dtype)
            np.savez(scene / "mesh_labels.npz", **labels)
        else:
            files = sorted(p for p in scene.rglob("*") if p.is_file())
            path = draw(st.sampled_from(files))
            content = path.read_bytes()
            path.write_bytes(content[: draw(st.integers(0, max(len(content) - 1, 0)))])
        out = root / "labels"
        assert_clean_run(["labels", scene, "--out", out, "--quiet"], root, out, capsys)


@SETTINGS
@given(data=st.data())
def test_mutated_coco_files_evaluate_or_fail_by_name(capsys, data):
    draw = data.draw
    gt = coco_dict()
    results = [
        {
            "image_id": a["image_id"],
            "category_id": a["category_id"],
            "bbox": a["bbox"],
            "score": 0.9,
        }
        for a in gt["annotations"]
    ]
    which = draw(st.sampled_from(["gt", "results", "both"]))
    if which in ("gt", "both"):
        gt = mutate_json(gt, draw)
    if which in ("results", "both"):
        results = mutate_json(results, draw)
    metric = draw(st.sampled_from(["coco", "voc07"]))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "gt.json").write_text(json.dumps(gt))
        (root / "dt.json").write_text(json.dumps(results))
        out = root / "out" / "summary.json"
        args = ["evaluate", root / "gt.json", root / "dt.json", "--metric", metric, "--out", out]
        assert_clean_run(args, root, out, capsys)
