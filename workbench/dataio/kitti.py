"""KITTI object (label_2, calib) and tracking (label_02) files.

Boxes are in KITTI's rectified camera frame (x right, y down, z forward): location is the
bottom centre, dimensions are h, w, l, rotation_y turns about the camera's y axis. As a
``Box3D`` the box axes are (length, height, width): centre = location - (0, h/2, 0),
size = (l, h, w), R = Ry(rotation_y).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.errors import DataFormatError
from workbench.dataio.textfiles import expect_fields, parse_floats, read_lines
from workbench.structs import Box3D, Camera, Intrinsics
from workbench.transforms import invert_pose, pose_from_Rt

OBJECT_COLUMNS = (
    "type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2",
    "h", "w", "l", "x", "y", "z", "rotation_y", "score",
)  # fmt: skip
CALIB_SHAPES = {"P0": (3, 4), "P1": (3, 4), "P2": (3, 4), "P3": (3, 4), "R0_rect": (3, 3),
                "Tr_velo_to_cam": (3, 4), "Tr_imu_to_velo": (3, 4)}  # fmt: skip
_CALIB_ALIASES = {
    "R_rect": "R0_rect",
    "Tr_velo_cam": "Tr_velo_to_cam",
    "Tr_imu_velo": "Tr_imu_to_velo",
}


def _object_row(path: Path, line: int, fields: list[str]) -> dict:
    values = parse_floats(path, line, fields[1:], "label values")
    if not np.all(np.isfinite(values[:14])):
        column = OBJECT_COLUMNS[1 + int(np.flatnonzero(~np.isfinite(values[:14]))[0])]
        raise DataFormatError(path, f"{column} is not finite", line=line)
    row = dict(zip(OBJECT_COLUMNS[1:15], values[:14], strict=True))
    row["type"] = fields[0]
    if row["occluded"] != int(row["occluded"]):
        raise DataFormatError(
            path, f"occluded must be an integer state (0-3, -1), got {row['occluded']}", line=line
        )
    row["occluded"] = int(row["occluded"])
    row["score"] = float(values[14]) if len(values) == 15 else math.nan
    if row["type"] != "DontCare" and (row["x2"] < row["x1"] or row["y2"] < row["y1"]):
        raise DataFormatError(path, "2D box has x2 < x1 or y2 < y1", line=line)
    if row["type"] != "DontCare":  # DontCare regions carry -1 dimensions by convention
        for name in ("h", "w", "l"):
            if not row[name] > 0:
                raise DataFormatError(path, f"{row['type']}: dimension {name} must be positive, got {row[name]}", line=line)  # fmt: skip
    return row


def read_object_labels(path: str | Path) -> pd.DataFrame:
    """label_2/NNNNNN.txt -> one row per object (OBJECT_COLUMNS); 15 fields, 16 with score."""
    path = Path(path)
    rows = []
    for line, fields in read_lines(path, comment=""):
        expect_fields(path, line, fields, (15, 16), "KITTI object label")
        rows.append(_object_row(path, line, fields))
    return pd.DataFrame(rows, columns=list(OBJECT_COLUMNS))


def read_tracking_labels(path: str | Path) -> pd.DataFrame:
    """label_02/SSSS.txt -> rows with frame, track_id and OBJECT_COLUMNS; 17 fields, 18 with score.

    DontCare regions carry track_id -1.
    """
    path = Path(path)
    rows = []
    for line, fields in read_lines(path, comment=""):
        expect_fields(path, line, fields, (17, 18), "KITTI tracking label")
        try:
            frame, track_id = int(fields[0]), int(fields[1])
        except ValueError as err:
            raise DataFormatError(path, f"frame / track id: {err}", line=line) from err
        row = _object_row(path, line, fields[2:])
        row["frame"], row["track_id"] = frame, track_id
        rows.append(row)
    return pd.DataFrame(rows, columns=["frame", "track_id", *OBJECT_COLUMNS])


def read_calib(path: str | Path) -> dict[str, np.ndarray]:
    """calib file -> {'P0'..'P3': (3, 4), 'R0_rect': (3, 3), 'Tr_velo_to_cam': (3, 4), ...}.

    Accepts the object ('R0_rect: ...') and tracking ('R_rect ...') spellings.
    """
    path = Path(path)
    calib: dict[str, np.ndarray] = {}
    for line, fields in read_lines(path, comment=""):
        name = fields[0].rstrip(":")
        name = _CALIB_ALIASES.get(name, name)
        values = parse_floats(path, line, fields[1:], name, finite=True)
        shape = CALIB_SHAPES.get(name)
        if shape is None:
            calib[name] = values
            continue
        if values.size != shape[0] * shape[1]:
            raise DataFormatError(
                path, f"{name} has {values.size} values, expected {shape[0] * shape[1]}", line=line
            )
        calib[name] = values.reshape(shape)
    if "P2" not in calib:
        raise DataFormatError(path, "missing projection matrix", key="P2")
    return calib


def box_from_kitti(
    h: float,
    w: float,
    l: float,  # noqa: E741 (KITTI's own name for the length)
    x: float,
    y: float,
    z: float,
    rotation_y: float,
) -> Box3D:
    """KITTI dimensions / bottom-centre location / rotation_y -> Box3D in the rectified camera frame."""
    c, s = math.cos(rotation_y), math.sin(rotation_y)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return Box3D([x, y - h / 2.0, z], [l, h, w], R)


def boxes_from_labels(labels: pd.DataFrame) -> list[Box3D]:
    """Box3D per non-DontCare row of a label table, in row order."""
    return [
        box_from_kitti(r.h, r.w, r.l, r.x, r.y, r.z, r.rotation_y)
        for r in labels.itertuples(index=False)
        if r.type != "DontCare"
    ]


def camera_from_projection(P: np.ndarray, width: int, height: int) -> Camera:
    """A rectified KITTI projection matrix P = K [I | t] as a Camera whose world frame is
    the rectified reference camera (cam 0)."""
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (3, 4):
        raise ValueError(f"projection matrix: expected (3, 4), got {P.shape}")
    K = P[:, :3]
    t = np.linalg.solve(K, P[:, 3])
    T_cam_from_rect = pose_from_Rt(np.eye(3), t)
    return Camera(
        Intrinsics.from_K(K, width, height), T_world_from_cam=invert_pose(T_cam_from_rect)
    )


# The rectified camera frame (x right, y down, z forward) from the upright tables' frame
# (x right, y forward, z up): (x, y, z)_rect = (x, -z, y)_up.
RECT_FROM_UPRIGHT = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])


def upright_tracking_table(labels: pd.DataFrame) -> pd.DataFrame:
    """Tracking labels (non-DontCare rows) as upright boxes in a z-up frame, the convention of
    the workbench's box tables and tracker: (x, y, z)_up = (x, z, -y)_camera (right-handed),
    the centre lifted from KITTI's bottom centre by h / 2, size (l, w, h) along the box's
    own axes, and yaw = -rotation_y (a turn about the camera's down axis is a turn the
    other way about up). Columns: frame_id, track_id, class, cx, cy, cz, sx, sy, sz, yaw."""
    rows = labels[labels["type"] != "DontCare"]
    return pd.DataFrame(
        {
            "frame_id": rows["frame"].to_numpy(np.int64),
            "track_id": rows["track_id"].to_numpy(np.int64),
            "class": rows["type"].to_numpy(object),
            "cx": rows["x"].to_numpy(float),
            "cy": rows["z"].to_numpy(float),
            "cz": -(rows["y"].to_numpy(float) - rows["h"].to_numpy(float) / 2),
            "sx": rows["l"].to_numpy(float),
            "sy": rows["w"].to_numpy(float),
            "sz": rows["h"].to_numpy(float),
            "yaw": -rows["rotation_y"].to_numpy(float),
        }
    )
