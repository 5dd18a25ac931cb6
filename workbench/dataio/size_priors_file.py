"""Size priors files (``lift.size_priors``): JSON, read with every field checked.

{"written_by": "workbench size priors", "sources": [...],
 "classes": {"bucket": {"mean": [L, W, H], "std": [L, W, H], "count": 12}, ...}}
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.dataio.atomic import is_workbench_json, owned_file
from workbench.dataio.checks import as_dict, as_float, as_int, as_list, as_str
from workbench.dataio.errors import DataFormatError, read_json
from workbench.dataio.summary_json import summary_text
from workbench.structs import ClassSize, SizePriors

WRITTEN_BY = "workbench size priors"


def size_priors_text(priors: SizePriors) -> str:
    """The priors file's JSON text (strict JSON, classes in name order)."""
    classes = {
        name: {"mean": s.mean.tolist(), "std": s.std.tolist(), "count": int(s.count)}
        for name, s in sorted(priors.classes.items())
    }
    return summary_text({"written_by": WRITTEN_BY, "sources": list(priors.sources), "classes": classes})  # fmt: skip


def write_size_priors(path: str | Path, priors: SizePriors, inputs=()) -> Path:
    """Write ``priors`` to ``path`` (owned: only a priors file the workbench wrote is
    replaced; atomic)."""
    with owned_file(path, inputs, is_workbench_json, "--out", "size priors file") as tmp:
        tmp.write_text(size_priors_text(priors))
    return Path(path)


def read_size_priors(path: str | Path) -> SizePriors:
    """A priors file, every class's mean, std and count checked.

    Raises:
        DataFormatError: naming the file, the key and the problem.
    """
    path = Path(path)
    data = as_dict(path, read_json(path))
    if data.get("written_by") != WRITTEN_BY:
        raise DataFormatError(path, f"not a size priors file (written_by is not {WRITTEN_BY!r})", key="written_by")  # fmt: skip
    classes = {}
    for name, entry in as_dict(path, data.get("classes"), key="classes").items():
        entry = as_dict(path, entry, key=f"classes.{name}")
        values = {}
        for field in ("mean", "std"):
            key = f"classes.{name}.{field}"
            items = as_list(path, entry.get(field), key=key)
            if len(items) != 3:
                raise DataFormatError(path, f"expected 3 numbers (length, width, height), got {len(items)}", key=key)  # fmt: skip
            values[field] = np.array([as_float(path, v, key=key, minimum=0.0) for v in items])
        if not np.all(values["mean"] > 0):
            raise DataFormatError(path, "every mean size must be > 0", key=f"classes.{name}.mean")  # fmt: skip
        if values["mean"][0] < values["mean"][1]:
            raise DataFormatError(path, "length must be >= width", key=f"classes.{name}.mean")  # fmt: skip
        count = as_int(path, entry.get("count"), key=f"classes.{name}.count", minimum=1)
        classes[str(name)] = ClassSize(values["mean"], values["std"], count)
    if not classes:
        raise DataFormatError(path, "no class", key="classes")
    sources = tuple(as_str(path, s, key="sources") for s in as_list(path, data.get("sources", []), key="sources"))  # fmt: skip
    return SizePriors(classes, sources)
