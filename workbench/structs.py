"""Typed values shared by every stage: cameras, frames, meshes, scenes and 3D boxes.

Conventions (see docs/architecture.md): metres, radians, pixels; camera frame is OpenCV's
(x right, y down, z forward); poses are named for what they map (``T_world_from_cam``);
pixel (0, 0) is the centre of the top-left pixel; distortion is in OpenCV order
(k1, k2, p1, p2, k3).

All classes are frozen dataclasses. Array fields are stored as read-only float64 / int
arrays so that a value cannot be changed behind a stage's back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from workbench.transforms import check_rigid_transform, invert_pose, is_rigid_transform, is_rotation

__all__ = [
    "Intrinsics",
    "Distortion",
    "Camera",
    "Frame",
    "Mesh",
    "Scene",
    "Box3D",
    "CORNER_SIGNS",
    "CocoDataset",
]

# Box-local signs of the 8 corners (docs/architecture.md; the order of PyTorch3D and Omni3D).
CORNER_SIGNS = np.array(
    [
        [-1, -1, -1],
        [+1, -1, -1],
        [+1, +1, -1],
        [-1, +1, -1],
        [-1, -1, +1],
        [+1, -1, +1],
        [+1, +1, +1],
        [-1, +1, +1],
    ],
    dtype=np.float64,
)
CORNER_SIGNS.setflags(write=False)


def _frozen_array(value: Any, shape: tuple[int, ...], name: str, dtype=np.float64) -> np.ndarray:
    array = np.array(value, dtype=dtype, copy=True)
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    array.setflags(write=False)
    return array


def _require_finite(value: float, name: str) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels; (cx, cy) in OpenCV's pixel-centre convention."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(
                self, name, _require_finite(getattr(self, name), f"Intrinsics.{name}")
            )
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(
                f"Intrinsics: focal lengths must be positive, got fx={self.fx}, fy={self.fy}"
            )
        for name in ("width", "height"):
            value = getattr(self, name)
            if int(value) != value or int(value) <= 0:
                raise ValueError(f"Intrinsics.{name} must be a positive integer, got {value}")
            object.__setattr__(self, name, int(value))

    @property
    def K(self) -> np.ndarray:
        """(3, 3) camera matrix."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @classmethod
    def from_K(cls, K: np.ndarray, width: int, height: int) -> Intrinsics:
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K: expected shape (3, 3), got {K.shape}")
        if abs(K[0, 1]) > 1e-12 * abs(K[0, 0]):
            raise ValueError(f"K: skew {K[0, 1]} is not supported (OpenCV's model has none)")
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height)


