"""What the commands share: recordings written safely, numeric option types, frame media."""

from __future__ import annotations

import argparse
import math
from pathlib import Path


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
    print(f"recording: {path}  (open with: rerun {path})")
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
