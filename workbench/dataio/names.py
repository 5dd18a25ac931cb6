"""Folder names derived from data (scene names in scene.json, recipe names): one safe path
component each, so that no name can point a writer at another folder."""

from __future__ import annotations

import re
import unicodedata
from pathlib import Path

from workbench.dataio.errors import DataFormatError

MAX_NAME = 120
_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]+")


def safe_component(name: str, source: str | Path = "<name>", key: str | None = "name") -> str:
    """``name`` as a single path component: characters other than letters, digits and
    ``. _ + -`` become ``_``, leading dots and separators are dropped ("." and ".." cannot
    result), at most MAX_NAME characters. A name with nothing usable left is a
    DataFormatError naming ``source``.

    >>> safe_component("../x"), safe_component("/home/me/data"), safe_component("room 1")
    ('x', 'home_me_data', 'room_1')
    """
    if not isinstance(name, str):
        raise DataFormatError(source, f"name must be a string, got {name!r}", key=key)
    text = unicodedata.normalize("NFKC", name)
    cleaned = _UNSAFE.sub("_", text).lstrip("._-").rstrip("._")[:MAX_NAME].rstrip("._")
    if not cleaned or cleaned in (".", ".."):
        raise DataFormatError(
            source, f"name {name!r} gives no usable folder name (letters or digits needed)", key=key
        )
    return cleaned
