"""What every recording shares: the recording stream, the colours, the blueprint parts, and
the loggers of meshes, boxes, cameras, images, scalars and the recording's own description.
Loggers take parsed data (arrays, encoded image bytes, stage tables) and only log; they read
no files.

Colours are ``workbench.palette`` (Okabe-Ito, distinct for the common forms of colour
blindness): truth blue, kept / true positive bluish green, dropped / false positive
vermillion, predicted orange, missed reddish purple, reprojected sky blue; each drop reason
has its own colour in the per-frame counts. Colour images are logged as JPEG and instance masks not at all by
default, so that a review recording of hundreds of frames stays in the tens of MB.
"""

from __future__ import annotations

import sys

import cv2
import numpy as np

from workbench.dataio.atomic import is_recording, owned_file
from workbench.palette import (  # noqa: F401 (re-exported for the stage recorders)
    DROPPED,
    HIGHLIGHT,
    KEPT,
    MISSED,
    NAMES,
    NEUTRAL,
    PREDICTED,
    REASON_COLORS,
    REPROJECTED,
    TRUTH,
)
from workbench.transforms import matrix_to_quat

JPEG_QUALITY = 85
STRUCTURE = "structure"  # the mesh entity of unlabelled surface (walls, floor, seabed)


def _rr():
    import rerun as rr  # heavy: loaded on first use, so importing this module stays cheap

    return rr


def _palette(n: int) -> np.ndarray:
    rng = np.random.default_rng(3)
    colors = rng.integers(60, 255, (max(n, 1), 3)).astype(np.uint8)
    return colors


def describe_frames(n_recorded: int, n_frames: int, frame_step: int = 1) -> str:
    """How many of a scene's frames a recording holds, said plainly (CLI and recording)."""
    if n_recorded == n_frames:
        return f"all {n_frames} frames"
    if frame_step > 1:
        return f"{n_recorded} of {n_frames} frames (1 in {frame_step})"
    return f"the first {n_recorded} of {n_frames} frames"


def log_about(rec, title: str, lines: list[str], entity: str = "about") -> None:
    """What the recording holds, as a static markdown document (stage, scene, frames
    recorded, colour legend)."""
    rr = _rr()
    text = f"# {title}\n\n" + "\n".join(f"- {line}" for line in lines)
    rec.log(entity, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)


def legend(*pairs: tuple[str, tuple[int, int, int]]) -> str:
    """'colours: truth blue, kept green, ...' for ``log_about``."""
    return "colours: " + ", ".join(
        f"{what} {NAMES.get(color, str(color))}" for what, color in pairs
    )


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


def box_centres(table) -> np.ndarray | None:
    """The finite centres (cx, cy, cz) of a box table as (N, 3) targets for ``scene_eye``
    (a refused detection's row has none); None without one."""
    if table is None or not len(table) or not {"cx", "cy", "cz"} <= set(table.columns):
        return None
    centres = table[["cx", "cy", "cz"]].to_numpy(np.float64)
    centres = centres[np.isfinite(centres).all(axis=1)]
    return centres if len(centres) else None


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


def frame_time_panel():
    """The time panel, collapsed, on the ``frame`` timeline: a recording opens on its frames
    (not on another timeline it also holds, such as the labels' sweep offsets)."""
    import rerun.blueprint as rrb  # heavy: loaded on first use, so importing this module stays cheap

    return rrb.TimePanel(state="collapsed", timeline="frame")


def image_and_series_blueprint(eye: dict | None, series_origin: str, series_name: str):
    """The layout of the sequence stages: the 3D world (``spatial_3d_view``) beside the
    camera image, one time-series panel and the about text."""
    import rerun.blueprint as rrb  # heavy: loaded on first use, so importing this module stays cheap

    return rrb.Blueprint(
        rrb.Horizontal(
            spatial_3d_view(eye),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/world/camera/image", name="image"),
                rrb.TimeSeriesView(origin=series_origin, name=series_name),
                rrb.TextDocumentView(origin="/about", name="about"),
                row_shares=[3, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        frame_time_panel(),
        collapse_panels=True,
    )


def spatial_3d_view(eye: dict | None, name: str = "3D"):
    """The 3D view every stage uses: the world, opening at ``eye`` (``scene_eye``), the
    current camera drawn as its frustum; the frame's images are left out of it (drawn on the
    frustum's image plane or as a depth cloud they hide the boxes; the 2D view has them)."""
    import rerun.blueprint as rrb  # heavy: loaded on first use, so importing this module stays cheap

    return rrb.Spatial3DView(
        origin="/world",
        name=name,
        contents=[
            "+ /world/**",
            "- /world/camera/image/rgb",
            "- /world/camera/image/depth",
            "- /world/camera/image/instance",
        ],
        eye_controls=eye_controls(eye),
    )


def default_blueprint(eye: dict | None = None):
    """The labels layout: 3D view (opening at ``eye``, see ``scene_eye``), the current
    camera's 2D view, and tabs with the per-frame counts and what the recording holds."""
    import rerun.blueprint as rrb  # heavy: loaded on first use, so importing this module stays cheap

    return rrb.Blueprint(
        rrb.Horizontal(
            spatial_3d_view(eye),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/world/camera/image", name="camera"),
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="/counts", name="labels per frame"),
                    rrb.TextDocumentView(origin="/about", name="about"),
                ),
            ),
            column_shares=[3, 2],
        ),
        frame_time_panel(),
        collapse_panels=True,
    )


