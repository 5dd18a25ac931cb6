"""``workbench labels``: label scene folders into a dataset, each scene a task of an
executor (local processes or Ray), and their review recordings."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from workbench.cli.common import (
    COUNT,
    RECORDED_IMAGES,
    _check_record,
    _media,
    _write_recording,
    add_executor_options,
    progress_of,
    say,
    step,
)
from workbench.dataio.errors import DataFormatError, read_json
from workbench.dataio.names import safe_component
from workbench.dataio.scene_folder import read_scene, read_scene_name
from workbench.executors import make_executor
from workbench.labels.pipeline import LabelConfig
from workbench.pipelines import labels
from workbench.pipelines.labels import read_labels


def cmd_labels(args: argparse.Namespace) -> int:
    config = _label_config(args.config)
    if args.record:  # refused before any work, as labels.main refuses bad outputs
        for path in _label_recording_paths(args.scenes, Path(args.record)).values():
            _check_record(path, list(args.scenes))
    try:
        executor = make_executor(args.executor, args.workers, args.ray_address, quiet=args.quiet)
    except ValueError as err:
        raise DataFormatError("--executor", str(err)) from err
    recorder = None
    if args.progress_record:
        from workbench.viz.common import ProgressRecorder  # rerun: loaded only when recording

        recorder = ProgressRecorder(args.progress_record, list(args.scenes))
    try:
        result = labels.main(
            config, list(args.scenes), args.out, executor, progress=progress_of(args),
            force=args.force, on_task=recorder.log if recorder else None,
        )  # fmt: skip
    finally:
        if recorder:
            recorder.close()
    print(result.summary.to_string(index=False))
    if _report_failures(result.summary):
        return 2
    if args.record:
        record_label_runs(args.scenes, result.folders, Path(args.record), args.record_frame_step)
    return 0


def _label_config(path: Path | None) -> LabelConfig:
    """``LabelConfig`` from ``--config FILE`` (the defaults without one)."""
    if not path:
        return LabelConfig()
    data = read_json(path)
    try:
        return LabelConfig.from_dict(data)
    except (TypeError, ValueError, KeyError, AttributeError) as err:
        raise DataFormatError(path, f"not a LabelConfig: {err}") from err


def _report_failures(summary) -> bool:
    """Each failed scene on one line of stderr, also under --quiet, as bad input always is
    (the command then exits 2); whether any failed."""
    failed = summary[summary["status"].str.startswith("failed")]
    for scene, status in zip(failed["scene"], failed["status"], strict=True):
        print(f"workbench labels: error: {scene}: {status.removeprefix('failed: ')}", file=sys.stderr)  # fmt: skip
    if len(failed):
        say(f"{len(failed)} of {len(summary)} scenes failed; the others are written")
    return bool(len(failed))


def _label_recording_paths(scene_dirs, record: Path) -> dict:
    """RECORD itself for one scene, RECORD-<scene folder name>.rrd for more."""

    if len(scene_dirs) == 1:
        return {Path(scene_dirs[0]): record}
    return {
        Path(d): record.with_name(
            f"{record.stem}-{safe_component(read_scene_name(d), Path(d) / 'scene.json')}.rrd"
        )
        for d in scene_dirs
    }


def record_label_runs(scene_dirs, folders, record: Path, frame_step: int = 1) -> list[Path]:
    """One recording per labelled scene (``folders``: their label folders, in order)."""
    from workbench.viz import record_labels  # rerun: loaded only when recording
    from workbench.viz.common import describe_frames  # rerun: loaded only when recording

    written = []
    paths = _label_recording_paths(scene_dirs, Path(record))
    for (scene_dir, path), folder in zip(paths.items(), folders, strict=True):
        scene = read_scene(scene_dir)
        result = read_labels(folder)
        frames = describe_frames(len(scene.frames[::frame_step]), len(scene.frames), frame_step)
        with step(f"recording {frames} of {scene.name}"):
            _write_recording(
                path,
                list(scene_dirs),
                lambda tmp, scene=scene, result=result: record_labels(
                    scene, result, tmp, _media(scene, RECORDED_IMAGES), frame_step=frame_step
                ),
            )
        written.append(path)
    return written


def add_labels(parser) -> None:
    """``workbench labels SCENE... --out DIR``."""
    parser.add_argument("scenes", nargs="+", type=Path, help="scene folders")
    parser.add_argument(
        "--out", type=Path, required=True, help="dataset folder (one sub-folder per scene)"
    )
    parser.add_argument("--config", type=Path, default=None, help="JSON with LabelConfig fields")
    add_executor_options(parser, "scenes labelled in parallel (processes or Ray CPUs)")
    parser.add_argument(
        "--force", action="store_true", help="relabel even when inputs and config are unchanged"
    )
    parser.add_argument(
        "--record", type=Path, default=None, help="write a rerun recording (.rrd) of the labels"
    )
    parser.add_argument(
        "--record-frame-step", type=COUNT, default=1, help="record every N-th frame"
    )
    parser.add_argument("--progress-record", type=Path, default=None,
                     help="write the run's progress (tasks done, frames/s) as a rerun recording")  # fmt: skip
    parser.set_defaults(func=cmd_labels)
