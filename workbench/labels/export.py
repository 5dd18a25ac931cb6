"""The label stage's exports as data: COCO detection + keypoint JSON of the kept labels and
singleshotpose text lines (``dataio.label_dataset`` writes them to disk).

COCO measures pixels from the top-left pixel's corner, the workbench from its centre: the
shift is applied here, once, by ``image_boxes.boxes_to_coco`` (and undone by the readers).

singleshotpose (Tekin et al.) labels are 21 numbers per object and image: class index,
centroid (x, y), the 8 corners in their order, then the x and y ranges of those points, all
normalised by the image size. Their corner order (from ``get_3D_corners``: min/max over x,
then y, then z) differs from ours; SSP_CORNER_ORDER maps it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from workbench.image_boxes import PIXEL_CENTRE_TO_CORNER, boxes_to_coco
from workbench.transforms import is_rigid_transform

# singleshotpose corner k is our corner SSP_CORNER_ORDER[k] (signs -,-,-; -,-,+; -,+,-; ...).
SSP_CORNER_ORDER = (0, 4, 3, 7, 1, 5, 2, 6)
KEYPOINT_NAMES = [f"corner{k}" for k in range(8)] + ["centre"]


def coco_dict(scene, frame_labels: pd.DataFrame, classes: list[str], file_name=None) -> dict:
    """COCO detection + keypoint JSON of the kept labels, as pycocotools and FiftyOne read it.

    Every frame with a valid pose is an image (frames without a kept label included, so a
    detector run over all frames evaluates); ``file_name(frame)`` names its image (default:
    the scene folder's relative path). Per annotation: ``bbox`` the object's visible box
    (the tight box of its pixels, BOP's bbox_visib), ``bbox_obj`` the projected 3D box's
    extent (BOP's bbox_obj), both in COCO's corner convention (``image_boxes.boxes_to_coco``);
    ``area`` the visible pixel count; ``keypoints`` the 9 control points, corner convention,
    with flags 2 (seen) or 1 (off the image or occluded)."""
    file_name = file_name or (lambda frame: frame.color_path)
    categories = [
        {"id": k + 1, "name": name, "supercategory": "", "keypoints": KEYPOINT_NAMES, "skeleton": []}
        for k, name in enumerate(classes)
    ]  # fmt: skip
    images = [
        {"id": int(f.frame_id), "file_name": file_name(f), "width": f.camera.intrinsics.width,
         "height": f.camera.intrinsics.height}
        for f in scene.frames
        if f.valid and is_rigid_transform(f.camera.T_world_from_cam)
    ]  # fmt: skip
    listed = {image["id"] for image in images}
    kept = frame_labels[frame_labels["kept"] & frame_labels["frame_id"].isin(listed)]
    annotations = []
    if len(kept):
        visible = boxes_to_coco(kept[["vis_x1", "vis_y1", "vis_x2", "vis_y2"]].to_numpy(np.float64))
        projected = boxes_to_coco(kept[["x1", "y1", "x2", "y2"]].to_numpy(np.float64))
    for n, row in enumerate(kept.to_dict("records"), start=1):
        keypoints = []
        for k in range(9):
            u, v = (float(row[f"{a}{k}"]) + PIXEL_CENTRE_TO_CORNER for a in "uv")
            keypoints += [u, v, int(row[f"kv{k}"])]
        annotations.append(
            {"id": n, "image_id": int(row["frame_id"]), "category_id": classes.index(row["class"]) + 1,
             "bbox": visible[n - 1].tolist(), "bbox_obj": projected[n - 1].tolist(),
             "area": float(row["visible_pixels"]), "iscrowd": 0, "keypoints": keypoints,
             "num_keypoints": sum(1 for k in range(9) if row[f"kv{k}"] > 0), "object_id": int(row["object_id"])}
        )  # fmt: skip
    return {"images": images, "annotations": annotations, "categories": categories}


def singleshotpose_lines(
    frame_labels: pd.DataFrame, scene, classes: list[str]
) -> dict[int, list[str]]:
    """frame id -> singleshotpose label lines of its kept labels: class index, centroid, the 8
    corners in their order, x and y ranges, normalised by the image size."""
    frames = {f.frame_id: f for f in scene.frames}
    out: dict[int, list[str]] = {}
    kept = frame_labels[frame_labels["kept"]]
    for row in kept.to_dict("records"):
        K = frames[int(row["frame_id"])].camera.intrinsics
        u = np.array([row[f"u{k}"] for k in range(9)]) / K.width
        v = np.array([row[f"v{k}"] for k in range(9)]) / K.height
        values = [classes.index(row["class"])]
        for k in (8, *SSP_CORNER_ORDER):
            values += [u[k], v[k]]
        values += [u.max() - u.min(), v.max() - v.min()]
        out.setdefault(int(row["frame_id"]), []).append(
            " ".join([str(values[0])] + [f"{x:.6f}" for x in values[1:]])
        )
    return out
