"""What every recording shares: the recording stream, the blueprint, and the loggers of
meshes, boxes, cameras, images and scalars. Loggers take parsed data (arrays, encoded image
bytes, stage tables) and only log; they read no files."""

from __future__ import annotations

import numpy as np

from workbench.transforms import matrix_to_quat


def _rr():
    import rerun as rr  # heavy: loaded on first use, so importing this module stays cheap

    return rr


def _palette(n: int) -> np.ndarray:
    rng = np.random.default_rng(3)
    colors = rng.integers(60, 255, (max(n, 1), 3)).astype(np.uint8)
    return colors


def new_recording(application_id: str = "workbench", path=None, blueprint=None):
    """A RecordingStream, saving to ``path`` (an .rrd file; the caller makes its folder and
    commits it, see cli) when given."""
    rr = _rr()
    rec = rr.RecordingStream(application_id, send_properties=False)
    if path is not None:
        rec.save(
            str(path), default_blueprint=blueprint if blueprint is not None else default_blueprint()
        )
    return rec


def scene_eye(scene, targets=None) -> dict | None:
    """Where the 3D view should open: at the first valid camera (inside the room, above the
    reef), looking at the middle of ``targets`` ((N, 3) points: the objects' centres) or of
    the mesh, with the scene's up axis. None when the scene has no valid frame."""
    frames = [f for f in scene.frames if f.valid]
    if not frames:
        return None
    position = frames[0].camera.center
    if targets is not None and len(targets):
        target = np.median(np.asarray(targets, np.float64), axis=0)
    elif scene.mesh is not None and scene.mesh.n_vertices:
        target = np.median(scene.mesh.vertices, axis=0)
    else:
        return None
    if np.linalg.norm(target - position) < 1e-6:
        target = position + frames[0].camera.T_world_from_cam[:3, 2]  # along the view axis
    return {"position": position, "look_target": target, "eye_up": scene.up_vector}


def eye_controls(eye: dict | None):
    """The 3D view's eye (``scene_eye``) as rerun's EyeControls3D, or None (rerun's default)."""
    import rerun.blueprint as rrb  # heavy: loaded on first use, so importing this module stays cheap

    if eye is None:
        return None
    return rrb.EyeControls3D(
        kind=rrb.Eye3DKind.FirstPerson,
        position=[float(v) for v in eye["position"]],
        look_target=[float(v) for v in eye["look_target"]],
        eye_up=[float(v) for v in eye["eye_up"]],
    )


def default_blueprint(eye: dict | None = None):
    """3D view (opening at ``eye``, see ``scene_eye``), the current camera's 2D view and the
    per-frame counts."""
    import rerun.blueprint as rrb  # heavy: loaded on first use, so importing this module stays cheap

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="3D", eye_controls=eye_controls(eye)),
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
    rgb_encoded: tuple[bytes, str] | None = None,
    depth_encoded: bytes | None = None,
    depth_scale: float = 1000.0,
) -> None:
    """Frame images: arrays, or the files' bytes logged still encoded (recordings stay
    small): ``rgb_encoded`` (bytes, media type), ``depth_encoded`` 16-bit PNG bytes in
    ``depth_scale`` units per metre (``dataio.scene_folder.read_frame_media`` gives both)."""
    rr = _rr()
    if rgb_encoded is not None:
        contents, media_type = rgb_encoded
        rec.log(f"{entity}/rgb", rr.EncodedImage(contents=contents, media_type=media_type))
    elif rgb is not None:
        rec.log(f"{entity}/rgb", rr.Image(rgb))
    if depth_encoded is not None:
        rec.log(
            f"{entity}/depth",
            rr.EncodedDepthImage(depth_encoded, media_type="image/png", meter=depth_scale),
        )
    elif depth is not None:
        rec.log(f"{entity}/depth", rr.DepthImage(depth, meter=1.0))
    if instance is not None:
        rec.log(
            f"{entity}/instance",
            rr.SegmentationImage((np.asarray(instance) + 1).astype(np.uint16), opacity=0.35),
        )


def log_counts(rec, counts: dict[str, int], entity: str = "counts") -> None:
    rr = _rr()
    for reason, value in counts.items():
        rec.log(f"{entity}/{reason}", rr.Scalars(float(value)))
