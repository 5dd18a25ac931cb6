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