def _split_by_label(mesh, labels) -> dict[str, np.ndarray]:
    """Face indices per part: ``structure`` for faces whose first vertex has no label, one
    part per label value otherwise."""
    if labels is None:
        return {STRUCTURE: np.arange(mesh.n_faces)}
    face_label = labels[mesh.faces[:, 0]]
    parts = {STRUCTURE: np.flatnonzero(face_label < 0)}
    parts["objects"] = np.flatnonzero(face_label >= 0)
    return {name: faces for name, faces in parts.items() if len(faces)}


def log_mesh(rec, mesh, classes=(), color_by: str = "class", entity: str = "world/mesh") -> None:
    """The reconstruction as static Mesh3D parts, ``entity``/structure (unlabelled surface:
    walls, floor, seabed; grey, so that it can be hidden in the viewer on its own) and
    ``entity``/objects (coloured by class or instance)."""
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
    for name, face_index in _split_by_label(
        mesh, mesh.instance_id if mesh.instance_id is not None else labels
    ).items():
        faces = mesh.faces[face_index]
        used, inverse = np.unique(faces.reshape(-1), return_inverse=True)
        rec.log(
            f"{entity}/{name}",
            rr.Mesh3D(
                vertex_positions=mesh.vertices[used].astype(np.float32),
                triangle_indices=inverse.reshape(-1, 3).astype(np.uint32),
                vertex_colors=colors[used],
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


def frustum_length(scene) -> float:
    """How deep to draw the camera's frustum: a tenth of the scene's size, so that it is
    seen from the opening view without filling it."""
    if scene.mesh is None or not scene.mesh.n_vertices:
        return 1.0
    extent = np.ptp(scene.mesh.vertices, axis=0)
    return float(np.clip(0.1 * np.linalg.norm(extent), 0.1, 5.0))


def log_camera(rec, camera, entity: str = "world/camera", frustum: float | None = None) -> None:
    """Transform3D (camera to world) and Pinhole (OpenCV axes: right, down, forward), its
    frustum drawn ``frustum`` deep (scene units; rerun's default when None)."""
    rr = _rr()
    T = camera.T_world_from_cam
    K = camera.intrinsics
    rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
    rec.log(
        f"{entity}/image",
        rr.Pinhole(
            image_from_camera=K.K, resolution=[K.width, K.height], camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=frustum,
        ),
    )  # fmt: skip


def as_jpeg(contents: bytes, media_type: str, quality: int = JPEG_QUALITY) -> tuple[bytes, str]:
    """An encoded colour image as JPEG bytes (unchanged when it is one already)."""
    if media_type == "image/jpeg":
        return contents, media_type

    image = cv2.imdecode(np.frombuffer(contents, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        return contents, media_type
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    return (encoded.tobytes(), "image/jpeg") if ok else (contents, media_type)


def log_images(
    rec,
    entity: str = "world/camera/image",
    rgb=None,
    depth=None,
    instance=None,
    rgb_encoded: tuple[bytes, str] | None = None,
    depth_encoded: bytes | None = None,
    depth_scale: float = 1000.0,
    jpeg_quality: int | None = JPEG_QUALITY,
) -> None:
    """Frame images: arrays, or the files' bytes logged still encoded (recordings stay
    small): ``rgb_encoded`` (bytes, media type; re-encoded as JPEG at ``jpeg_quality``
    unless that is None), ``depth_encoded`` 16-bit PNG bytes in ``depth_scale`` units per
    metre (``dataio.scene_folder.read_frame_media`` gives both)."""
    rr = _rr()
    if rgb_encoded is not None:
        contents, media_type = rgb_encoded
        if jpeg_quality is not None:
            contents, media_type = as_jpeg(contents, media_type, jpeg_quality)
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


def log_count_styles(rec, reasons, entity: str = "counts") -> None:
    """Each reason's series with its own colour and name (static)."""
    rr = _rr()
    for reason in reasons:
        color = REASON_COLORS.get(reason, NEUTRAL)
        rec.log(
            f"{entity}/{reason}",
            rr.SeriesLines(colors=[color], names=[reason], widths=[2.0]),
            static=True,
        )


def log_counts(rec, counts: dict[str, int], entity: str = "counts") -> None:
    """Per-frame counts (one scalar series per key)."""
    rr = _rr()
    for reason, value in counts.items():
        rec.log(f"{entity}/{reason}", rr.Scalars(float(value)))


class ProgressRecorder:
    """A run's progress as a rerun recording: after each task, tasks done (of the total) and
    frames per second on the ``seconds`` timeline (wall time since the start). Written to a
    temporary file and committed at ``close`` (refused before the run when ``path`` is not
    a recording's place)."""

    def __init__(self, path, inputs):
        self._context = owned_file(
            path, inputs, is_recording, "--progress-record", "rerun recording"
        )
        self.rec = new_recording("workbench_progress", self._context.__enter__())

    def log(self, done: int, total: int, frames: int, seconds: float) -> None:
        """One task finished: ``done`` of ``total``, ``frames`` labelled so far."""
        rr = _rr()
        self.rec.set_time("seconds", duration=seconds)
        self.rec.log("progress/tasks_done", rr.Scalars(float(done)))
        self.rec.log("progress/tasks_total", rr.Scalars(float(total)))
        self.rec.log("progress/frames_per_second", rr.Scalars(frames / max(seconds, 1e-9)))

    def close(self) -> None:
        """Flush and commit the recording."""
        self.rec.flush()
        self.rec.disconnect()
        self._context.__exit__(*sys.exc_info())
