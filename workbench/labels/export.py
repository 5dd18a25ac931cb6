"""The label stage's exports as data: COCO detection + keypoint JSON of the kept labels and
singleshotpose text lines (``dataio.label_dataset`` writes them to disk).

singleshotpose (Tekin et al.) labels are 21 numbers per object and image: class index,
centroid (x, y), the 8 corners in their order, then the x and y ranges of those points, all
normalised by the image size. Their corner order (from ``get_3D_corners``: min/max over x,
then y, then z) differs from ours; SSP_CORNER_ORDER maps it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from workbench.camera import in_image

# singleshotpose corner k is our corner SSP_CORNER_ORDER[k] (signs -,-,-; -,-,+; -,+,-; ...).
SSP_CORNER_ORDER = (0, 4, 3, 7, 1, 5, 2, 6)
KEYPOINT_NAMES = [f"corner{k}" for k in range(8)] + ["centre"]


def coco_dict(scene, frame_labels: pd.DataFrame, classes: list[str]) -> dict:
    """COCO detection + keypoint JSON of the kept labels (bbox from the projected box,
    keypoints the 9 control points; v = 2 inside the image, 1 outside)."""
    categories = [
        {
            "id": k + 1,
            "name": name,
            "supercategory": "",
            "keypoints": KEYPOINT_NAMES,
            "skeleton": [],
        }
        for k, name in enumerate(classes)
    ]
    frames = {f.frame_id: f for f in scene.frames}
    kept = frame_labels[frame_labels["kept"]]
    images, annotations = [], []
    for frame_id in sorted(kept["frame_id"].unique()):
        f = frames[int(frame_id)]
        images.append(
            {
                "id": int(frame_id),
                "file_name": f.color_path,
                "width": f.camera.intrinsics.width,
                "height": f.camera.intrinsics.height,
            }
        )
    for n, row in enumerate(kept.to_dict("records"), start=1):
        K = frames[int(row["frame_id"])].camera.intrinsics
        uv = [(float(row[f"u{k}"]), float(row[f"v{k}"])) for k in range(9)]
        inside = in_image(uv, K.width, K.height).tolist()
        keypoints = [x for (u, v), i in zip(uv, inside, strict=True) for x in (u, v, 2 if i else 1)]
        w, h = row["x2"] - row["x1"], row["y2"] - row["y1"]
        annotations.append(
            {"id": n, "image_id": int(row["frame_id"]), "category_id": classes.index(row["class"]) + 1,
             "bbox": [float(row["x1"]), float(row["y1"]), float(w), float(h)], "area": float(w * h), "iscrowd": 0,
             "keypoints": keypoints, "num_keypoints": 9, "object_id": int(row["object_id"])}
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
