"""Rerun logging for every stage: the only package that imports rerun.

Reading, computing and logging are kept apart (as rerun's examples do): these functions
take stage outputs and log them. Entity layout:

    /world/mesh                 the reconstruction (static), coloured by class or instance
    /world/truth                true boxes (static)
    /world/labels/kept|dropped  the label stage's 3D boxes, the reason as the label
    /world/camera               the frame's camera: Transform3D + Pinhole, on timeline `frame`
    /world/camera/image         rgb, depth, instance images of the frame
    /world/camera/image/control_points, /boxes   projected 9 points and 2D boxes
    /counts/<reason>            per-frame label counts (scalars on `frame`)
    /sweeps/<object>            alignment sweeps: box volume against yaw offset (timeline `sweep_offset_deg`)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = [
    "new_recording",
    "default_blueprint",
    "log_mesh",
    "log_boxes",
    "log_camera",
    "log_images",
    "log_control_points",
    "log_counts",
    "log_sweeps",
    "record_scene",
    "record_labels",
    "log_labels",
    "record_backprojection",
]


def _rr():
    import rerun as rr

    return rr


def _palette(n: int) -> np.ndarray:
    rng = np.random.default_rng(3)
    colors = rng.integers(60, 255, (max(n, 1), 3)).astype(np.uint8)
    return colors


def new_recording(
    application_id: str = "workbench", path: str | Path | None = None, blueprint=None
):
    """A RecordingStream, saving to ``path`` (an .rrd file) when given."""
    rr = _rr()
    rec = rr.RecordingStream(application_id, send_properties=False)
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        rec.save(
            str(path), default_blueprint=blueprint if blueprint is not None else default_blueprint()
        )
    return rec


def default_blueprint():
    """3D view, the current camera's 2D view and the scalar plots."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="3D"),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/world/camera/image", name="camera"),
                rrb.TimeSeriesView(origin="/counts", name="labels per frame"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def log_mesh(rec, mesh, classes=(), color_by: str = "class", entity: str = "world/mesh") -> None:
    """The reconstruction as a static Mesh3D; vertices without a label are grey."""
    rr = _rr()
    labels = mesh.class_id if color_by == "class" else mesh.instance_id
    if labels is None:
        colors = (
            mesh.vertex_colors
            if mesh.vertex_colors is not None
            else np.full((mesh.n_vertices, 3), 160, np.uint8)
        )
    else:
        palette = _palette(int(labels.max()) + 2)
        colors = palette[np.clip(labels, -1, None) + 1]
        colors[labels < 0] = 150
    rec.log(
        entity,
        rr.Mesh3D(
            vertex_positions=mesh.vertices.astype(np.float32),
            triangle_indices=mesh.faces.astype(np.uint32),
            vertex_colors=colors,
        ),
        static=True,
    )


def log_boxes(
    rec, entity: str, boxes, labels=None, colors=None, static: bool = False, radius: float = 0.01
) -> None:
    """Oriented 3D boxes (Box3D list) with optional labels and colours."""
    rr = _rr()
    from workbench.camera import matrix_to_quat

    if len(boxes) == 0:
        rec.log(entity, rr.Clear(recursive=False), static=static)
        return
    rec.log(
        entity,
        rr.Boxes3D(
            centers=[b.center for b in boxes],
            half_sizes=[b.size / 2 for b in boxes],
            quaternions=[rr.Quaternion(xyzw=matrix_to_quat(b.R)) for b in boxes],
            labels=labels,
            colors=colors,
            radii=radius,
        ),
        static=static,
    )


def log_camera(rec, camera, entity: str = "world/camera") -> None:
    """Transform3D (camera to world) and Pinhole (OpenCV axes: right, down, forward)."""
    rr = _rr()
    T = camera.T_world_from_cam
    K = camera.intrinsics
    rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
    rec.log(
        f"{entity}/image",
        rr.Pinhole(
            image_from_camera=K.K, resolution=[K.width, K.height], camera_xyz=rr.ViewCoordinates.RDF
        ),
    )


def log_images(
    rec,
    entity: str = "world/camera/image",
    rgb=None,
    depth=None,
    instance=None,
    rgb_path=None,
    depth_path=None,
    depth_scale: float = 1000.0,
) -> None:
    """Frame images: arrays, or PNG / JPEG files logged still encoded (recordings stay small)."""
    rr = _rr()
    if rgb_path is not None:
        rec.log(f"{entity}/rgb", rr.EncodedImage(path=rgb_path))
    elif rgb is not None:
        rec.log(f"{entity}/rgb", rr.Image(rgb))
    if depth_path is not None:
        rec.log(
            f"{entity}/depth",
            rr.EncodedDepthImage(
                Path(depth_path).read_bytes(), media_type="image/png", meter=depth_scale
            ),
        )
    elif depth is not None:
        rec.log(f"{entity}/depth", rr.DepthImage(depth, meter=1.0))
    if instance is not None:
        rec.log(
            f"{entity}/instance",
            rr.SegmentationImage((np.asarray(instance) + 1).astype(np.uint16), opacity=0.35),
        )


def log_control_points(rec, frame_rows, entity: str = "world/camera/image") -> None:
    """The frame's labels: the 9 projected points of kept labels, and 2D boxes under
    boxes/kept (green) and boxes/dropped (red, the reason as the label)."""
    rr = _rr()
    points = []
    boxes = {True: [], False: []}
    labels = {True: [], False: []}
    for row in frame_rows.to_dict("records"):
        kept = bool(row["kept"])
        if kept:
            points.append(np.array([[row[f"u{k}"], row[f"v{k}"]] for k in range(9)]))
        if np.isfinite(row.get("x1", np.nan)):
            boxes[kept].append([row["x1"], row["y1"], row["x2"], row["y2"]])
            labels[kept].append(
                f"{row['class']} {row['object_id']}" + ("" if kept else f": {row['reason']}")
            )
    if points:
        rec.log(
            f"{entity}/control_points",
            rr.Points2D(np.vstack(points), colors=(255, 220, 0), radii=3.0),
        )
    else:
        rec.log(f"{entity}/control_points", rr.Clear(recursive=False))
    for kept, name, color in ((True, "kept", (0, 220, 90)), (False, "dropped", (230, 60, 60))):
        if boxes[kept]:
            rec.log(
                f"{entity}/boxes/{name}",
                rr.Boxes2D(
                    array=np.array(boxes[kept]),
                    array_format=rr.Box2DFormat.XYXY,
                    labels=labels[kept],
                    colors=color,
                ),
            )
        else:
            rec.log(f"{entity}/boxes/{name}", rr.Clear(recursive=False))


def log_counts(rec, counts: dict[str, int], entity: str = "counts") -> None:
    rr = _rr()
    for reason, value in counts.items():
        rec.log(f"{entity}/{reason}", rr.Scalars(float(value)))


def log_sweeps(rec, sweeps, entity: str = "sweeps") -> None:
    """Each object's yaw sweep: volume against the offset from the PCA angle."""
    rr = _rr()
    for object_id, part in sweeps.groupby("object_id"):
        for row in part.itertuples(index=False):
            rec.set_time("sweep_offset_deg", sequence=int(round(row.offset_deg)))
            rec.log(f"{entity}/object_{int(object_id)}/volume", rr.Scalars(float(row.volume)))
    rec.reset_time()


def log_scene_static(rec, scene) -> None:
    """The parts of a scene that do not change over time: its mesh and its true boxes."""
    from workbench.dataio.box_table import boxes_from_table

    if scene.mesh is not None and scene.mesh.n_faces:
        log_mesh(rec, scene.mesh, scene.classes)
    if scene.truth is not None:
        labels = [
            f"{c} {i}" for c, i in zip(scene.truth["class"], scene.truth["object_id"], strict=True)
        ]
        colors = [(120, 120, 255)] * len(scene.truth)
        log_boxes(
            rec,
            "world/truth",
            boxes_from_table(scene.truth),
            labels=labels,
            colors=colors,
            static=True,
        )


def _frame_images(scene, frame) -> dict:
    """Arguments for log_images from a scene folder's files (paths for colour and depth)."""
    from workbench.dataio import images
    from workbench.dataio.scene_folder import frame_image_path

    out = {"depth_scale": scene.depth_scale}
    if scene.root is None:
        return out
    for kind, key in (("color", "rgb_path"), ("depth", "depth_path")):
        path = frame_image_path(scene, frame, kind)
        if path is not None and path.is_file():
            out[key] = path
    path = frame_image_path(scene, frame, "instance")
    if path is not None and path.is_file():
        out["instance"] = images.read_instance(path)
    return out


def record_scene(
    scene, path: str | Path, max_frames: int | None = None, frame_step: int = 1
) -> Path:
    """A recording of a scene folder: mesh, truth boxes, and per frame camera and images."""
    rec = new_recording("workbench_scene", path)
    try:
        log_scene_static(rec, scene)
        for frame in scene.frames[:max_frames:frame_step]:
            rec.set_time("frame", sequence=frame.frame_id)
            if frame.valid:
                log_camera(rec, frame.camera)
                log_images(rec, **_frame_images(scene, frame))
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)


