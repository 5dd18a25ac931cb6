"""Back-projection end to end, evaluated as the coral paper did (section 5) and beyond.

detections -> per-view 3D boxes (``lift.mesh``) -> merged objects (``fuse.merge``) ->
evaluation: the merged boxes projected (with distortion) into the images their members
came from, compared with the truth 2D boxes: VOC 11-point mAP at IoU 0.2..0.8 per class;
3D AP of the merged boxes against the truth boxes at IoU_vol 0.25 and 0.5; and counts of
objects found, missed and duplicated (a truth object is found when a merged box of its class
overlaps it with IoU_vol >= 0.25; further such boxes are duplicates).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.boxes import box2d_from_points, iou_3d_matrix
from workbench.camera import project
from workbench.dataio.box_table import boxes_from_table
from workbench.dataio.scene_folder import read_face_labels
from workbench.evaluate.metrics3d import evaluate_3d
from workbench.evaluate.voc import mean_ap_over_thresholds
from workbench.fuse.merge import merge_views
from workbench.lift.mesh import LiftConfig, MeshIndex, backproject

THRESHOLDS_2D = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)


@dataclass(frozen=True)
class BackprojectConfig:
    lift: LiftConfig = field(default_factory=LiftConfig)
    merge_iou: float = 0.6
    box_fit: str = (
        "min_area"  # merged boxes from faces: "min_area" (oriented) or "aabb" (the paper)
    )


def mesh_index(scene, use_segmenter_labels: bool = True) -> MeshIndex:
    """The scene's mesh with per-face class labels: the segmenter's (``face_class_id`` in
    mesh_labels.npz) when present, else the majority of the face's vertex labels."""
    mesh = scene.mesh
    if mesh is None or mesh.n_faces == 0:
        where = f"{scene.root}/mesh.ply" if scene.root is not None else f"scene {scene.name!r}"
        raise ValueError(
            f"{where}: back-projection needs a triangle mesh, "
            + ("the scene has none" if mesh is None else "this one has no faces (a point cloud)")
        )
    face_class = read_face_labels(scene) if use_segmenter_labels else None
    if face_class is None and mesh.class_id is not None:
        face_class = mesh.class_id[mesh.faces[:, 0]]
    return MeshIndex(mesh.vertices, mesh.faces, face_class)


def reproject(
    scene,
    objects: pd.DataFrame,
    into: str = "members",
    mesh: MeshIndex | None = None,
    min_visible_fraction: float = 0.1,
) -> pd.DataFrame:
    """2D detections from the merged boxes, their 8 corners projected with distortion and
    clipped to the image.

    ``into="members"``: into the frames their member detections came from (the coral
    paper's evaluation). ``into="visible"``: into every frame where the object is visible
    (``visible_frames``: at least ``min_visible_fraction`` of a sample of its surface in the
    image and unoccluded), so objects the detector missed in a frame count as recovered.
    """
    if into not in ("members", "visible"):
        raise ValueError(f"reproject: into must be 'members' or 'visible', got {into!r}")
    columns = ["image_id", "class", "score", "x1", "y1", "x2", "y2", "object_id"]
    if not len(objects):
        return pd.DataFrame(columns=columns)
    frames = {f.frame_id: f for f in scene.frames}
    if into == "visible":
        seen = visible_frames(scene, objects, mesh or mesh_index(scene), min_visible_fraction)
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
    mesh: MeshIndex,
    min_visible_fraction: float = 0.1,
    n_samples: int = 64,
) -> dict:
    """object_id -> sorted frame ids in which the object is visible.

    The object's surface is sampled by up to ``n_samples`` mesh faces whose centres lie in
    its box (the box centre when none do). A sample is visible in a frame when it projects
    into the image and the ray from the camera reaches it (no hit more than 2 mm or 0.1 %
    nearer); the object is visible when at least ``min_visible_fraction`` of its samples are.
    """
    from workbench.camera import project_to_frames
    from workbench.lift.mesh import _centre_grid

    valid = [f for f in scene.frames if f.valid]
    groups: dict = {}
    for f in valid:
        groups.setdefault((f.camera.intrinsics, f.camera.distortion), []).append(f)
    boxes = boxes_from_table(objects)
    grid = _centre_grid(mesh, float(np.median([max(b.size) for b in boxes])) if boxes else 1.0)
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
            inside = in_front & (uv[..., 0] >= -0.5) & (uv[..., 0] <= intrinsics.width - 0.5)
            inside &= (uv[..., 1] >= -0.5) & (uv[..., 1] <= intrinsics.height - 0.5)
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


