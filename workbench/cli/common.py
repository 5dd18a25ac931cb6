"""What the commands share: the parser (defaults in --help, --quiet on every command),
messages and step timings that --quiet silences, recordings written safely, numeric
option types, frame media."""

from __future__ import annotations

import argparse
import contextlib
import math
import re
import sys
import time
from pathlib import Path

_QUIET = False
# Stage recordings log the colour image (as JPEG); depth and instance images stay in the
# scene folder (``recipe`` / ``import --record`` record them), which keeps review
# recordings of hundreds of frames to tens of MB.
RECORDED_IMAGES = ("color",)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """--help with each option's default (when it has one worth saying)."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if (
            "%(default)" not in text
            and "default:" not in text  # the help says its default in words
            and action.option_strings
            and default is not None
            and default is not False
            and default != ()
            and default is not argparse.SUPPRESS
            and action.nargs != 0
        ):
            text += (" " if text else "") + "(default: %(default)s)"
        return _CONFIG_DEFAULT.sub(_config_default_value, text)


class Parser(argparse.ArgumentParser):
    """The workbench's argument parser: ``HelpFormatter`` for it and its sub-commands."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)


def add_quiet_everywhere(parser: argparse.ArgumentParser) -> None:
    """Give every leaf command a --quiet flag (no progress bars, no messages; results and
    errors are still printed)."""
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not actions:
        if "--quiet" not in parser._option_string_actions:
            parser.add_argument(
                "--quiet", action="store_true", help="no progress bars or messages, results only"
            )
        return
    for action in actions:
        for child in set(action.choices.values()):
            add_quiet_everywhere(child)


def set_quiet(quiet: bool) -> None:
    """Silence ``say`` and ``step`` (main sets it from --quiet)."""
    global _QUIET
    _QUIET = bool(quiet)


# The rule, measured on 2 cores: 2 threads are fastest with nothing else running, 1 is
# fastest (2 can be 1.5x slower) while another process keeps a core busy.
THREADS_HELP = "torch CPU threads: 2 on a quiet 2-core machine, 1 while other work runs there"


def table_text(table, digits: int = 4) -> str:
    """A results table as a person reads it: no index, floats to ``digits`` places, and "-"
    where there is nothing to measure (never NaN)."""
    return table.to_string(index=False, float_format=lambda v: f"{v:.{digits}f}", na_rep="-")


def say(message: str) -> None:
    """A progress or status line on stderr (results go to stdout); nothing under --quiet."""
    if not _QUIET:
        print(message, file=sys.stderr, flush=True)


@contextlib.contextmanager
def step(what: str):
    """``what ...`` when a step starts and ``what: N.N s`` when it ends (stderr), so that a
    run that takes a while is never silent; nothing under --quiet."""
    say(f"{what} ...")
    start = time.perf_counter()
    yield
    say(f"{what}: {time.perf_counter() - start:.1f} s")


def _media(scene, kinds=("color", "depth", "instance")):
    """The frame images (of ``kinds``) a recording of ``scene`` logs, read from its folder."""
    from workbench.dataio.frame_images import read_frame_media

    return lambda frame: read_frame_media(scene, frame, kinds)


def _check_record(record: Path | None, inputs) -> None:
    """Refuse a --record path that the run may not write, before the run starts."""
    if record:
        from workbench.dataio.atomic import check_output_file, is_recording

        check_output_file(record, inputs, is_recording, "--record", "rerun recording")


def _write_recording(path: Path, inputs, write) -> Path:
    """``write(tmp)`` a recording, then put it at ``path`` atomically (refused unless ``path``
    is absent or a recording)."""
    from workbench.dataio.atomic import is_recording, owned_file

    with owned_file(path, inputs, is_recording, "--record", "rerun recording") as tmp:
        write(tmp)
    say(f"recording: {path}  (open with: rerun {path})")
    return Path(path)


