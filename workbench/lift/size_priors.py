"""Class size priors: the mean and spread of each class's box, learned from scenes' truth.

A depth image sees an object's near side only; the geometric lifting (``lift.object_points``)
completes the hidden side from the class's expected footprint. The priors are measured on
training scenes' truth boxes (``priors_from_truth``), written beside a run
(``dataio.size_priors_file``) and never hard-coded. Sizes are upright: ``length`` >=
``width`` (the footprint's long and short sides, whatever the object's yaw) and ``height``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from workbench.structs import ClassSize, SizePriors

__all__ = ["ClassSize", "SizePriors", "priors_from_truth", "upright_sizes"]


def upright_sizes(table: pd.DataFrame) -> np.ndarray:
    """(N, 3) length >= width, height of a box table's upright boxes (sx, sy, sz)."""
    sx, sy, sz = (table[k].to_numpy(np.float64) for k in ("sx", "sy", "sz"))
    return np.column_stack([np.maximum(sx, sy), np.minimum(sx, sy), sz])


def priors_from_truth(tables: list[pd.DataFrame], sources: tuple[str, ...] = ()) -> SizePriors:
    """The size priors of truth box tables (columns class, sx, sy, sz), pooled.

    Raises:
        ValueError: no table has a box, or a size is not finite and positive.
    """
    pooled = pd.concat([t[["class", "sx", "sy", "sz"]] for t in tables], ignore_index=True)
    if not len(pooled):
        raise ValueError("priors_from_truth: the truth tables hold no box")
    sizes = upright_sizes(pooled)
    if not (np.all(np.isfinite(sizes)) and np.all(sizes > 0)):
        raise ValueError("priors_from_truth: a truth box size is not finite and positive")
    names = pooled["class"].astype(str).to_numpy()
    classes = {}
    for name in sorted(set(names)):
        values = sizes[names == name]
        classes[name] = ClassSize(values.mean(axis=0), values.std(axis=0), len(values))
    return SizePriors(classes, tuple(sources))