def run_backprojection(
    scene,
    detections: pd.DataFrame,
    config: BackprojectConfig,
    truth_2d: pd.DataFrame | None = None,
    mesh: MeshIndex | None = None,
):
    """Per-view boxes, merged objects and (with truth) the evaluation tables."""
    mesh = mesh or mesh_index(scene)
    view_boxes, stats = backproject(scene, detections, mesh, config.lift)
    objects = merge_views(
        view_boxes,
        config.merge_iou,
        mesh.vertices,
        mesh.faces,
        from_faces=config.lift.method in ("faces", "faces_cc"),
        box_fit=config.box_fit,
    )
    frame_of = dict(zip(view_boxes["det_id"], view_boxes["frame_id"], strict=True))
    objects["member_frame_ids"] = [
        [int(frame_of[d]) for d in ids] for ids in objects["member_det_ids"]
    ]
    objects.insert(0, "scene", scene.name)
    summary = {
        "config": {
            "lift": asdict(config.lift),
            "merge_iou": config.merge_iou,
            "box_fit": config.box_fit,
        },
        "rays": stats,
        "n_view_boxes": int(view_boxes["cx"].notna().sum()),
        "n_objects": int(len(objects)),
    }
    evaluation = {}
    if truth_2d is not None and scene.truth is not None:
        gt2d = truth_2d.rename(columns={"frame_id": "image_id"})[
            ["image_id", "class", "x1", "y1", "x2", "y2"]
        ]
        det2d = detections.rename(columns={"frame_id": "image_id"})[
            ["image_id", "class", "score", "x1", "y1", "x2", "y2"]
        ]
        evaluation["map_2d"] = mean_ap_over_thresholds(gt2d, det2d, THRESHOLDS_2D, "voc07")
        evaluation["map_reprojected"] = mean_ap_over_thresholds(
            gt2d, reproject(scene, objects), THRESHOLDS_2D, "voc07"
        )
        evaluation["map_reprojected_visible"] = mean_ap_over_thresholds(
            gt2d, reproject(scene, objects, "visible", mesh), THRESHOLDS_2D, "voc07"
        )
        evaluation["ap_3d"] = evaluate_3d(scene.truth, objects, (0.25, 0.5)).per_class
        evaluation["counts"] = found_missed_duplicated(
            scene.truth, objects, set(truth_2d["object_id"])
        )
        summary["map_2d"] = float(evaluation["map_2d"].iloc[-1]["mean"])
        summary["map_reprojected"] = float(evaluation["map_reprojected"].iloc[-1]["mean"])
        summary["map_reprojected_visible"] = float(
            evaluation["map_reprojected_visible"].iloc[-1]["mean"]
        )
        per = evaluation["ap_3d"]
        summary["ap3d_25"] = float(per[(per.iou_threshold == 0.25) & (per.n_gt > 0)]["ap"].mean())
        summary["ap3d_50"] = float(per[(per.iou_threshold == 0.5) & (per.n_gt > 0)]["ap"].mean())
        summary["counts"] = evaluation["counts"]
    return view_boxes, objects, summary, evaluation


def write_outputs(
    out_dir: Path,
    view_boxes: pd.DataFrame,
    objects: pd.DataFrame,
    summary: dict,
    evaluation: dict,
    inputs=(),
) -> Path:
    """Write the back-projection tables and summary.json into ``out_dir``, atomically; an
    existing ``out_dir`` is replaced only when it is a back-projection output of the
    workbench, and it may neither hold nor lie inside any of ``inputs``."""
    from workbench.dataio.atomic import atomic_directory

    with atomic_directory(Path(out_dir), "backprojection", inputs) as tmp:
        vb = view_boxes.copy()
        vb["faces"] = [np.asarray(f, np.int64).tolist() for f in vb["faces"]]
        vb.to_parquet(tmp / "view_boxes.parquet", index=False)
        objects.to_parquet(tmp / "objects.parquet", index=False)
        for name, table in evaluation.items():
            if isinstance(table, pd.DataFrame):
                table.to_parquet(tmp / f"{name}.parquet", index=False)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return Path(out_dir)


def review_data(
    scene,
    detections: pd.DataFrame,
    objects: pd.DataFrame,
    mesh: MeshIndex,
    rays_per_detection: int = 5,
) -> dict:
    """What a review recording shows beyond the tables: per frame a sample of each
    detection's rays (corners and centre) with their hits, and the merged boxes reprojected
    into the frame. Returns {"rays": {frame_id: (origins, ends, hit)}, "reprojected": table}."""
    import warnings

    from workbench.camera import pixel_rays

    frames = {f.frame_id: f for f in scene.frames}
    rays = {}
    for frame_id, dets in detections.groupby("frame_id"):
        frame = frames.get(int(frame_id))
        if frame is None or not frame.valid:
            continue
        b = dets[["x1", "y1", "x2", "y2"]].to_numpy(float)
        pts = np.concatenate(
            [b[:, [0, 1]], b[:, [2, 1]], b[:, [2, 3]], b[:, [0, 3]], (b[:, :2] + b[:, 2:]) / 2]
        )[: rays_per_detection * len(b)]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            origins, directions = pixel_rays(frame.camera, pts)
        ok = np.all(np.isfinite(directions), axis=1)
        t, face = mesh.cast(origins[ok], directions[ok])
        hit = face >= 0
        length = np.where(hit, t, 3.0)
        rays[int(frame_id)] = (origins[ok], origins[ok] + directions[ok] * length[:, None], hit)
    return {
        "rays": rays,
        "reprojected": reproject(scene, objects) if len(objects) else pd.DataFrame(),
    }
