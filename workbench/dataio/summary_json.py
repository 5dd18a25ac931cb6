"""Summaries as strict, readable JSON: what a person and any JSON parser read back.

``summary_text(summary)`` turns numpy scalars and arrays into Python numbers and lists,
writes floats with at most 12 significant digits (so that ``1.0000000000000002`` reads
``1.0``, while counts and seconds keep every digit that means something), and writes a
value that could not be measured (NaN, an infinity) as ``null``: Python's ``json`` would
write the bare ``NaN`` that strict parsers refuse.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

SIGNIFICANT_DIGITS = 12


def json_ready(value: Any) -> Any:
    """``value`` with every number as a finite Python float or int, or None where it is not
    finite; dicts, lists, tuples and arrays walked; paths and other objects as text."""
    if isinstance(value, dict):
        return {str(key): json_ready(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(item) for item in value]
    if isinstance(value, np.ndarray):
        return [json_ready(item) for item in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        if not math.isfinite(value):
            return None
        return float(f"{value:.{SIGNIFICANT_DIGITS}g}")
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, Path):
        return str(value)
    return str(value)


def summary_text(summary: dict) -> str:
    """``summary`` as indented, strict JSON text (``json_ready``), ending in a newline."""
    return json.dumps(json_ready(summary), indent=2, allow_nan=False) + "\n"


def measured(value: Any, spec: str, unit: str = "", missing: str = "not measured") -> str:
    """``value`` formatted with ``spec`` and ``unit`` for a person, or ``missing`` where it is
    None or not finite (nothing to measure): never "nan" on a screen."""
    if value is None:
        return missing
    value = float(value)
    if not math.isfinite(value):
        return missing
    return f"{value:{spec}}{unit}"