def _number(kind=float, minimum=None, maximum=None, above=None):
    """An argparse type: a finite number of ``kind`` within the given bounds."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{'an integer' if kind is int else 'a number'} expected, got {text!r}"
            ) from None
        if kind is float and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"a finite number expected, got {text!r}")
        if minimum is not None and value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {text}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"must be <= {maximum}, got {text}")
        if above is not None and value <= above:
            raise argparse.ArgumentTypeError(f"must be > {above}, got {text}")
        return value

    return parse


UNIT = _number(float, 0.0, 1.0)
POSITIVE = _number(float, above=0.0)
COUNT = _number(int, minimum=1)


def add_executor_options(parser: argparse.ArgumentParser, workers_help: str) -> None:
    """--executor local|ray, --workers, --ray-address."""
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="where the tasks run: local processes or Ray")  # fmt: skip
    parser.add_argument("--workers", type=COUNT, default=2, help=workers_help)
    parser.add_argument("--ray-address", default=None,
                        help="a running Ray cluster (ray start --head prints it); default: a "
                        "local Ray started for the run")  # fmt: skip


def add_device_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="torch device")
    parser.add_argument("--threads", type=COUNT, default=2, help=THREADS_HELP)


def add_config_option(parser: argparse.ArgumentParser, what: str) -> None:
    """--config FILE: a JSON object of ``what``'s fields (nested configs as nested objects);
    the flags given on the command line go on top of it."""
    parser.add_argument("--config", type=Path, default=None,
                        help=f"JSON with {what}'s fields (any field; flags override it)")  # fmt: skip


_CONFIG_DEFAULT = re.compile(r"\{config-default:([\w.]+):(\w+):([\w.]+)\}")


def config_default(module: str, cls: str, field: str) -> str:
    """ " (default: VALUE)" for --help, VALUE being the default of the dotted ``field`` of
    config class ``module.cls``. Resolved when the help is shown, so that building the parser
    imports no pipeline (``workbench --help`` stays fast)."""
    return f" (default: {{config-default:{module}:{cls}:{field}}})"


def _config_default_value(match: re.Match) -> str:
    import importlib

    value = getattr(importlib.import_module(match[1]), match[2])()
    for name in match[3].split("."):
        value = getattr(value, name)
    return str(value)


def workflow_config(args: argparse.Namespace, cls, flags: dict[str, str], base=None):
    """The run's config: --config's JSON (every field of ``cls`` reachable), then each flag
    that was given (``flags``: dotted field -> argument name; None means not given) on top.
    ``base(config) -> config`` goes between the two (a preset the flags refine). A bad file,
    key or value is a DataFormatError naming --config's file or the flag."""
    from workbench.config import from_dict, with_overrides
    from workbench.dataio.errors import DataFormatError, read_json

    data = {}
    if args.config:
        data = read_json(args.config)
        if not isinstance(data, dict):
            raise DataFormatError(args.config, f"a {cls.__name__} is a JSON object")
    try:
        config = from_dict(cls, data)
    except (TypeError, ValueError) as err:
        raise DataFormatError(args.config, f"not a {cls.__name__}: {err}") from err
    if base is not None:
        config = base(config)
    given = {field: getattr(args, name) for field, name in flags.items()}
    given = {field: value for field, value in given.items() if value is not None}
    try:
        return with_overrides(config, given)
    except (TypeError, ValueError) as err:
        names = ", ".join("--" + flags[f].replace("_", "-") for f in given)
        raise DataFormatError(names or "--config", str(err)) from err


def progress_of(args: argparse.Namespace):
    """The drivers' progress (step lines and bars on stderr), None under --quiet."""
    from workbench.pipelines.progress import Progress

    return None if getattr(args, "quiet", False) else Progress()


def executor_of(args: argparse.Namespace):
    """--executor / --workers / --ray-address as an executor, or None to run in this process
    (the local executor with one worker)."""
    from workbench.executors import make_executor

    if args.executor == "local" and args.workers == 1 and not args.ray_address:
        return None
    return make_executor(
        args.executor, args.workers, args.ray_address, quiet=getattr(args, "quiet", False)
    )


def detection_source(
    args: argparse.Namespace, *, oracle=None, results=None, model=None, score=None
):
    """The run's DetectionSource from its source flags and --device / --threads (the score
    threshold: ``score``, else --score-threshold when the command has one)."""
    from workbench.pipelines.sources import DetectionSource

    if score is None:
        score = getattr(args, "score_threshold", None)
    if model is not None or results is not None:
        oracle = None
    return DetectionSource(oracle=oracle, results=results, model=model, device=args.device,
                           threads=args.threads, score_threshold=score)  # fmt: skip