def log_labels(
    rec, scene, result, max_frames: int | None = None, with_images: bool = True, frame_step: int = 1
) -> None:
    """Log the label stage on a scene into ``rec``: the scene, the fitted boxes (kept and
    dropped styled apart, the reason as the label), per frame the camera, images, projected
    control points and 2D boxes, counts per reason, and the alignment sweeps."""
    from workbench.dataio.box_table import boxes_from_table

    rec.send_blueprint(default_blueprint())
    if scene.mesh is not None and scene.mesh.n_faces:
        log_mesh(rec, scene.mesh, scene.classes)
    objects = result.objects[result.objects["cx"].notna()]
    boxes = boxes_from_table(objects)
    for kept, entity, color in (
        (True, "world/labels/kept", (0, 220, 90)),
        (False, "world/labels/dropped", (230, 60, 60)),
    ):
        sel = [i for i, k in enumerate(objects["kept"]) if bool(k) == kept]
        labels = [
            f"{objects['class'].iloc[i]} {objects['object_id'].iloc[i]}"
            + ("" if kept else f": {objects['reason'].iloc[i]}")
            for i in sel
        ]
        log_boxes(
            rec,
            entity,
            [boxes[i] for i in sel],
            labels=labels,
            colors=[color] * len(sel),
            static=True,
        )
    log_sweeps(rec, result.sweeps)
    labels_by_frame = dict(tuple(result.frame_labels.groupby("frame_id")))
    reasons = sorted(set(result.frame_labels["reason"]))
    for frame in scene.frames[:max_frames:frame_step]:
        rec.set_time("frame", sequence=frame.frame_id)
        rows = labels_by_frame.get(frame.frame_id)
        if frame.valid:
            log_camera(rec, frame.camera)
            if with_images:
                log_images(rec, **_frame_images(scene, frame))
        if rows is not None:
            log_control_points(rec, rows)
            counts = rows["reason"].value_counts().to_dict()
            log_counts(rec, {reason: counts.get(reason, 0) for reason in reasons})


