"""Field checks shared by the readers: each returns the value converted or raises a
DataFormatError naming the file, the key / line and the problem.

JSON gives readers values of any type (``"2"`` for 2, ``null`` for an id, ``1e400`` for a
number, ``"chair"`` for a list); these checks turn each into the one type the field has, or
say why not. Paths read from files are confined to their folder here too.
"""

from __future__ import annotations

import math
import numbers
import os
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

import numpy as np

from workbench.dataio.errors import DataFormatError


def _where(key: str | None, line: int | None) -> dict:
    return {"key": key, "line": line}


def as_int(
    path: Path,
    value: Any,
    key: str | None = None,
    line: int | None = None,
    minimum: int | None = None,
    maximum: int | None = None,
) -> int:
    """An integer: a JSON integer, or a float with an integral value (not bool, not NaN)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise DataFormatError(path, f"expected an integer, got {value!r}", **_where(key, line))
    if isinstance(value, numbers.Integral):
        result = int(value)
    else:
        number = float(value)
        if not math.isfinite(number) or number != int(number):
            raise DataFormatError(path, f"expected an integer, got {value!r}", **_where(key, line))
        result = int(number)
    if abs(result) > 2**63 - 1:
        raise DataFormatError(path, f"integer {result} is out of range", **_where(key, line))
    if minimum is not None and result < minimum:
        raise DataFormatError(path, f"must be >= {minimum}, got {result}", **_where(key, line))
    if maximum is not None and result > maximum:
        raise DataFormatError(path, f"must be <= {maximum}, got {result}", **_where(key, line))
    return result


def as_float(
    path: Path,
    value: Any,
    key: str | None = None,
    line: int | None = None,
    positive: bool = False,
    minimum: float | None = None,
) -> float:
    """A finite number (not bool); ``positive`` requires > 0."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise DataFormatError(path, f"expected a number, got {value!r}", **_where(key, line))
    number = float(value)
    if not math.isfinite(number):
        raise DataFormatError(path, f"must be finite, got {value!r}", **_where(key, line))
    if positive and number <= 0:
        raise DataFormatError(path, f"must be > 0, got {number}", **_where(key, line))
    if minimum is not None and number < minimum:
        raise DataFormatError(path, f"must be >= {minimum}, got {number}", **_where(key, line))
    return number


def as_str(path: Path, value: Any, key: str | None = None, line: int | None = None) -> str:
    """A string (not a number, not null)."""
    if not isinstance(value, str):
        raise DataFormatError(path, f"expected a string, got {value!r}", **_where(key, line))
    return value


def as_bool(path: Path, value: Any, key: str | None = None, line: int | None = None) -> bool:
    """true or false (not 0 / 1, not a string)."""
    if not isinstance(value, bool | np.bool_):
        raise DataFormatError(path, f"expected true or false, got {value!r}", **_where(key, line))
    return bool(value)


def as_list(path: Path, value: Any, key: str | None = None, of: type | None = None) -> list:
    """A JSON list (a string is not a list of its letters); ``of`` checks every item's type."""
    if not isinstance(value, list):
        raise DataFormatError(
            path, f"expected a list, got {type(value).__name__} {value!r:.60}", key=key
        )
    if of is not None:
        for i, item in enumerate(value):
            if not isinstance(item, of) or isinstance(item, bool) and of is not bool:
                raise DataFormatError(
                    path, f"item {i} must be a {of.__name__}, got {item!r:.60}", key=key
                )
    return value


def as_dict(path: Path, value: Any, key: str | None = None) -> dict:
    """A JSON object."""
    if not isinstance(value, dict):
        raise DataFormatError(path, f"expected a JSON object, got {type(value).__name__}", key=key)
    return value


def confined_path(
    root: str | Path,
    relative: str,
    source: str | Path,
    key: str | None = None,
    line: int | None = None,
) -> Path:
    """``root / relative`` when it stays inside ``root`` after following symbolic links;
    absolute paths, ``..`` escapes and links out of ``root`` are a DataFormatError naming
    ``source`` (the file the path was read from)."""
    text = str(relative)
    if "\x00" in text:
        raise DataFormatError(source, f"path {text!r} contains a NUL byte", **_where(key, line))
    if os.path.isabs(text) or PureWindowsPath(text).drive or text.startswith("\\"):
        raise DataFormatError(
            source,
            f"path {text!r} is absolute; paths must be relative to {root}",
            **_where(key, line),
        )
    if ".." in PurePosixPath(text.replace("\\", "/")).parts:
        raise DataFormatError(
            source, f"path {text!r} leaves its folder {root} ('..')", **_where(key, line)
        )
    base = Path(root).resolve()
    candidate = (base / text).resolve()
    if candidate != base and base not in candidate.parents:
        raise DataFormatError(
            source,
            f"path {text!r} resolves to {candidate}, outside its folder {base} (a symbolic link?)",
            **_where(key, line),
        )
    return Path(root) / text
