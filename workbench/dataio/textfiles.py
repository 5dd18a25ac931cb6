"""Small helpers for the line-based text formats (TUM, KITTI, COLMAP): numbered lines,
comments skipped, numbers parsed with errors that name the file and line."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from workbench.dataio.errors import DataFormatError, read_text


def read_lines(path: str | Path, comment: str = "#") -> Iterator[tuple[int, list[str]]]:
    """Yield (line_number, fields) for each non-empty, non-comment line (1-based numbers)."""
    path = Path(path)
    text = read_text(path)
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or (comment and stripped.startswith(comment)):
            continue
        yield number, stripped.split()


def parse_floats(
    path: Path, line: int, fields: list[str], what: str = "value", finite: bool = False
) -> np.ndarray:
    """Numbers of one line; ``finite`` also rejects nan / inf."""
    try:
        values = np.array([float(f) for f in fields], dtype=np.float64)
    except ValueError as err:
        raise DataFormatError(path, f"{what}: {err}", line=line) from err
    if finite and not np.all(np.isfinite(values)):
        raise DataFormatError(path, f"{what}: values are not finite", line=line)
    return values


def parse_int(path: Path, line: int, text: str, what: str) -> int:
    """An integer field of a line; anything else is a DataFormatError naming the line."""
    try:
        return int(text)
    except ValueError:
        raise DataFormatError(
            path, f"{what}: expected an integer, got {text!r}", line=line
        ) from None


def expect_fields(
    path: Path, line: int, fields: list[str], counts: tuple[int, ...], what: str
) -> None:
    """Raise a DataFormatError naming the line unless it has one of ``counts`` fields."""
    if len(fields) not in counts:
        expected = " or ".join(str(c) for c in counts)
        raise DataFormatError(
            path, f"{what} has {len(fields)} fields, expected {expected}", line=line
        )


def read_matrix_file(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """Whitespace-separated numbers (ScanNet pose / intrinsics files) -> array of ``shape``."""
    path = Path(path)
    tokens = read_text(path).split()
    want = shape[0] * shape[1]
    if len(tokens) != want:
        raise DataFormatError(
            path, f"{len(tokens)} numbers, expected {want} ({shape[0]}x{shape[1]})"
        )
    try:
        values = np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError as err:
        raise DataFormatError(path, f"not a number: {err}") from err
    return values.reshape(shape)
