"""BOP datasets (https://bop.felk.cvut.cz): scene_gt.json, scene_camera.json,
scene_gt_info.json, models_info.json and PLY models in millimetres.

Everything is converted to metres. Poses are model-to-camera (``cam_R_m2c``, ``cam_t_m2c``);
a frame's camera gets ``T_world_from_cam`` from ``cam_R_w2c`` / ``cam_t_w2c`` when the scene
gives them, else the identity (world = camera frame). BOP boxes are x, y, width, height.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from workbench.dataio.checks import as_dict, as_float, as_int, as_list
from workbench.dataio.errors import FILE_ROTATION_ATOL, DataFormatError, read_json
from workbench.dataio.ply import read_ply_mesh
from workbench.structs import Camera, Intrinsics, Mesh
from workbench.transforms import check_rotation, invert_pose, nearest_rotation, pose_from_Rt

MM = 0.001


def _get(path: Path, mapping: Any, key: str, where: str, length: int | None = None):
    if not isinstance(mapping, dict) or key not in mapping:
        raise DataFormatError(path, "missing key", key=f"{where}.{key}" if where else key)
    value = mapping[key]
    if length is not None:
        if not isinstance(value, list) or len(value) != length:
            raise DataFormatError(
                path, f"expected a list of {length} numbers", key=f"{where}.{key}"
            )
        try:
            value = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise DataFormatError(path, f"not numbers: {err}", key=f"{where}.{key}") from err
        if not np.all(np.isfinite(value)):
            raise DataFormatError(path, "non-finite values", key=f"{where}.{key}")
    return value


def _id_key(path: Path, key: str) -> int:
    """BOP keys its JSON objects by image / object id: decimal integers."""
    if not str(key).strip().isdigit():
        raise DataFormatError(path, f"image ids must be integers, got {key!r}", key=str(key))
    return int(key)


def read_models_info(path: str | Path) -> pd.DataFrame:
    """models_info.json -> one row per obj_id: diameter, min_x/y/z, size_x/y/z in metres."""
    path = Path(path)
    info = as_dict(path, read_json(path))
    rows = []
    for obj_id, entry in info.items():
        row = {"obj_id": _id_key(path, obj_id)}
        for key in ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"):
            row[key] = as_float(path, _get(path, entry, key, obj_id), f"{obj_id}.{key}") * MM
        rows.append(row)
    return pd.DataFrame(rows).sort_values("obj_id", ignore_index=True)


def read_model(models_dir: str | Path, obj_id: int) -> Mesh:
    """models/obj_NNNNNN.ply in metres."""
    mesh, _ = read_ply_mesh(Path(models_dir) / f"obj_{obj_id:06d}.ply", scale=MM)
    return mesh


@dataclass(frozen=True)
class BopScene:
    """One BOP scene: per-image cameras and a table of GT object instances."""

    scene_dir: Path
    cameras: dict[int, Camera]
    depth_scales: dict[int, float]
    gt: pd.DataFrame = field(repr=False)

    def object_pose(self, row: Any) -> np.ndarray:
        """(4, 4) T_cam_from_model of one gt row."""
        return pose_from_Rt(np.asarray(row.R).reshape(3, 3), np.asarray(row.t))


def read_bop_scene(scene_dir: str | Path, width: int = 640, height: int = 480) -> BopScene:
    """Read scene_camera.json, scene_gt.json and (when present) scene_gt_info.json.

    The gt table has one row per (im_id, gt_index): obj_id, R (9 floats), t (3, metres) and,
    with scene_gt_info, bbox_obj / bbox_visib (x, y, w, h), px_count_all, px_count_valid,
    px_count_visib, visib_fract. Image size comes from the dataset's camera.json beside the
    scene's parent folder when found, else ``width`` x ``height``.
    """
    scene_dir = Path(scene_dir)
    for candidate in (scene_dir.parent.parent / "camera.json", scene_dir.parent / "camera.json"):
        if candidate.is_file():
            cam_info = read_json(candidate)
            width = as_int(candidate, _get(candidate, cam_info, "width", ""), "width", minimum=1)
            height = as_int(candidate, _get(candidate, cam_info, "height", ""), "height", minimum=1)
            break
    camera_path = scene_dir / "scene_camera.json"
    cams = as_dict(camera_path, read_json(camera_path))
    cameras, depth_scales = {}, {}
    for im_key, entry in cams.items():
        im_id = _id_key(camera_path, im_key)
        K = _get(camera_path, entry, "cam_K", im_key, 9).reshape(3, 3)
        T = np.eye(4)
        if isinstance(entry, dict) and "cam_R_w2c" in entry:
            R = _get(camera_path, entry, "cam_R_w2c", im_key, 9).reshape(3, 3)
            try:
                check_rotation(R, "cam_R_w2c", FILE_ROTATION_ATOL)
            except ValueError as err:
                raise DataFormatError(
                    camera_path, str(err).split(": ", 1)[-1], key=f"{im_key}.cam_R_w2c"
                ) from err
            R = nearest_rotation(R)
            t = _get(camera_path, entry, "cam_t_w2c", im_key, 3) * MM
            T = invert_pose(pose_from_Rt(R, t))
        try:
            intrinsics = Intrinsics.from_K(K, width, height)
        except ValueError as err:
            raise DataFormatError(camera_path, str(err), key=f"{im_key}.cam_K") from err
        cameras[im_id] = Camera(intrinsics, T_world_from_cam=T)
        depth_scales[im_id] = as_float(
            camera_path, entry.get("depth_scale", 1.0), f"{im_key}.depth_scale", positive=True
        )
    gt_path = scene_dir / "scene_gt.json"
    gt = as_dict(gt_path, read_json(gt_path))
    info_path = scene_dir / "scene_gt_info.json"
    info = as_dict(info_path, read_json(info_path)) if info_path.is_file() else None
    rows = []
    for im_key, instances in gt.items():
        if _id_key(gt_path, im_key) not in cameras:
            raise DataFormatError(gt_path, "image has no entry in scene_camera.json", key=im_key)
        for k, inst in enumerate(as_list(gt_path, instances, im_key)):
            where = f"{im_key}[{k}]"
            R = _get(gt_path, inst, "cam_R_m2c", where, 9)
            try:
                check_rotation(R.reshape(3, 3), "cam_R_m2c", FILE_ROTATION_ATOL)
            except ValueError as err:
                raise DataFormatError(
                    gt_path, str(err).split(": ", 1)[-1], key=f"{where}.cam_R_m2c"
                ) from err
            R = nearest_rotation(R.reshape(3, 3)).reshape(9)
            row = {
                "im_id": int(im_key),
                "gt_index": k,
                "obj_id": as_int(gt_path, _get(gt_path, inst, "obj_id", where), f"{where}.obj_id"),
                "R": R.tolist(),
                "t": (_get(gt_path, inst, "cam_t_m2c", where, 3) * MM).tolist(),
            }
            if info is not None:
                try:
                    entry = info[im_key][k]
                except (KeyError, IndexError, TypeError) as err:
                    raise DataFormatError(
                        info_path, "no entry for this gt instance", key=where
                    ) from err
                row["bbox_obj"] = _get(info_path, entry, "bbox_obj", where, 4).tolist()
                row["bbox_visib"] = _get(info_path, entry, "bbox_visib", where, 4).tolist()
                for key in ("px_count_all", "px_count_valid", "px_count_visib", "visib_fract"):
                    row[key] = as_float(
                        info_path, _get(info_path, entry, key, where), f"{where}.{key}"
                    )
            rows.append(row)
    return BopScene(scene_dir, cameras, depth_scales, pd.DataFrame(rows))


def xywh_to_xyxy(box: Any) -> np.ndarray:
    """(..., 4) BOP boxes x, y, width, height -> x1, y1, x2, y2 (pixels)."""
    box = np.asarray(box, dtype=np.float64)
    return np.concatenate([box[..., :2], box[..., :2] + box[..., 2:]], axis=-1)
