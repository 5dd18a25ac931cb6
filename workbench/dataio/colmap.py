"""COLMAP text models: cameras.txt, images.txt, points3D.txt.

COLMAP stores cam_from_world poses as (qw qx qy qz tx ty tz) and puts pixel (0, 0) at the
corner of the top-left pixel; OpenCV (and the workbench) put it at that pixel's centre, so
principal points are shifted by -0.5 px on reading. Supported camera models are those that
map onto OpenCV's 5-coefficient model (``workbench.colmap_cameras``): SIMPLE_PINHOLE,
PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, and FULL_OPENCV without its rational terms.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.colmap_cameras import CAMERA_MODELS, camera_from_params
from workbench.dataio.checks import confined_path
from workbench.dataio.errors import DataFormatError, read_text
from workbench.dataio.textfiles import parse_floats, parse_int, read_lines
from workbench.structs import Camera, Distortion, Frame, Intrinsics, Mesh, Scene
from workbench.transforms import invert_pose, pose_from_Rt, quat_to_matrix


@dataclass(frozen=True)
class ColmapModel:
    """A COLMAP text model: cameras by id, the registered images (poses as T_world_from_cam) and
    the sparse points."""

    cameras: dict[int, tuple[Intrinsics, Distortion]]
    images: (
        pd.DataFrame
    )  # image_id, name, camera_id, T_world_from_cam (16 floats), n_points2d, line
    points3d: pd.DataFrame  # point_id, x, y, z, r, g, b, error, track_length
    model_dir: Path | None = None  # where images.txt was read (for errors naming it)

    def frames(self) -> list[Frame]:
        """The registered images as Frames (frame id = image id, colour path = image name)."""
        frames = []
        for row in self.images.itertuples(index=False):
            intrinsics, distortion = self.cameras[row.camera_id]
            T = np.asarray(row.T_world_from_cam).reshape(4, 4)
            frames.append(
                Frame(int(row.image_id), Camera(intrinsics, distortion, T), 0.0, str(row.name))
            )
        return frames

    def to_scene(self, name: str, image_root: str | Path | None = None) -> Scene:
        """A Scene with the registered images as frames and the sparse points as a
        vertex-only mesh (coloured). With ``image_root``, every image name must stay inside
        it (no absolute paths, no '..', no symbolic links out)."""
        if image_root is not None:
            source = (self.model_dir or Path(".")) / "images.txt"
            lines = self.images["line"] if "line" in self.images else [None] * len(self.images)
            for name, line in zip(self.images["name"], lines, strict=True):
                confined_path(image_root, name, source, line=None if line is None else int(line))
        pts = self.points3d
        mesh = Mesh(
            pts[["x", "y", "z"]].to_numpy(),
            np.zeros((0, 3), np.int64),
            pts[["r", "g", "b"]].to_numpy().astype(np.uint8),
        )
        return Scene(
            name, mesh, tuple(self.frames()), source="colmap", up_axis="-y", root=image_root
        )


def read_cameras_txt(path: str | Path) -> dict[int, tuple[Intrinsics, Distortion]]:
    """cameras.txt -> camera id -> (Intrinsics, Distortion), principal points moved to the pixel-
    centre convention."""
    path = Path(path)
    cameras = {}
    for line, fields in read_lines(path):
        if len(fields) < 4:
            raise DataFormatError(
                path,
                f"camera line has {len(fields)} fields, expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]",
                line=line,
            )
        model = fields[1]
        if model not in CAMERA_MODELS:
            raise DataFormatError(
                path,
                f"camera model {model} is not supported (supported: {', '.join(CAMERA_MODELS)})",
                line=line,
            )
        params = parse_floats(path, line, fields[4:], "camera parameters")
        if len(params) != CAMERA_MODELS[model]:
            raise DataFormatError(
                path,
                f"{model} takes {CAMERA_MODELS[model]} parameters, got {len(params)}",
                line=line,
            )
        camera_id = parse_int(path, line, fields[0], "camera id")
        width = parse_int(path, line, fields[2], "width")
        height = parse_int(path, line, fields[3], "height")
        if camera_id in cameras:
            raise DataFormatError(path, f"camera id {camera_id} appears twice", line=line)
        try:
            cameras[camera_id] = camera_from_params(model, width, height, params)
        except ValueError as err:
            raise DataFormatError(path, str(err), line=line) from err
    return cameras


def read_images_txt(path: str | Path, cameras: dict | None = None) -> pd.DataFrame:
    """images.txt: two lines per image; the second (2D points) may be empty."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, "file not found")
    rows = []
    seen: set[int] = set()
    lines = read_text(path).splitlines()
    number = 0
    while number < len(lines):
        text = lines[number].strip()
        number += 1
        if not text or text.startswith("#"):
            continue
        fields = text.split()
        image_line = number
        if len(fields) < 10:
            raise DataFormatError(
                path,
                f"image line has {len(fields)} fields, expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME",
                line=number,
            )
        values = parse_floats(path, number, fields[1:8], "pose")
        qw, qx, qy, qz = values[:4]
        norm = float(np.linalg.norm(values[:4]))
        if not np.isfinite(norm) or abs(norm - 1.0) > 1e-3:
            raise DataFormatError(
                path, f"quaternion norm {norm:.6g} is not 1 (not a rotation)", line=number
            )
        if not np.all(np.isfinite(values[4:7])):
            raise DataFormatError(path, "translation is not finite", line=number)
        image_id = parse_int(path, number, fields[0], "image id")
        if image_id in seen:
            raise DataFormatError(path, f"image id {image_id} appears twice", line=number)
        seen.add(image_id)
        T_cam_from_world = pose_from_Rt(quat_to_matrix([qx, qy, qz, qw]), values[4:7])
        camera_id = parse_int(path, number, fields[8], "camera id")
        if cameras is not None and camera_id not in cameras:
            raise DataFormatError(path, f"camera id {camera_id} is not in cameras.txt", line=number)
        points_line = lines[number].strip() if number < len(lines) else ""
        number += 1
        n_points = len(points_line.split()) // 3
        rows.append(
            {
                "image_id": image_id,
                "name": " ".join(fields[9:]),
                "camera_id": camera_id,
                "T_world_from_cam": invert_pose(T_cam_from_world).reshape(16).tolist(),
                "n_points2d": n_points,
                "line": image_line,
            }
        )
    return pd.DataFrame(
        rows, columns=["image_id", "name", "camera_id", "T_world_from_cam", "n_points2d", "line"]
    )


