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

    def __reduce__(self):  # keyword fields survive pickling (errors raised in worker processes)
        return _rebuild_data_format_error, (str(self.path), self.problem, self.line, self.key)


def _rebuild_data_format_error(path, problem, line, key):
    return DataFormatError(path, problem, line=line, key=key)


class OutputError(ValueError):
    """An output the workbench refuses to write (not its own, an input of the run, locked).
    ``str(err)`` reads ``PATH: PROBLEM``."""

    def __init__(self, path: str | Path, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self):
        return OutputError, (str(self.path), self.problem)


# Rotations read from files are checked to this tolerance on |R^T R - I|, then projected onto
# the nearest rotation. Real files are far from exact: BOP's LM-O ground truth (scene 000002)
# has a median error of 2e-4 and a maximum of 9.4e-3. A reflection, a scaled or a garbage
# matrix is still caught.
FILE_ROTATION_ATOL = 2e-2


def read_text(path: str | Path, what: str = "file") -> str:
    """A UTF-8 text file; missing, unreadable or not UTF-8 is a DataFormatError."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, f"{what} not found")
    try:
        data = path.read_bytes()
    except OSError as err:
        raise DataFormatError(path, f"cannot read: {err.strerror}") from err
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        line = data[: err.start].count(b"\n") + 1
        raise DataFormatError(path, f"not UTF-8 text (byte {err.start})", line=line) from err


def read_json(path: str | Path) -> Any:
    """Parse a JSON file; a missing file, text that is not UTF-8, bad JSON or nesting too
    deep to parse are a DataFormatError with the line. (NaN, Infinity and numbers beyond
    float range parse as floats: the field checks of each reader reject them by name.)"""
    path = Path(path)
    text = read_text(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise DataFormatError(path, f"invalid JSON: {err.msg}", line=err.lineno) from err
    except ValueError as err:
        raise DataFormatError(path, f"invalid JSON: {err}") from err
    except RecursionError as err:
        raise DataFormatError(path, "invalid JSON: nested too deeply") from err
    return data
