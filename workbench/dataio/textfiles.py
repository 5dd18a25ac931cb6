"""Small helpers for the line-based text formats (TUM, KITTI, COLMAP): numbered lines,
comments skipped, numbers parsed with errors that name the file and line."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from workbench.dataio.errors import DataFormatError


def read_lines(path: str | Path, comment: str = "#") -> Iterator[tuple[int, list[str]]]:
    """Yield (line_number, fields) for each non-empty, non-comment line (1-based numbers)."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, "file not found")
    with path.open("r") as handle:
        for number, line in enumerate(handle, start=1):
            stripped = line.strip()
            if not stripped or (comment and stripped.startswith(comment)):
                continue
            yield number, stripped.split()


def parse_floats(path: Path, line: int, fields: list[str], what: str = "value") -> np.ndarray:
    try:
        return np.array([float(f) for f in fields], dtype=np.float64)
    except ValueError as err:
        raise DataFormatError(path, f"{what}: {err}", line=line) from err


def expect_fields(
    path: Path, line: int, fields: list[str], counts: tuple[int, ...], what: str
) -> None:
    if len(fields) not in counts:
        expected = " or ".join(str(c) for c in counts)
        raise DataFormatError(
            path, f"{what} has {len(fields)} fields, expected {expected}", line=line
        )


def read_matrix_file(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """Whitespace-separated numbers (ScanNet pose / intrinsics files) -> array of ``shape``."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, "file not found")
    tokens = path.read_text().split()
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