def record_labels(
    scene,
    result,
    path: str | Path,
    max_frames: int | None = None,
    with_images: bool = True,
    frame_step: int = 1,
) -> Path:
    """``log_labels`` into an .rrd file (complete once this returns)."""
    rec = new_recording("workbench_labels", path)
    try:
        log_labels(rec, scene, result, max_frames, with_images, frame_step)
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)


def record_backprojection(
    scene,
    detections,
    view_boxes,
    objects,
    path: str | Path,
    review: dict | None = None,
    max_frames: int | None = 40,
) -> Path:
    """Back-projection review: the mesh and truth; merged boxes (static); per frame the
    camera, image, detections, sampled rays with their hits (``review["rays"]``), per-view
    boxes, and the merged boxes reprojected into the frame (``review["reprojected"]``)."""
    from workbench.dataio.box_table import boxes_from_table
    from workbench.structs import Box3D

    rr = _rr()
    review = review or {}
    rays = review.get("rays", {})
    reprojected = review.get("reprojected")
    reprojected_by_frame = (
        dict(tuple(reprojected.groupby("image_id")))
        if reprojected is not None and len(reprojected)
        else {}
    )
    rec = new_recording("workbench_backprojection", path)
    try:
        log_scene_static(rec, scene)
        if len(objects):
            log_boxes(
                rec,
                "world/merged",
                boxes_from_table(objects),
                labels=[
                    f"{c} ({n} views)"
                    for c, n in zip(objects["class"], objects["n_views"], strict=True)
                ],
                colors=[(0, 220, 90)] * len(objects),
                static=True,
            )
        by_frame = dict(tuple(detections.groupby("frame_id")))
        boxes_by_frame = dict(tuple(view_boxes.groupby("frame_id")))
        for frame in scene.frames[:max_frames]:
            if not frame.valid:
                continue
            rec.set_time("frame", sequence=frame.frame_id)
            log_camera(rec, frame.camera)
            log_images(
                rec,
                **{
                    k: v
                    for k, v in _frame_images(scene, frame).items()
                    if k in ("rgb_path", "depth_scale")
                },
            )
            dets = by_frame.get(frame.frame_id)
            if dets is not None:
                rec.log(
                    "world/camera/image/detections",
                    rr.Boxes2D(
                        array=dets[["x1", "y1", "x2", "y2"]].to_numpy(),
                        array_format=rr.Box2DFormat.XYXY,
                        labels=[
                            f"{c} {s:.2f}"
                            for c, s in zip(dets["class"], dets["score"], strict=True)
                        ],
                        colors=(255, 200, 0),
                    ),
                )
            if frame.frame_id in rays:
                origins, ends, hit = rays[frame.frame_id]
                rec.log(
                    "world/rays",
                    rr.LineStrips3D(
                        np.stack([origins, ends], axis=1),
                        radii=0.002,
                        colors=np.where(hit[:, None], [[255, 200, 0]], [[160, 160, 160]]).astype(
                            np.uint8
                        ),
                    ),
                )
                rec.log("world/hits", rr.Points3D(ends[hit], radii=0.01, colors=(255, 80, 0)))
            rp = reprojected_by_frame.get(frame.frame_id)
            if rp is not None:
                rec.log(
                    "world/camera/image/reprojected",
                    rr.Boxes2D(
                        array=rp[["x1", "y1", "x2", "y2"]].to_numpy(),
                        array_format=rr.Box2DFormat.XYXY,
                        labels=list(rp["class"]),
                        colors=(0, 220, 90),
                    ),
                )
            vb = boxes_by_frame.get(frame.frame_id)
            if vb is not None:
                vb = vb[vb["cx"].notna()]
                boxes = [Box3D([r.cx, r.cy, r.cz], [r.sx, r.sy, r.sz]) for r in vb.itertuples()]
                log_boxes(
                    rec,
                    "world/view_boxes",
                    boxes,
                    labels=list(vb["class"]),
                    colors=[(255, 140, 0)] * len(boxes),
                )
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)
