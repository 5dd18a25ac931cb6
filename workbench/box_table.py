"""The box table every stage writes (truth, labels, lifted objects): one row per box with
scene, object_id, class, cx, cy, cz, sx, sy, sz, yaw, R (9 floats, row-major world_from_box).

``yaw`` is the rotation about +z for upright boxes and NaN for boxes that are not upright
(R is always authoritative)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from workbench.structs import Box3D

BOX_COLUMNS = ("scene", "object_id", "class", "cx", "cy", "cz", "sx", "sy", "sz", "yaw", "R")


def boxes_to_table(
    boxes: Sequence[Box3D], scene: str, object_ids: Sequence[int], classes: Sequence[str], **extra
) -> pd.DataFrame:
    """Box3D list -> DataFrame with BOX_COLUMNS (plus any ``extra`` equal-length columns)."""
    n = len(boxes)
    if len(object_ids) != n or len(classes) != n:
        raise ValueError(
            f"boxes_to_table: {n} boxes, {len(object_ids)} ids, {len(classes)} classes"
        )
    rows = {
        "scene": [scene] * n,
        "object_id": np.asarray(object_ids, dtype=np.int64),
        "class": [str(c) for c in classes],
        "cx": [b.center[0] for b in boxes],
        "cy": [b.center[1] for b in boxes],
        "cz": [b.center[2] for b in boxes],
        "sx": [b.size[0] for b in boxes],
        "sy": [b.size[1] for b in boxes],
        "sz": [b.size[2] for b in boxes],
        "yaw": [b.yaw if b.is_upright() else math.nan for b in boxes],
        "R": [b.R.reshape(9).tolist() for b in boxes],
    }
    for key, values in extra.items():
        if len(values) != n:
            raise ValueError(
                f"boxes_to_table: column {key!r} has {len(values)} values for {n} boxes"
            )
        rows[key] = list(values)
    return pd.DataFrame(rows)


def boxes_from_table(table: pd.DataFrame, source: str = "table") -> list[Box3D]:
    """DataFrame with BOX_COLUMNS -> Box3D list; errors name the source, row and column."""
    missing = [c for c in ("cx", "cy", "cz", "sx", "sy", "sz", "R") if c not in table.columns]
    if missing:
        raise ValueError(f"{source}: missing columns {missing}")
    boxes = []
    for i, row in enumerate(table.itertuples(index=False)):
        R = np.asarray(row.R, dtype=np.float64)
        if R.size != 9:
            raise ValueError(f"{source}: row {i} column R has {R.size} values, expected 9")
        try:
            boxes.append(Box3D([row.cx, row.cy, row.cz], [row.sx, row.sy, row.sz], R.reshape(3, 3)))
        except ValueError as err:
            raise ValueError(f"{source}: row {i}: {err}") from err
    return boxes