@dataclass(frozen=True)
class Distortion:
    """Brown-Conrady distortion, OpenCV's 5-coefficient model (k1, k2, p1, p2, k3)."""

    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "p1", "p2", "k3"):
            object.__setattr__(
                self, name, _require_finite(getattr(self, name), f"Distortion.{name}")
            )

    @property
    def coeffs(self) -> np.ndarray:
        """(5,) coefficients in OpenCV order."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3], dtype=np.float64)

    @property
    def is_zero(self) -> bool:
        return not any((self.k1, self.k2, self.p1, self.p2, self.k3))

    @classmethod
    def from_coeffs(cls, coeffs: Any) -> Distortion:
        values = [float(c) for c in np.asarray(coeffs, dtype=np.float64).ravel()]
        if len(values) not in (0, 4, 5):
            raise ValueError(f"distortion: expected 0, 4 or 5 coefficients, got {len(values)}")
        return cls(*values)


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated, posed camera. ``T_world_from_cam`` is (4, 4)."""

    intrinsics: Intrinsics
    distortion: Distortion = field(default_factory=Distortion)
    T_world_from_cam: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        object.__setattr__(
            self,
            "T_world_from_cam",
            _frozen_array(self.T_world_from_cam, (4, 4), "Camera.T_world_from_cam"),
        )

    @property
    def T_cam_from_world(self) -> np.ndarray:
        return invert_pose(self.T_world_from_cam)

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates."""
        return self.T_world_from_cam[:3, 3].copy()

    @property
    def has_valid_pose(self) -> bool:
        return is_rigid_transform(self.T_world_from_cam)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return (
            self.intrinsics == other.intrinsics
            and self.distortion == other.distortion
            and np.array_equal(self.T_world_from_cam, other.T_world_from_cam, equal_nan=True)
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class Frame:
    """One posed image of a sequence. Image paths are relative to the scene folder ('' = none)."""

    frame_id: int
    camera: Camera
    timestamp: float = 0.0
    color_path: str = ""
    depth_path: str = ""
    instance_path: str = ""
    valid: bool = True

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Frame):
            return NotImplemented
        return (
            self.frame_id == other.frame_id
            and self.camera == other.camera
            and (self.timestamp == other.timestamp)
            and self.color_path == other.color_path
            and self.depth_path == other.depth_path
            and self.instance_path == other.instance_path
            and self.valid == other.valid
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class Mesh:
    """Triangle mesh with optional per-vertex colours and instance / class labels (-1 = none).

    vertices (V, 3) float64, faces (F, 3) int64, vertex_colors (V, 3) uint8 or None,
    instance_id (V,) int32 or None, class_id (V,) int32 or None.
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None = None
    instance_id: np.ndarray | None = None
    class_id: np.ndarray | None = None

    def __post_init__(self) -> None:
        vertices = np.array(self.vertices, dtype=np.float64, copy=True)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ValueError(f"Mesh.vertices: expected shape (V, 3), got {vertices.shape}")
        faces = (
            np.array(self.faces, dtype=np.int64, copy=True).reshape(-1, 3)
            if np.size(self.faces)
            else np.zeros((0, 3), np.int64)
        )
        n = len(vertices)
        if faces.size and (faces.min() < 0 or faces.max() >= n):
            raise ValueError(
                f"Mesh.faces: indices must lie in [0, {n}), got [{faces.min()}, {faces.max()}]"
            )
        vertices.setflags(write=False)
        faces.setflags(write=False)
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces)
        if self.vertex_colors is not None:
            colors = np.array(self.vertex_colors, dtype=np.uint8, copy=True)
            if colors.shape != (n, 3):
                raise ValueError(f"Mesh.vertex_colors: expected shape ({n}, 3), got {colors.shape}")
            colors.setflags(write=False)
            object.__setattr__(self, "vertex_colors", colors)
        for name in ("instance_id", "class_id"):
            value = getattr(self, name)
            if value is None:
                continue
            labels = np.array(value, dtype=np.int32, copy=True)
            if labels.shape != (n,):
                raise ValueError(f"Mesh.{name}: expected shape ({n},), got {labels.shape}")
            labels.setflags(write=False)
            object.__setattr__(self, name, labels)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Mesh):
            return NotImplemented

        def same(a, b):
            if a is None or b is None:
                return a is None and b is None
            return np.array_equal(a, b)

        return all(
            same(getattr(self, k), getattr(other, k))
            for k in ("vertices", "faces", "vertex_colors", "instance_id", "class_id")
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class Scene:
    """A reconstruction with its posed frames.

    ``classes`` maps class_id (the index) to a class name. ``truth`` holds the true boxes of
    generated scenes (a DataFrame, see dataio.scene_folder); the label pipeline never reads it.
    """

    name: str
    mesh: Mesh | None
    frames: tuple[Frame, ...] = ()
    classes: tuple[str, ...] = ()
    up_axis: str = "+z"
    source: str = ""
    depth_scale: float = 1000.0
    truth: Any = None
    root: Any = None  # folder the image paths are relative to (pathlib.Path) or None

    def __post_init__(self) -> None:
        object.__setattr__(self, "frames", tuple(self.frames))
        object.__setattr__(self, "classes", tuple(str(c) for c in self.classes))
        if self.up_axis not in ("+x", "-x", "+y", "-y", "+z", "-z"):
            raise ValueError(
                f"Scene.up_axis must be one of +x -x +y -y +z -z, got {self.up_axis!r}"
            )
        ids = [f.frame_id for f in self.frames]
        if len(set(ids)) != len(ids):
            raise ValueError(f"Scene {self.name!r}: frame ids are not unique")

    @property
    def up_vector(self) -> np.ndarray:
        axis = {"x": 0, "y": 1, "z": 2}[self.up_axis[1]]
        up = np.zeros(3)
        up[axis] = 1.0 if self.up_axis[0] == "+" else -1.0
        return up

    def frame(self, frame_id: int) -> Frame:
        for f in self.frames:
            if f.frame_id == frame_id:
                return f
        raise KeyError(f"Scene {self.name!r} has no frame {frame_id}")


@dataclass(frozen=True, eq=False)
class Box3D:
    """Oriented 3D box: centre (3,), size (3,) full extents along the box axes, R (3, 3) world_from_box.

    Corner order (box-local signs of x, y, z): 0 (-,-,-) 1 (+,-,-) 2 (+,+,-) 3 (-,+,-)
    4 (-,-,+) 5 (+,-,+) 6 (+,+,+) 7 (-,+,+); control point 8 is the centre.
    """

    center: np.ndarray
    size: np.ndarray
    R: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        center = _frozen_array(self.center, (3,), "Box3D.center")
        size = _frozen_array(self.size, (3,), "Box3D.size")
        R = _frozen_array(self.R, (3, 3), "Box3D.R")
        if not np.all(np.isfinite(center)) or not np.all(np.isfinite(size)):
            raise ValueError(f"Box3D: centre and size must be finite, got {center}, {size}")
        if np.any(size < 0):
            raise ValueError(f"Box3D.size must be non-negative, got {size}")
        if not is_rotation(R):
            raise ValueError("Box3D.R is not a rotation (R^T R != I or det != +1)")
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "R", R)

    def corners(self) -> np.ndarray:
        """(8, 3) corners in world coordinates, in the order of the class docstring."""
        local = CORNER_SIGNS * (0.5 * self.size)
        return local @ self.R.T + self.center

    def control_points(self) -> np.ndarray:
        """(9, 3): the 8 corners then the centre."""
        return np.vstack([self.corners(), self.center[None, :]])

    @property
    def volume(self) -> float:
        return float(np.prod(self.size))

    @classmethod
    def from_upright(cls, center: Any, size: Any, yaw: float) -> Box3D:
        """Box rotated by ``yaw`` (radians) about +z: R = Rz(yaw)."""
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return cls(center, size, R)

    def is_upright(self, atol: float = 1e-9) -> bool:
        """True when R is a rotation about +z only."""
        return bool(
            abs(self.R[2, 2] - 1.0) <= atol
            and np.all(np.abs(self.R[2, :2]) <= atol)
            and np.all(np.abs(self.R[:2, 2]) <= atol)
        )

    @property
    def yaw(self) -> float:
        """Rotation about +z in (-pi, pi]; raises for boxes that are not upright."""
        if not self.is_upright():
            raise ValueError("Box3D.yaw: box is not upright (R is not a rotation about +z)")
        return math.atan2(self.R[1, 0], self.R[0, 0])

    def transformed(self, T_new_from_old: np.ndarray) -> Box3D:
        """The same box expressed in another frame, given the (4, 4) rigid transform new_from_old."""
        T = check_rigid_transform(T_new_from_old, "T_new_from_old")
        return Box3D(T[:3, :3] @ self.center + T[:3, 3], self.size, T[:3, :3] @ self.R)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Box3D):
            return NotImplemented
        return (
            np.array_equal(self.center, other.center)
            and np.array_equal(self.size, other.size)
            and np.array_equal(self.R, other.R)
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (
            f"Box3D(center={np.round(self.center, 4).tolist()}, "
            f"size={np.round(self.size, 4).tolist()}, R={np.round(self.R, 4).tolist()})"
        )


@dataclass(frozen=True)
class CocoDataset:
    """A COCO detection dataset as pandas tables (``dataio.coco.read_coco`` reads one)."""

    images: Any  # DataFrame: id, file_name, width, height
    annotations: Any  # DataFrame: id, image_id, category_id, x, y, w, h, area, iscrowd, ignore
    categories: Any  # DataFrame: id, name, supercategory


@dataclass(frozen=True)
class ClassSize:
    """Class size priors (``lift.size_priors``): one class's size: mean (3,) and standard deviation (3,) of (length, width, height)
    in metres, and the number of truth boxes they come from."""

    mean: np.ndarray
    std: np.ndarray
    count: int


@dataclass(frozen=True)
class SizePriors:
    """Per class name, its ``ClassSize``; ``sources``: the scenes they were measured on."""

    classes: dict[str, ClassSize]
    sources: tuple[str, ...] = ()

    def get(self, name: str) -> ClassSize | None:
        return self.classes.get(str(name))


@dataclass(frozen=True)
class BoxQuality:
    """A learned quality score of lifted 3D boxes (``lift.box_quality``): the logistic
    probability that a box overlaps its object by ``iou`` or more, from the named
    ``features`` standardised by ``mean`` and ``std`` (F,), with ``weights`` (F,) and
    ``bias``; ``classes`` in the order of the class one-hot features and ``size_means``
    (C, 3) the class sizes the size features are relative to; ``sources`` and
    ``validation`` say what it was fitted and checked on."""

    classes: tuple[str, ...]
    features: tuple[str, ...]
    mean: np.ndarray
    std: np.ndarray
    weights: np.ndarray
    bias: float
    size_means: np.ndarray
    iou: float = 0.5
    regularisation: float = 1.0
    sources: tuple[str, ...] = ()
    validation: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.features)
        for name in ("mean", "std", "weights"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name), (n,), f"BoxQuality.{name}"))  # fmt: skip
        object.__setattr__(self, "size_means", _frozen_array(self.size_means, (len(self.classes), 3), "BoxQuality.size_means"))  # fmt: skip
        if not np.all(self.std > 0) or not np.all(self.size_means > 0):
            raise ValueError("BoxQuality: std and size_means must be positive")
        object.__setattr__(self, "bias", _require_finite(self.bias, "BoxQuality.bias"))
