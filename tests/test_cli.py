import json
import subprocess
import sys

import numpy as np

from tests.dataio.test_readers import write_scannet
from tests.helpers import random_pose
from workbench.cli import main


def test_import_scannet_then_info(tmp_path, rng, capsys):
    scan = write_scannet(tmp_path, rng, [random_pose(rng), np.full((4, 4), -np.inf)])
    assert main(["import", "scannet", str(scan), "--out", str(tmp_path / "scene")]) == 0
    assert (tmp_path / "scene" / "frames" / "color" / "000000.jpg").is_file()
    capsys.readouterr()
    assert main(["info", str(tmp_path / "scene")]) == 0
    out = capsys.readouterr().out
    assert "frames     2 (1 valid, 1 invalid)" in out
    assert "2 instances" in out


def test_bad_input_is_one_line_not_a_traceback(tmp_path, rng):
    scan = write_scannet(tmp_path, rng, [random_pose(rng)])
    (scan / "scene0000_00.aggregation.json").write_text(json.dumps({}))
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "import",
            "scannet",
            str(scan),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert "aggregation.json [segGroups]: missing key" in result.stderr
    assert not (tmp_path / "o").exists()


def test_evaluate_coco_summary_matches_pycocotools(tmp_path, capsys):
    from tests.evaluate.coco_cases import pycocotools_eval, random_case
    from workbench.evaluate.coco import STAT_NAMES

    rng = np.random.default_rng(7)
    data, results = random_case(rng, n_images=20, n_cats=3)
    (tmp_path / "gt.json").write_text(json.dumps(data))
    (tmp_path / "dt.json").write_text(json.dumps(results))
    assert (
        main(
            [
                "evaluate",
                str(tmp_path / "gt.json"),
                str(tmp_path / "dt.json"),
                "--out",
                str(tmp_path / "s.json"),
            ]
        )
        == 0
    )
    summary = json.loads((tmp_path / "s.json").read_text())
    ref = pycocotools_eval(data, results)
    for name, value in zip(STAT_NAMES, ref.stats, strict=True):
        assert abs(summary[name] - value) <= 1e-12
    assert set(summary["per_class"]) == {c["name"] for c in data["categories"]}
    assert "AP50" in capsys.readouterr().out


def test_evaluate_voc_over_thresholds(tmp_path, capsys):
    from tests.evaluate.coco_cases import random_case

    rng = np.random.default_rng(8)
    data, results = random_case(rng, n_images=10, n_cats=2)
    (tmp_path / "gt.json").write_text(json.dumps(data))
    (tmp_path / "dt.json").write_text(json.dumps(results))
    argv = [
        "evaluate",
        str(tmp_path / "gt.json"),
        str(tmp_path / "dt.json"),
        "--metric",
        "voc07",
        "--iou",
        "0.2",
        "0.5",
        "0.8",
        "--out",
        str(tmp_path / "v.json"),
    ]
    assert main(argv) == 0
    summary = json.loads((tmp_path / "v.json").read_text())
    assert summary["iou_thresholds"] == [0.2, 0.5, 0.8] and 0.0 <= summary["mAP"] <= 1.0
    assert "mAP" in capsys.readouterr().out


def test_evaluate_rejects_unknown_image(tmp_path, capsys):
    from tests.evaluate.coco_cases import random_case

    data, results = random_case(np.random.default_rng(9), n_images=3, n_cats=1)
    results = [
        {
            "image_id": 123456,
            "category_id": data["categories"][0]["id"],
            "bbox": [0, 0, 1, 1],
            "score": 0.5,
        }
    ]
    (tmp_path / "gt.json").write_text(json.dumps(data))
    (tmp_path / "dt.json").write_text(json.dumps(results))
    assert main(["evaluate", str(tmp_path / "gt.json"), str(tmp_path / "dt.json")]) == 2
    assert "image_id 123456 is not in the ground truth" in capsys.readouterr().err
