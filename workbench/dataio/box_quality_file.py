"""Box quality files (``lift.box_quality``): JSON, read with every field checked.

{"written_by": "workbench box quality", "iou": 0.5, "regularisation": 0.1,
 "classes": [...], "size_means": [[L, W, H], ...], "features": [...], "mean": [...],
 "std": [...], "weights": [...], "bias": b, "sources": [...], "validation": {...}}
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.dataio.atomic import is_workbench_json, owned_file
from workbench.dataio.checks import as_dict, as_float, as_list, as_str
from workbench.dataio.errors import DataFormatError, read_json
from workbench.dataio.summary_json import summary_text
from workbench.structs import BoxQuality

WRITTEN_BY = "workbench box quality"


def box_quality_text(quality: BoxQuality) -> str:
    """The file's JSON text (strict JSON)."""
    return summary_text({
        "written_by": WRITTEN_BY, "iou": quality.iou, "regularisation": quality.regularisation,
        "classes": list(quality.classes), "size_means": quality.size_means.tolist(),
        "features": list(quality.features), "mean": quality.mean.tolist(), "std": quality.std.tolist(),
        "weights": quality.weights.tolist(), "bias": quality.bias,
        "sources": list(quality.sources), "validation": quality.validation,
    })  # fmt: skip


def write_box_quality(path: str | Path, quality: BoxQuality, inputs=()) -> Path:
    """Write ``quality`` to ``path`` (owned: only a file the workbench wrote is replaced;
    atomic)."""
    with owned_file(path, inputs, is_workbench_json, "--out", "box quality file") as tmp:
        tmp.write_text(box_quality_text(quality))
    return Path(path)


def read_box_quality(path: str | Path) -> BoxQuality:
    """A box quality file, every field checked.

    Raises:
        DataFormatError: naming the file, the key and the problem.
    """
    path = Path(path)
    data = as_dict(path, read_json(path))
    if data.get("written_by") != WRITTEN_BY:
        raise DataFormatError(path, f"not a box quality file (written_by is not {WRITTEN_BY!r})", key="written_by")  # fmt: skip
    classes = tuple(as_str(path, c, key="classes") for c in as_list(path, data.get("classes"), key="classes"))  # fmt: skip
    features = tuple(as_str(path, f, key="features") for f in as_list(path, data.get("features"), key="features"))  # fmt: skip
    if not classes or len(set(classes)) != len(classes):
        raise DataFormatError(path, "expected distinct class names", key="classes")

    def numbers(key: str, n: int, positive: bool = False) -> np.ndarray:
        items = as_list(path, data.get(key), key=key)
        if len(items) != n:
            raise DataFormatError(path, f"expected {n} numbers (one per feature), got {len(items)}", key=key)  # fmt: skip
        return np.array([as_float(path, v, key=key, positive=positive) for v in items])

    sizes = as_list(path, data.get("size_means"), key="size_means")
    if len(sizes) != len(classes):
        raise DataFormatError(path, f"expected one size per class ({len(classes)}), got {len(sizes)}", key="size_means")  # fmt: skip
    size_means = np.array([[as_float(path, v, key="size_means", positive=True) for v in as_list(path, s, key="size_means")] for s in sizes])  # fmt: skip
    if size_means.shape != (len(classes), 3):
        raise DataFormatError(path, "expected (length, width, height) per class", key="size_means")
    sources = tuple(as_str(path, s, key="sources") for s in as_list(path, data.get("sources", []), key="sources"))  # fmt: skip
    return BoxQuality(
        classes, features, numbers("mean", len(features)), numbers("std", len(features), positive=True),
        numbers("weights", len(features)), as_float(path, data.get("bias"), key="bias"), size_means,
        as_float(path, data.get("iou"), key="iou", positive=True), as_float(path, data.get("regularisation"), key="regularisation", positive=True),
        sources, as_dict(path, data.get("validation", {}), key="validation"),
    )  # fmt: skip
