"""Agisoft Metashape cameras (File > Export Cameras, ``cameras.xml``): read into frames of a
scene, written from a scene folder's frames.

The frame camera model of Metashape's manual (Appendix C, "Camera models"), for a point
(X, Y, Z) in camera coordinates (x right, y down, z forward, as OpenCV):

    x = X / Z, y = Y / Z, r^2 = x^2 + y^2
    x' = x (1 + K1 r^2 + K2 r^4 + K3 r^6 + K4 r^8) + (P1 (r^2 + 2 x^2) + 2 P2 x y)(1 + P3 r^2 + P4 r^4)
    y' = y (1 + K1 r^2 + K2 r^4 + K3 r^6 + K4 r^8) + (P2 (r^2 + 2 y^2) + 2 P1 x y)(1 + P3 r^2 + P4 r^4)
    u = w / 2 + cx + x' (f + B1) + y' B2,  v = h / 2 + cy + y' f

with pixel (0, 0) the top-left corner of the image. So fx = f + B1, fy = f, the principal
point (w / 2 + cx - 0.5, h / 2 + cy - 0.5) in the workbench's pixel-centre convention, and
OpenCV's p1 = P2, p2 = P1 (the two tangential terms swap names). What the workbench's
5-coefficient model cannot hold (K4, B2 skew, P3, P4) is refused by name when not zero.

Poses: a camera's ``transform`` is camera -> chunk (row-major 4 x 4); the chunk's own
``transform`` (rotation, translation, scale) maps chunk -> world, and a mesh exported in the
world coordinate system lies there: T_world_from_cam = (R Rc, s R tc + t). Cameras without a
transform (not aligned) or disabled ones are left out, each with its reason.

No library reads this format for Python (nerfstudio and EasyIDP carry their own readers
inside their tools), so it is parsed here with the standard library's ElementTree; files
declaring entities are refused.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench.dataio.atomic import owned_file
from workbench.dataio.checks import confined_path
from workbench.dataio.errors import DataFormatError, read_text
from workbench.dataio.ply import read_ply_mesh
from workbench.structs import Camera, Distortion, Frame, Intrinsics, Mesh, Scene

WRITTEN_BY = "workbench"
IMAGE_SUFFIXES = (
    ".jpg",
    ".jpeg",
    ".png",
    ".tif",
    ".tiff",
    ".JPG",
    ".JPEG",
    ".PNG",
    ".TIF",
    ".TIFF",
)
UNSUPPORTED = ("k4", "b2", "p3", "p4")


@dataclass(frozen=True)
class MetashapeCameras:
    """The aligned, enabled cameras as frames (``image`` the file each label names, relative
    to the images folder) and the others as (label, reason)."""

    frames: tuple[Frame, ...]
    skipped: tuple[tuple[str, str], ...]


def _number(path: Path, element, key: str, default: float | None = None) -> float:
    child = element.find(key)
    if child is None or child.text is None:
        if default is None:
            raise DataFormatError(path, "missing", key=key)
        return default
    try:
        value = float(child.text)
    except ValueError:
        raise DataFormatError(path, f"not a number: {child.text!r}", key=key) from None
    if not math.isfinite(value):
        raise DataFormatError(path, f"must be finite, got {child.text!r}", key=key)
    return value


def _numbers(path: Path, text: str | None, count: int, key: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in (text or "").split()], dtype=np.float64)
    except ValueError:
        raise DataFormatError(path, f"expected {count} numbers", key=key) from None
    if values.size != count or not np.all(np.isfinite(values)):
        raise DataFormatError(path, f"expected {count} finite numbers, got {values.size}", key=key)  # fmt: skip
    return values


def _sensor_camera(path: Path, sensor) -> tuple[Intrinsics, Distortion]:
    sid = sensor.get("id")
    calibration = sensor.find("calibration")
    where = f"sensor {sid}"
    if calibration is None:
        raise DataFormatError(path, "no calibration (calibrate the sensor in Metashape first)", key=where)  # fmt: skip
    resolution = calibration.find("resolution")
    if resolution is None:
        resolution = sensor.find("resolution")
    try:
        width, height = int(resolution.get("width")), int(resolution.get("height"))
    except (AttributeError, TypeError, ValueError):
        raise DataFormatError(path, "no resolution width / height", key=where) from None
    values = {k: _number(path, calibration, k, 0.0) for k in ("cx", "cy", "b1", "b2", "k1", "k2", "k3", "k4", "p1", "p2", "p3", "p4")}  # fmt: skip
    f = _number(path, calibration, "f")
    for key in UNSUPPORTED:
        if values[key] != 0.0:
            raise DataFormatError(path, f"{key} = {values[key]:g}: the workbench's camera model (k1-k3, p1, p2, "
                                  "fx, fy) cannot hold it; recalibrate without it in Metashape", key=f"{where}.{key}")  # fmt: skip
    if f <= 0 or f + values["b1"] <= 0:
        raise DataFormatError(path, f"focal length must be > 0, got f {f:g}, b1 {values['b1']:g}", key=f"{where}.f")  # fmt: skip
    intrinsics = Intrinsics(f + values["b1"], f, width / 2 + values["cx"] - 0.5, height / 2 + values["cy"] - 0.5, width, height)  # fmt: skip
    distortion = Distortion(
        k1=values["k1"], k2=values["k2"], p1=values["p2"], p2=values["p1"], k3=values["k3"]
    )
    return intrinsics, distortion


def _chunk_transform(path: Path, chunk) -> tuple[np.ndarray, np.ndarray, float]:
    transform = chunk.find("transform") if chunk is not None else None
    if transform is None:
        return np.eye(3), np.zeros(3), 1.0
    rotation = transform.find("rotation")
    translation = transform.find("translation")
    scale = transform.find("scale")
    R = _numbers(path, rotation.text, 9, "chunk.transform.rotation").reshape(3, 3) if rotation is not None else np.eye(3)  # fmt: skip
    t = _numbers(path, translation.text, 3, "chunk.transform.translation") if translation is not None else np.zeros(3)  # fmt: skip
    s = float(_numbers(path, scale.text, 1, "chunk.transform.scale")[0]) if scale is not None else 1.0  # fmt: skip
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or s <= 0:
        raise DataFormatError(path, "not a rotation and a positive scale", key="chunk.transform")
    return R, t, s


def _image_for(images: Path | None, label: str, path: Path, key: str) -> str:
    """The file of ``images`` a camera label names (the label itself, or it with an image
    suffix), relative to ``images``; the label when no folder is given."""
    if images is None:
        return label
    for candidate in (label, *(label + s for s in IMAGE_SUFFIXES)):
        confined_path(images, candidate, path, key=key)
        if (images / candidate).is_file():
            return candidate
    raise DataFormatError(path, f"no image {label!r} (nor with an image suffix) in {images}", key=key)  # fmt: skip


def read_metashape_cameras(path: str | Path, images: str | Path | None = None) -> MetashapeCameras:
    """cameras.xml -> the aligned, enabled cameras as frames (ids in file order), and the
    disabled and unaligned ones with their reason.

    Raises:
        DataFormatError: naming the file, the sensor or camera and the problem.
    """
    path = Path(path)
    text = read_text(path, "cameras.xml")
    if "<!ENTITY" in text or "<!DOCTYPE" in text:
        raise DataFormatError(path, "declares a DOCTYPE or entities; Metashape's export has none")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as error:
        raise DataFormatError(path, f"not XML: {error}") from None
    chunk = root.find("chunk") if root.tag != "chunk" else root
    if chunk is None:
        raise DataFormatError(path, "no <chunk> (File > Export Cameras writes one)")
    sensors = {s.get("id"): _sensor_camera(path, s) for s in chunk.iter("sensor")}
    R, t, s = _chunk_transform(path, chunk)
    images = Path(images) if images is not None else None
    frames, skipped = [], []
    for camera in chunk.iter("camera"):
        label = camera.get("label") or f"camera {camera.get('id')}"
        key = f"camera {label}"
        if camera.get("enabled", "true").lower() in ("false", "0"):
            skipped.append((label, "disabled in Metashape"))
            continue
        transform = camera.find("transform")
        if transform is None:
            skipped.append((label, "not aligned (no transform)"))
            continue
        if camera.get("sensor_id") not in sensors:
            raise DataFormatError(path, f"sensor_id {camera.get('sensor_id')!r} is not a sensor of the file", key=key)  # fmt: skip
        T = _numbers(path, transform.text, 16, f"{key}.transform").reshape(4, 4)
        Rc, tc = T[:3, :3], T[:3, 3]
        if not np.allclose(Rc.T @ Rc, np.eye(3), atol=1e-6) or np.linalg.det(Rc) <= 0 or not np.allclose(T[3], [0, 0, 0, 1]):  # fmt: skip
            raise DataFormatError(path, "transform is not a rigid camera -> chunk transform", key=f"{key}.transform")  # fmt: skip
        pose = np.eye(4)
        pose[:3, :3] = R @ Rc
        pose[:3, 3] = s * R @ tc + t
        intrinsics, distortion = sensors[camera.get("sensor_id")]
        image = _image_for(images, label, path, key)
        frames.append(
            Frame(len(frames), Camera(intrinsics, distortion, pose), float(len(frames)), image)
        )
    if not frames:
        raise DataFormatError(path, f"no aligned, enabled camera ({len(skipped)} left out)")
    return MetashapeCameras(tuple(frames), tuple(skipped))


def metashape_cameras_text(scene: Scene) -> str:
    """The frames of ``scene`` as a cameras.xml (one sensor per distinct camera model, the
    chunk in world coordinates, labels the colour images' names)."""
    root = ET.Element("document", version="1.5.0")
    chunk = ET.SubElement(root, "chunk", label=scene.name)
    chunk.append(ET.Comment(f" written_by: {WRITTEN_BY} "))
    sensors_el = ET.SubElement(chunk, "sensors")
    cameras_el = ET.SubElement(chunk, "cameras")
    sensor_ids: dict[tuple, int] = {}
    for frame in scene.frames:
        K, d = frame.camera.intrinsics, frame.camera.distortion
        key = (K.fx, K.fy, K.cx, K.cy, K.width, K.height, d.k1, d.k2, d.k3, d.p1, d.p2)
        if key not in sensor_ids:
            sensor_ids[key] = len(sensor_ids)
            sensor = ET.SubElement(sensors_el, "sensor", id=str(sensor_ids[key]), label=f"camera {sensor_ids[key]}", type="frame")  # fmt: skip
            ET.SubElement(sensor, "resolution", width=str(K.width), height=str(K.height))
            calibration = ET.SubElement(
                sensor, "calibration", type="frame", **{"class": "adjusted"}
            )
            ET.SubElement(calibration, "resolution", width=str(K.width), height=str(K.height))
            values = {"f": K.fy, "cx": K.cx + 0.5 - K.width / 2, "cy": K.cy + 0.5 - K.height / 2,
                      "b1": K.fx - K.fy, "k1": d.k1, "k2": d.k2, "k3": d.k3, "p1": d.p2, "p2": d.p1}  # fmt: skip
            for name, value in values.items():
                ET.SubElement(calibration, name).text = repr(float(value))
        label = Path(frame.color_path).name if frame.color_path else f"frame_{frame.frame_id}"
        camera = ET.SubElement(cameras_el, "camera", id=str(frame.frame_id), sensor_id=str(sensor_ids[key]), label=label)  # fmt: skip
        if not frame.valid:
            camera.set("enabled", "false")
        ET.SubElement(camera, "transform").text = " ".join(repr(float(v)) for v in frame.camera.T_world_from_cam.reshape(16))  # fmt: skip
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"


def is_metashape_export(path: str | Path) -> bool:
    """True when ``path`` is a cameras.xml this writer wrote."""
    try:
        return f"<!-- written_by: {WRITTEN_BY} -->" in Path(path).read_text(encoding="utf-8")[:4096]
    except (OSError, UnicodeDecodeError):
        return False


def write_metashape_cameras(path: str | Path, scene: Scene, inputs=()) -> Path:
    """``scene``'s frames as cameras.xml at ``path`` (owned: only a file this writer wrote is
    replaced; atomic)."""
    with owned_file(path, inputs, is_metashape_export, "--out", "Metashape cameras file") as tmp:
        tmp.write_text(metashape_cameras_text(scene))
    return Path(path)


def read_mesh_file(path: str | Path):
    """A mesh exported from Metashape: PLY (``dataio.ply``) or OBJ (Open3D's reader)."""
    path = Path(path)
    if path.suffix.lower() == ".ply":
        return read_ply_mesh(path)[0]
    if path.suffix.lower() != ".obj":
        raise DataFormatError(path, f"a mesh must be .ply or .obj, got {path.suffix or 'no suffix'!r}")  # fmt: skip
    if not path.is_file():
        raise DataFormatError(path, "mesh not found")
    import open3d as o3d  # heavy: loaded on first use

    mesh = o3d.io.read_triangle_mesh(str(path))
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    if not len(vertices) or not len(faces):
        raise DataFormatError(path, "no vertices or no triangles (not an OBJ mesh?)")
    colours = (np.asarray(mesh.vertex_colors) * 255).round().astype(np.uint8) if mesh.has_vertex_colors() else None  # fmt: skip
    return Mesh(vertices, faces.astype(np.int64), colours)


def read_face_label_file(path: str | Path, n_faces: int) -> tuple[np.ndarray, tuple[str, ...]]:
    """Per-face classes of an exported mesh from a text file: one class name per line, in
    the mesh's face order (an optional first line ``class``); ``-`` or an empty line leaves
    a face unlabelled. Returns (F,) int32 class ids (-1 unlabelled) and the class names,
    sorted. Errors name the file and, for a bad line, its number."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, "face label file not found")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as err:
        raise DataFormatError(path, f"not a UTF-8 text file ({err.reason})") from err
    start = 1 if lines and lines[0].strip() == "class" else 0
    names = [line.strip() for line in lines[start:]]
    if len(names) != n_faces:
        raise DataFormatError(
            path, f"{len(names)} labels for a mesh of {n_faces} faces (one line per face)"
        )
    for number, name in enumerate(names, start + 1):
        if name not in ("", "-") and not all(c.isalnum() or c in "_-. " for c in name):
            raise DataFormatError(path, f"line {number}: {name[:40]!r} is not a class name")
    classes = tuple(sorted({name for name in names if name not in ("", "-")}))
    index = {name: k for k, name in enumerate(classes)}
    ids = np.array([index.get(name, -1) for name in names], np.int32)
    return ids, classes


def metashape_scene(
    cameras_xml: str | Path,
    images: str | Path,
    mesh_file: str | Path | None,
    name: str,
    face_label_file: str | Path | None = None,
) -> tuple[Scene, tuple, np.ndarray | None]:
    """A Scene of a Metashape project: its aligned cameras (images from ``images``), its mesh
    (PLY or OBJ in the same coordinate system) or none, with its classes from a per-face
    label file (``read_face_label_file``) when given; the cameras left out, with why; and the
    (F,) per-face class ids (None without a label file)."""
    cameras = read_metashape_cameras(cameras_xml, images)
    mesh = read_mesh_file(mesh_file) if mesh_file else None
    face_class, classes = None, ()
    if face_label_file is not None:
        if mesh is None:
            raise DataFormatError(face_label_file, "face labels need the mesh (--mesh-file)")
        face_class, classes = read_face_label_file(face_label_file, mesh.n_faces)
    scene = Scene(name, mesh, cameras.frames, classes, up_axis="+z", source="metashape", root=Path(images))  # fmt: skip
    return scene, cameras.skipped, face_class