def read_points3d_txt(path: str | Path) -> pd.DataFrame:
    """points3D.txt -> point_id, x, y, z, r, g, b, error, track_length."""
    path = Path(path)
    rows = []
    for line, fields in read_lines(path):
        if len(fields) < 8 or (len(fields) - 8) % 2:
            raise DataFormatError(
                path,
                f"point line has {len(fields)} fields, expected POINT3D_ID X Y Z R G B ERROR TRACK[]",
                line=line,
            )
        values = parse_floats(path, line, fields[1:8], "point", finite=True)
        colour = values[3:6]
        if np.any((colour < 0) | (colour > 255) | (colour != np.round(colour))):
            raise DataFormatError(path, f"point colour R G B must be integers in 0-255, got {fields[4:7]}", line=line)  # fmt: skip
        rows.append(
            (
                parse_int(path, line, fields[0], "point id"),
                *values[:3],
                *values[3:6].astype(int),
                values[6],
                (len(fields) - 8) // 2,
            )
        )
    return pd.DataFrame(
        rows, columns=["point_id", "x", "y", "z", "r", "g", "b", "error", "track_length"]
    )


def read_colmap_model(model_dir: str | Path) -> ColmapModel:
    """cameras.txt, images.txt and (when present) points3D.txt of a sparse model folder."""
    model_dir = Path(model_dir)
    cameras = read_cameras_txt(model_dir / "cameras.txt")
    images = read_images_txt(model_dir / "images.txt", cameras)
    points_path = model_dir / "points3D.txt"
    if points_path.exists():
        points = read_points3d_txt(points_path)
    else:
        points = pd.DataFrame(
            columns=["point_id", "x", "y", "z", "r", "g", "b", "error", "track_length"]
        )
    return ColmapModel(cameras, images, points, model_dir)


@contextlib.contextmanager
def colmap_workspace(paths: list[Path]):
    """A temporary COLMAP workspace (removed on exit) with copies of the image files
    ``paths`` under ``images/`` as 000000.EXT, 000001.EXT, ... (COLMAP writes its database
    and sparse models beside them). Yields (workspace, image folder, image names)."""
    with tempfile.TemporaryDirectory(prefix="workbench-colmap-") as work:
        work = Path(work)
        image_dir = work / "images"
        image_dir.mkdir()
        names = []
        for i, path in enumerate(paths):
            names.append(f"{i:06d}{Path(path).suffix.lower()}")
            shutil.copyfile(path, image_dir / names[-1])
        yield work, image_dir, names
