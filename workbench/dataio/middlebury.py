"""Middlebury multi-view stereo camera files (``*_par.txt``, Seitz et al. 2006).

The first line is the number of images; each following line is
``name k11 k12 k13 k21 k22 k23 k31 k32 k33 r11 r12 r13 r21 r22 r23 r31 r32 r33 t1 t2 t3``
with P = K [R | t] mapping world points to pixels: R, t are cam_from_world. The files do
not state the image size, so it is given (640 x 480 for the temple and dino sets).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.errors import DataFormatError
from workbench.dataio.textfiles import parse_floats, parse_int, read_lines
from workbench.structs import Camera, Intrinsics
from workbench.transforms import invert_pose, is_rotation, pose_from_Rt


def read_middlebury_cameras(path: str | Path, width: int = 640, height: int = 480) -> pd.DataFrame:
    """One row per image: name, camera (Camera with T_world_from_cam), in file order."""
    path = Path(path)
    lines = list(read_lines(path, comment=""))
    if not lines:
        raise DataFormatError(path, "empty camera file")
    first, head = lines[0]
    if len(head) != 1:
        raise DataFormatError(path, "the first line must hold the number of images", line=first)
    count = parse_int(path, first, head[0], "the number of images")
    rows = []
    for number, fields in lines[1:]:
        if len(fields) != 22:
            raise DataFormatError(
                path, f"expected a name and 21 numbers, got {len(fields)} fields", line=number
            )
        values = parse_floats(path, number, fields[1:], finite=True)
        K = np.array(values[:9]).reshape(3, 3)
        R = np.array(values[9:18]).reshape(3, 3)
        if not is_rotation(R, atol=1e-5):
            raise DataFormatError(path, "R is not a rotation", line=number)
        try:
            intrinsics = Intrinsics.from_K(K, width, height)
        except ValueError as err:
            raise DataFormatError(path, str(err), line=number) from err
        T_world_from_cam = invert_pose(pose_from_Rt(R, values[18:21]))
        rows.append(
            {"name": fields[0], "camera": Camera(intrinsics, T_world_from_cam=T_world_from_cam)}
        )
    if len(rows) != count:
        raise DataFormatError(path, f"the first line says {count} images, the file has {len(rows)}")
    return pd.DataFrame(rows)
