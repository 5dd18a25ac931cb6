"""The one error type every reader raises for bad input: it names the file, where, and what."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


class DataFormatError(ValueError):
    """Bad input data. ``str(err)`` reads ``FILE[:LINE | [KEY]]: PROBLEM``."""

    def __init__(
        self, path: str | Path, problem: str, *, line: int | None = None, key: str | None = None
    ):
        self.path = Path(path)
        self.line = line
        self.key = key
        self.problem = problem
        where = str(self.path)
        if line is not None:
            where += f":{line}"
        if key is not None:
            where += f" [{key}]"
        super().__init__(f"{where}: {problem}")


# Rotations read from files are checked to this tolerance on |R^T R - I|, then projected onto
# the nearest rotation. Real files are far from exact: BOP's LM-O ground truth (scene 000002)
# has a median error of 2e-4 and a maximum of 9.4e-3. A reflection, a scaled or a garbage
# matrix is still caught.
FILE_ROTATION_ATOL = 2e-2


def read_json(path: str | Path) -> Any:
    """Parse a JSON file; a missing file or bad JSON is a DataFormatError with the line."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, "file not found")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise DataFormatError(path, f"invalid JSON: {err.msg}", line=err.lineno) from err
