"""The command line as a user meets it: import then info, evaluate against pycocotools and the
VOC formula, one-line errors, --quiet, --help with defaults, a closed pipe, --config files and
the earlier command names.

Cost: about 4 s on one test worker."""

import json
import os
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


def _leaf_parsers(parser, path=()):
    import argparse

    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
    for action in subs:
        for name, child in action.choices.items():
            yield from _leaf_parsers(child, (*path, name))


def test_every_command_has_quiet_and_help_with_defaults():
    from workbench.cli import build_parser

    leaves = list(_leaf_parsers(build_parser()))
    assert {path for path, _ in leaves} >= {
        ("info",), ("import",), ("recipe",), ("labels",), ("backproject",), ("evaluate",),
        ("train", "detector"), ("detect",),
    }  # fmt: skip
    for path, parser in leaves:
        assert "--quiet" in parser._option_string_actions, path
        text = " ".join(parser.format_help().split())
        # Every default is a value a person can type, or said in words; never a Python repr.
        assert "(default: ()" not in text and "(default: (" not in text, path
        for action in parser._actions:
            default = action.default
            if action.option_strings and action.nargs != 0 and default is not None:
                if default is not False and default != "==SUPPRESS==" and default != ():
                    in_words = "default:" in (action.help or "")
                    assert in_words or f"(default: {default})" in text, (path, action.dest)


def test_version(capsys):
    from importlib import metadata

    import pytest

    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"workbench {metadata.version('workbench')}"


def test_a_closed_pipe_ends_quietly(tmp_path):
    """``workbench evaluate ... | head``: the reader leaves, the command ends without a
    traceback or Python's 'Exception ignored' message."""
    from tests.evaluate.coco_cases import random_case

    data, results = random_case(np.random.default_rng(3), n_images=20, n_cats=3)
    (tmp_path / "gt.json").write_text(json.dumps(data))
    (tmp_path / "dt.json").write_text(json.dumps(results))
    process = subprocess.Popen(
        [sys.executable, "-m", "workbench.cli", "evaluate", str(tmp_path / "gt.json"), str(tmp_path / "dt.json")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    process.stdout.close()  # the reader is gone before the first line is written
    stderr = process.stderr.read().decode()
    process.wait()
    assert process.returncode == 141, stderr
    assert "Traceback" not in stderr and "BrokenPipe" not in stderr and "Exception" not in stderr


def test_quiet_silences_messages_but_not_results(tmp_path, capsys):
    from tests.evaluate.coco_cases import random_case

    data, results = random_case(np.random.default_rng(5), n_images=5, n_cats=2)
    (tmp_path / "gt.json").write_text(json.dumps(data))
    (tmp_path / "dt.json").write_text(json.dumps(results))
    args = ["evaluate", str(tmp_path / "gt.json"), str(tmp_path / "dt.json")]
    assert main([*args, "--out", str(tmp_path / "s.json")]) == 0
    loud = capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "s.json"), "--quiet"]) == 0
    quiet = capsys.readouterr()
    assert "wrote" in loud.err and quiet.err == ""
    assert quiet.out == loud.out and "AP50" in quiet.out


def test_reconstruct_config_from_the_file_the_preset_and_the_flags(tmp_path):
    """--config reaches nested fields (colmap, two_view); --preset paper replaces the
    two-view settings, and the flags given go on top of both."""
    from dataclasses import replace

    from workbench.cli import build_parser
    from workbench.cli.sfm import reconstruct_config
    from workbench.sfm.two_view import TwoViewConfig

    (tmp_path / "c.json").write_text(json.dumps({"backend": "pycolmap", "colmap": {"max_features": 500}, "two_view": {"ratio": 0.6}}))  # fmt: skip
    base = ["reconstruct", "a.png", "b.png", "--camera", "c.json", "--out", "o", "--config", str(tmp_path / "c.json")]  # fmt: skip
    parser = build_parser("reconstruct")
    config = reconstruct_config(parser.parse_args([*base, "--ransac-px", "2"]))
    assert config.backend == "pycolmap" and config.colmap.max_features == 500
    assert config.two_view.ratio == 0.6 and config.two_view.ransac_px == 2.0
    config = reconstruct_config(parser.parse_args([*base, "--preset", "paper", "--ratio", "0.7"]))
    assert config.two_view == replace(TwoViewConfig.paper(), ratio=0.7)
    assert config.colmap.max_features == 500


def test_an_earlier_command_name_runs_its_command():
    from workbench.cli import ALIASES, COMMANDS, build_parser

    for alias, name in ALIASES.items():
        assert name in COMMANDS and alias not in COMMANDS
        args = build_parser(alias).parse_args([alias, "SCENE", "--labels", "L", "--model", "M", "--out", "O"])  # fmt: skip
        assert args.func.__name__ == f"cmd_{name}"


def test_a_warning_is_one_line_without_source_code(tmp_path):
    """numpy's overflow warning prints the line of code that warned; the command prints one
    line saying what happened (in a process of its own: pytest records warnings)."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent("""
        import sys
        import numpy as np
        from workbench import cli

        def overflow(args):
            with np.errstate(over="warn"):
                np.float32(3e38) * np.float32(10)  # the line numpy would show
            return 0

        parser = cli.build_parser("info")
        real = parser.parse_args
        parser.parse_args = lambda argv: setattr(args := real(argv), "func", overflow) or args
        cli.build_parser = lambda command=None: parser
        sys.exit(cli.main(["info", "."]))
    """)
    env = {k: v for k, v in os.environ.items() if k != "WORKBENCH_TRACEBACK"}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert result.stderr == "workbench info: warning: overflow encountered in scalar multiply (RuntimeWarning)\n"  # fmt: skip


def test_a_printed_table_shows_a_dash_where_nothing_was_measured():
    """A buoy has no yaw to score: its orientation columns read "-", never NaN."""
    import pandas as pd

    from workbench.cli.common import table_text

    table = pd.DataFrame({"class": ["buoy", "tug"], "n": [3, 4], "OS": [float("nan"), 0.75]})
    text = table_text(table, 3)
    assert "NaN" not in text and "nan" not in text
    assert text.splitlines()[1].split() == ["buoy", "3", "-"]
    assert text.splitlines()[2].split() == ["tug", "4", "0.750"]
