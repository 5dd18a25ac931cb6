"""Object-level evaluation of lifted and merged 3D boxes (the coral paper's section 5 and
what it lacked): boxes reprojected into images, the frames where an object is visible, and
objects found, missed and duplicated."""

from __future__ import annotations

import numpy as np
import pandas as pd

from workbench.box_table import boxes_from_table
from workbench.boxes import box2d_from_points, iou_3d_matrix
from workbench.camera import in_image, project, project_to_frames


def reproject(
    scene,
    objects: pd.DataFrame,
    into: str = "members",
    mesh=None,
    min_visible_fraction: float = 0.1,
) -> pd.DataFrame:
    """2D detections from the merged boxes, their 8 corners projected with distortion and
    clipped to the image.

    ``into="members"``: into the frames their member detections came from (the coral
    paper's evaluation). ``into="visible"``: into every frame where the object is visible
    (``visible_frames``: at least ``min_visible_fraction`` of a sample of its surface in the
    image and unoccluded; needs the scene's ``mesh``, a ``lift.MeshIndex``), so objects the
    detector missed in a frame count as recovered.

    Args:
        objects: merged boxes (box-table columns, class, score, object_id and, for
            ``members``, member_frame_ids).
    Returns:
        a detections-like table: image_id, class, score, x1, y1, x2, y2 (pixels), object_id.
    """
    if into not in ("members", "visible"):
        raise ValueError(f"reproject: into must be 'members' or 'visible', got {into!r}")
    if into == "visible" and mesh is None:
        raise ValueError("reproject: into='visible' needs the scene's mesh (a lift.MeshIndex)")
    columns = ["image_id", "class", "score", "x1", "y1", "x2", "y2", "object_id"]
    if not len(objects):
        return pd.DataFrame(columns=columns)
    frames = {f.frame_id: f for f in scene.frames}
    if into == "visible":
        seen = visible_frames(scene, objects, mesh, min_visible_fraction)
        targets = [seen[obj_id] for obj_id in objects["object_id"]]
    else:
        targets = [sorted(set(ids)) for ids in objects["member_frame_ids"]]
    rows = []
    boxes = boxes_from_table(objects)
    for box, obj, frame_ids in zip(boxes, objects.to_dict("records"), targets, strict=True):
        for frame_id in frame_ids:
            camera = frames[frame_id].camera
            uv, valid = project(camera, box.corners())
            if not valid.all():
                continue  # a box reaching behind the camera has no 2D box
            K = camera.intrinsics
            b = np.clip(
                box2d_from_points(uv),
                -0.5,
                [K.width - 0.5, K.height - 0.5, K.width - 0.5, K.height - 0.5],
            )
            if b[2] <= b[0] or b[3] <= b[1]:
                continue
            rows.append(
                {
                    "image_id": frame_id,
                    "class": obj["class"],
                    "score": obj["score"],
                    "x1": b[0],
                    "y1": b[1],
                    "x2": b[2],
                    "y2": b[3],
                    "object_id": obj["object_id"],
                }
            )
    return pd.DataFrame(rows, columns=columns)


def visible_frames(
    scene,
    objects: pd.DataFrame,
    mesh,
    min_visible_fraction: float = 0.1,
    n_samples: int = 64,
) -> dict:
    """object_id -> sorted frame ids in which the object is visible.

    The object's surface is sampled by up to ``n_samples`` mesh faces whose centres lie in
    its box (the box centre when none do). A sample is visible in a frame when it projects
    into the image and the ray from the camera reaches it (no hit more than 2 mm or 0.1 %
    nearer); the object is visible when at least ``min_visible_fraction`` of its samples are.
    ``mesh``: the scene's ``lift.MeshIndex`` (face centres, their grid, ray casting).
    """
    valid = [f for f in scene.frames if f.valid]
    groups: dict = {}
    for f in valid:
        groups.setdefault((f.camera.intrinsics, f.camera.distortion), []).append(f)
    boxes = boxes_from_table(objects)
    grid = mesh.centre_grid(float(np.median([max(b.size) for b in boxes])) if boxes else 1.0)
    result = {}
    for box, obj_id in zip(boxes, objects["object_id"], strict=True):
        corners = box.corners()
        (ids,), _, _, _ = grid.query_many(corners.min(axis=0)[None], corners.max(axis=0)[None])
        ids = np.sort(ids)
        centres = mesh.centres[ids]
        local = np.abs((centres - box.center) @ box.R) <= box.size / 2 + 1e-9
        ids = ids[local.all(axis=1)]
        if len(ids) > n_samples:
            ids = ids[np.linspace(0, len(ids) - 1, n_samples).round().astype(int)]
        samples = mesh.centres[ids] if len(ids) else box.center[None]
        seen = []
        for (intrinsics, distortion), members in groups.items():
            poses = np.stack([f.camera.T_world_from_cam for f in members])
            uv, in_front = project_to_frames(poses, intrinsics, distortion, samples)
            inside = in_front & in_image(uv, intrinsics.width, intrinsics.height)
            f_idx, s_idx = np.nonzero(inside)
            if len(f_idx) == 0:
                continue
            origins = poses[f_idx, :3, 3]
            to_point = samples[s_idx] - origins
            t, _ = mesh.cast(origins, to_point)
            distance = np.linalg.norm(to_point, axis=1)
            reached = t >= 1 - np.maximum(1e-3, 2e-3 / np.maximum(distance, 1e-9))
            count = np.bincount(f_idx[reached], minlength=len(members))
            need = max(1, int(np.ceil(min_visible_fraction * len(samples))))
            seen += [members[k].frame_id for k in np.flatnonzero(count >= need)]
        result[obj_id] = sorted(seen)
    return result


def found_missed_duplicated(
    truth: pd.DataFrame, objects: pd.DataFrame, seen_ids, iou: float = 0.25
) -> dict:
    """Object-level counts: of the truth objects whose ids are in ``seen_ids`` (those some
    frame shows), how many a merged box of their class overlaps with 3D IoU >= ``iou``
    (found; each box takes its best truth object), how many none does (missed), how many
    further boxes hit an object already found (duplicated), and boxes matching nothing
    (false_objects). ``truth`` and ``objects`` are box tables."""
    gt = truth[truth["object_id"].isin(seen_ids)].reset_index(drop=True)
    gt_boxes = boxes_from_table(gt)
    found = duplicated = false = 0
    matched_gt = set()
    for name in sorted(set(gt["class"]) | set(objects["class"])):
        g = np.flatnonzero(gt["class"].to_numpy() == name)
        o = np.flatnonzero(objects["class"].to_numpy() == name)
        if not len(o):
            continue
        if not len(g):
            false += len(o)
            continue
        ious = iou_3d_matrix(
            [boxes_from_table(objects.iloc[[k]])[0] for k in o], [gt_boxes[k] for k in g]
        )
        for row in ious:
            best = int(np.argmax(row))
            if row[best] < iou:
                false += 1
            elif g[best] in matched_gt:
                duplicated += 1
            else:
                matched_gt.add(g[best])
                found += 1
    return {
        "truth_objects_seen": int(len(gt)),
        "found": found,
        "missed": int(len(gt) - found),
        "duplicated": duplicated,
        "false_objects": false,
    }
