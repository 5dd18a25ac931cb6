"""Frame rendering by ray casting with Open3D's RaycastingScene (Embree).

One ray per pixel centre, through the camera's distortion (pixels are undistorted once per
camera model, so distorted images come out as a real lens would make them). Per frame:
depth (metres along the camera's z axis; 0 where nothing is hit), face id, instance id,
class id, normals, and a shaded RGB image: Lambert shading from a light fixed to the
camera, per-face albedo with a procedural texture, optional water attenuation and
backscatter, and Gaussian sensor noise.

Objects that move (people in the worksite recipe) are separate ``MovableMesh`` scenes: the
frame's rays are moved into each object's frame (a rigid transform keeps ray parameters),
cast there, and the nearest hit wins.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from workbench.camera import pixel_centre_rays, pixel_centre_rays_complete
from workbench.structs import Camera, Distortion, Intrinsics

MISS = np.uint32(0xFFFFFFFF)


@dataclass(frozen=True)
class WaterModel:
    """Underwater colour: I = J exp(-beta d) + B (1 - exp(-beta d)), d the range in metres."""

    attenuation: tuple[float, float, float] = (0.25, 0.06, 0.04)  # 1/m; red is absorbed first
    backscatter: tuple[float, float, float] = (0.02, 0.14, 0.2)


@dataclass(frozen=True)
class ShadingConfig:
    ambient: float = 0.3
    diffuse: float = 0.7
    light_dir_cam: tuple[float, float, float] = (
        0.25,
        0.6,
        1.0,
    )  # direction the light travels, camera frame (from above-left)
    texture_scale: float = 0.07  # metres per texture period (baked into face albedo)
    texture_strength: float = 0.12
    noise_std: float = 2.0  # grey levels
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    water: WaterModel | None = None


@dataclass
class RenderedFrame:
    depth: np.ndarray  # (H, W) float32 metres along z, 0 = no hit
    face_id: np.ndarray  # (H, W) int32, -1 = none (or a movable object)
    instance_id: np.ndarray  # (H, W) int32, -1 = none
    rgb: np.ndarray | None  # (H, W, 3) uint8
    _face_class: np.ndarray = field(repr=False, default=None)  # (F + 1,) class per face
    _movable_classes: tuple = field(repr=False, default=())  # (flat pixel index, class id)
    _face_normals: np.ndarray = field(repr=False, default=None)  # (F + 1, 3), last row zeros
    _ray_directions: np.ndarray = field(repr=False, default=None)  # (H*W, 3) world
    _movable_normals: tuple = field(repr=False, default=())  # (flat pixel index, normals)
    _source: tuple = field(repr=False, default=())  # (renderer, camera) to rebuild the rays

    @property
    def class_id(self) -> np.ndarray:
        """(H, W) int32 class ids, -1 = none; gathered on first use."""
        classes = np.take(self._face_class, self.face_id.ravel())
        for index, value in self._movable_classes:
            classes[index] = value
        return classes.reshape(self.depth.shape)

    @property
    def normal(self) -> np.ndarray:
        """(H, W, 3) float32 world-frame unit normals facing the camera (0 where no hit);
        gathered on first use, as most consumers never need them."""
        H, W = self.depth.shape
        normals = np.take(self._face_normals, self.face_id.ravel(), axis=0)
        directions = self._ray_directions
        if directions is None:
            renderer, camera = self._source
            directions = renderer.rays(camera)[:, 3:]
        normals[np.einsum("ij,ij->i", normals, directions) > 0] *= -1
        for index, values in self._movable_normals:
            normals[index] = values
        return normals.reshape(H, W, 3)


_BLAS_CONTROLLER = None


def single_threaded_blas():
    """Context that keeps OpenBLAS to one thread. Its worker threads keep spinning after a
    large multithreaded call and take the cores from Embree's threads: ray casts measured
    1.5x slower right after one (benchmarks/bench_render.py)."""
    global _BLAS_CONTROLLER
    if _BLAS_CONTROLLER is None:
        from threadpoolctl import (
            ThreadpoolController,  # heavy: loaded on first use, so importing this module stays cheap
        )

        _BLAS_CONTROLLER = ThreadpoolController()
    return _BLAS_CONTROLLER.limit(limits=1, user_api="blas")


def _rotate_into(vectors: np.ndarray, R: np.ndarray, out: np.ndarray) -> None:
    """out = vectors @ R.T for (N, 3) float32."""
    with single_threaded_blas():
        np.matmul(vectors, np.asarray(R, dtype=np.float32).T, out=out)


def _check_mesh(vertices, faces, name):
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"{name}: vertices must be (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"{name}: faces must be (F, 3), got {faces.shape}")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(f"{name}: face indices out of range")
    return vertices, faces


def _per_face(values, n, default, dtype, name):
    if values is None:
        return np.full(n, default, dtype=dtype)
    array = np.asarray(values, dtype=dtype)
    if array.shape[0] != n:
        raise ValueError(f"{name}: expected {n} rows, got {array.shape[0]}")
    return array


def raycasting_scene(vertices: np.ndarray, faces: np.ndarray):
    """Open3D RaycastingScene (Embree) of one triangle mesh: (V, 3) vertices (cast to
    float32, so subtract a nearby origin first on georeferenced meshes), (F, 3) faces.
    The one place the workbench builds one."""
    import open3d as o3d  # heavy: loaded on first use, so importing this module stays cheap

    scene = o3d.t.geometry.RaycastingScene()
    if len(faces):
        scene.add_triangles(
            o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32))
        )
    return scene


@dataclass
class MovableMesh:
    """A rigid object rendered at a per-frame pose (vertices in the object's own frame)."""

    vertices: np.ndarray
    faces: np.ndarray
    instance_id: int
    class_id: int
    albedo: tuple[float, float, float] = (0.6, 0.6, 0.6)
    _scene: Any = field(default=None, repr=False)

    def scene(self):
        if self._scene is None:
            vertices, faces = _check_mesh(self.vertices, self.faces, "MovableMesh")
            self._scene = raycasting_scene(vertices, faces)
        return self._scene


class Renderer:
    """Renders frames of a static triangle mesh (plus movable objects).

    Args:
        vertices (V, 3), faces (F, 3): the scene.
        face_instance, face_class (F,) int: labels per face (-1 = none).
        face_albedo (F, 3) float in [0, 1]: surface colour per face.
    """

    def __init__(
        self,
        vertices,
        faces,
        face_instance=None,
        face_class=None,
        face_albedo=None,
        texture_scale: float = 0.07,
        texture_strength: float = 0.12,
        noise_seed: int = 0,
    ):
        vertices, faces = _check_mesh(vertices, faces, "Renderer")
        n = len(faces)
        self.vertices = vertices
        self.faces = faces
        # A trailing entry answers misses (index -1 after the uint32 wrap is handled below).
        self.face_instance = np.append(
            _per_face(face_instance, n, -1, np.int32, "face_instance"), np.int32(-1)
        )
        self.face_class = np.append(
            _per_face(face_class, n, -1, np.int32, "face_class"), np.int32(-1)
        )
        albedo = _per_face(face_albedo, n, 0.6, np.float32, "face_albedo")
        if albedo.ndim == 1:
            albedo = np.repeat(albedo[:, None], 3, axis=1)
        if texture_strength and n:
            # A procedural texture baked per face (from its centroid), so frames pay nothing.
            centroid = vertices[faces].mean(axis=1)
            k = 2 * np.pi / texture_scale
            pattern = (
                np.sin(k * centroid[:, 0])
                * np.sin(k * centroid[:, 1] + 1.3)
                * np.sin(k * centroid[:, 2] + 2.1)
            )
            albedo = albedo * (1 + texture_strength * pattern)[:, None].astype(np.float32)
        self.face_albedo = np.vstack([albedo, np.zeros((1, 3), np.float32)]).astype(np.float32)
        self._noise_seed = noise_seed
        self._noise_bank: np.ndarray | None = None
        self._scene = raycasting_scene(vertices, faces)
        self._ray_cache: dict[tuple, np.ndarray] = {}

    @classmethod
    def from_arrays(cls, arrays, **options) -> Renderer:
        """A renderer of mesh arrays as the recipes build them: a mapping with vertices,
        faces and (optional) face_instance, face_class, face_albedo; ``options`` as
        ``Renderer`` (texture_scale, texture_strength, noise_seed)."""
        return cls(
            arrays["vertices"],
            arrays["faces"],
            arrays.get("face_instance"),
            arrays.get("face_class"),
            arrays.get("face_albedo"),
            **options,
        )

    @classmethod
    def from_mesh(cls, mesh, **options) -> Renderer:
        """A renderer of a labelled ``structs.Mesh``: each face takes the instance and class
        of its first vertex."""
        first = mesh.faces[:, 0]
        return cls(
            mesh.vertices,
            mesh.faces,
            mesh.instance_id[first] if mesh.instance_id is not None else None,
            mesh.class_id[first] if mesh.class_id is not None else None,
            **options,
        )

    # ---------------------------------------------------------------- rays

    def camera_rays(self, intrinsics: Intrinsics, distortion: Distortion) -> np.ndarray:
        """(H*W, 3) float32 camera-frame ray directions (x, y, 1) through each pixel centre."""
        key = (intrinsics, distortion)
        rays = self._ray_cache.get(key)
        if rays is None:
            rays = pixel_centre_rays(intrinsics, distortion)
            if not pixel_centre_rays_complete(intrinsics, distortion):
                # Pixels with no pre-image (beyond a strong lens' fold) see nothing.
                rays = rays.copy()
                rays[~np.all(np.isfinite(rays), axis=1)] = (1e6, 1e6, 1)
            self._ray_cache[key] = rays
        return rays

    def rays(self, camera: Camera, out: np.ndarray | None = None) -> np.ndarray:
        """(H*W, 6) float32 world rays [origin, direction]; direction has camera-z = 1, so the
        hit parameter t is the depth along z. ``out`` reuses a buffer (no fresh pages)."""
        T = camera.T_world_from_cam
        if not np.all(np.isfinite(T)):
            raise ValueError("Renderer: camera pose has non-finite entries (an invalid frame?)")
        d_cam = self.camera_rays(camera.intrinsics, camera.distortion)
        rays = np.empty((len(d_cam), 6), dtype=np.float32) if out is None else out
        rays[:, :3] = T[:3, 3].astype(np.float32)
        with single_threaded_blas():
            np.matmul(d_cam, T[:3, :3].T.astype(np.float32), out=rays[:, 3:])
        return rays

    def _pinhole_rays(self, camera: Camera) -> np.ndarray:
        """Open3D's C++ pinhole ray generator (it puts pixel centres at +0.5, hence the
        shifted principal point); the same rays as ``rays`` to float32 rounding, faster."""
        import open3d as o3d  # heavy: loaded on first use, so importing this module stays cheap

        T = camera.T_world_from_cam
        if not np.all(np.isfinite(T)):
            raise ValueError("Renderer: camera pose has non-finite entries (an invalid frame?)")
        K = camera.intrinsics
        shifted = K.K.copy()
        shifted[0, 2] += 0.5
        shifted[1, 2] += 0.5
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(shifted), o3d.core.Tensor(camera.T_cam_from_world), K.width, K.height
        )
        return rays.numpy().reshape(-1, 6)

    def cast(self, rays: np.ndarray):
        """Raw Open3D cast: (t_hit, primitive_ids, primitive_normals) as numpy."""
        import open3d as o3d  # heavy: loaded on first use, so importing this module stays cheap

        answer = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        return (
            answer["t_hit"].numpy(),
            answer["primitive_ids"].numpy(),
            answer["primitive_normals"].numpy(),
        )

    def cast_scene(
        self, rays: np.ndarray, movable: list[tuple[MovableMesh, np.ndarray]] = ()
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cast (R, 6) float32 rays (origin, direction) at the mesh and the movable objects
        at their poses: (R,) hit parameter t (inf: no hit; the range when the directions are
        unit vectors) and (R,) instance id of what was hit (-1: nothing or unlabelled)."""
        rays = np.ascontiguousarray(rays, dtype=np.float32)
        t_hit, prim, _ = self.cast(rays)
        instance = np.take(self.face_instance, prim.view(np.int32))
        t_hit = t_hit.copy()
        for obj, T_world_from_obj in movable:
            t_obj, _ = self._cast_movable(obj, rays, np.asarray(T_world_from_obj, np.float64))
            closer = t_obj < t_hit
            t_hit[closer] = t_obj[closer]
            instance[closer] = obj.instance_id
        return t_hit, instance

    def render(
        self,
        camera: Camera,
        rng: np.random.Generator | None = None,
        shading: ShadingConfig | None = None,
        movable: list[tuple[MovableMesh, np.ndarray]] = (),
        with_rgb: bool = True,
    ) -> RenderedFrame:
        """Render one frame. ``movable``: (object, T_world_from_object) pairs for this frame."""
        shading = shading or ShadingConfig()
        K = camera.intrinsics
        H, W = K.height, K.width
        if camera.distortion.is_zero:
            rays = self._pinhole_rays(camera)
        else:
            key = ("buffer", K, camera.distortion)
            buffer = self._ray_cache.get(key)
            if buffer is None:
                buffer = self._ray_cache[key] = np.empty((K.width * K.height, 6), dtype=np.float32)
            rays = self.rays(camera, out=buffer)
        t_hit, prim, normals = self.cast(rays)
        face = prim.view(np.int32)  # Embree's miss id 0xFFFFFFFF reads as -1
        # np.take: 3x faster than fancy indexing for these gathers.
        instance = np.take(self.face_instance, face)
        albedo = np.take(self.face_albedo, face, axis=0) if with_rgb else None
        movable_normals, movable_classes = [], []
        hit = face >= 0
        for obj, T_world_from_obj in movable:
            t_obj, n_obj = self._cast_movable(obj, rays, np.asarray(T_world_from_obj, np.float64))
            closer = np.flatnonzero(t_obj < t_hit)
            if not len(closer):
                continue
            t_hit = t_hit.copy() if t_hit.base is not None else t_hit
            t_hit[closer] = t_obj[closer]
            face = face.copy() if face.base is not None else face
            face[closer] = -1
            hit[closer] = True
            instance[closer] = obj.instance_id
            movable_classes.append((closer, obj.class_id))
            n_obj = n_obj[closer]
            n_obj[np.einsum("ij,ij->i", n_obj, rays[closer, 3:]) > 0] *= -1
            movable_normals.append((closer, n_obj))
            normals[closer] = n_obj
            if with_rgb:
                albedo[closer] = np.asarray(obj.albedo, np.float32)
        depth = np.where(hit, t_hit, np.float32(0))
        rgb = None
        if with_rgb:
            # Two-sided Lambert from a light fixed to the camera.
            light = self._light_world(camera, shading)
            with single_threaded_blas():
                intensity = np.abs(normals @ light)
            scale = np.float32(1.0 if shading.water is not None else 255.0)  # water works in [0, 1]
            intensity *= np.float32(shading.diffuse) * scale
            intensity += np.float32(shading.ambient) * scale
            albedo *= intensity[:, None]
            rgb = self._finish_color(camera, albedo, depth, hit, shading, rng)
        return RenderedFrame(
            depth.reshape(H, W),
            face.reshape(H, W),
            instance.reshape(H, W),
            None if rgb is None else rgb.reshape(H, W, 3),
            self.face_class,
            tuple(movable_classes),
            self._unit_face_normals(),
            rays[:, 3:].copy() if movable else None,
            tuple(movable_normals),
            (self, camera),
        )

    def _unit_face_normals(self) -> np.ndarray:
        """(F + 1, 3) float32 unit face normals in the mesh's winding (last row: zeros)."""
        if getattr(self, "_face_normals", None) is None:
            tri = self.vertices[self.faces]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            length = np.linalg.norm(n, axis=1, keepdims=True)
            n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
            self._face_normals = np.vstack([n, np.zeros((1, 3))]).astype(np.float32)
        return self._face_normals

    @staticmethod
    def _light_world(camera: Camera, shading: ShadingConfig) -> np.ndarray:
        light = np.asarray(shading.light_dir_cam, np.float64)
        return (-(camera.T_world_from_cam[:3, :3] @ (light / np.linalg.norm(light)))).astype(
            np.float32
        )

    def _cast_movable(self, obj: MovableMesh, rays: np.ndarray, T_world_from_obj: np.ndarray):
        import open3d as o3d  # heavy: loaded on first use, so importing this module stays cheap

        R, t = T_world_from_obj[:3, :3], T_world_from_obj[:3, 3].astype(np.float32)
        local = np.empty_like(rays)
        _rotate_into(rays[:, :3] - t, R.T, local[:, :3])
        _rotate_into(rays[:, 3:], R.T, local[:, 3:])
        answer = obj.scene().cast_rays(o3d.core.Tensor.from_numpy(local))
        normals = answer["primitive_normals"].numpy()
        world = np.empty_like(normals)
        _rotate_into(normals, R, world)
        return answer["t_hit"].numpy(), world

    def _finish_color(self, camera, color, depth, hit, shading: ShadingConfig, rng):
        """Linear colour (N, 3), in [0, 1] with a water model, else already in [0, 255] ->
        noisy uint8."""
        if shading.water is not None:
            d_cam = self.camera_rays(camera.intrinsics, camera.distortion)
            ranges = depth * np.linalg.norm(d_cam, axis=1)
            beta = np.asarray(shading.water.attenuation, np.float32)
            backscatter = np.asarray(shading.water.backscatter, np.float32)
            transmission = np.exp(-ranges[:, None] * beta[None, :])
            color = color * transmission + backscatter * (1 - transmission)
            color[~hit] = backscatter
            color *= np.float32(255.0)
        else:
            color[~hit] = np.asarray(shading.background, np.float32) * np.float32(255.0)
        if shading.noise_std and rng is not None:
            color += self._sensor_noise(color.size, rng, shading.noise_std).reshape(color.shape)
        np.clip(color, 0, 255, out=color)
        return color.astype(np.uint8)

    def _sensor_noise(self, n: int, rng: np.random.Generator, std: float) -> np.ndarray:
        """Gaussian pixel noise rounded to grey levels: a window at a random offset into a
        fixed bank of samples (drawing 1e6 normals per frame would cost as much as the ray
        casting itself)."""
        key = (n, float(std))
        if getattr(self, "_noise_key", None) != key:
            bank_rng = np.random.default_rng(self._noise_seed)
            self._noise_bank = np.round(bank_rng.standard_normal(4 * n) * std).astype(np.float32)
            self._noise_key = key
        offset = int(rng.integers(0, len(self._noise_bank) - n))
        return self._noise_bank[offset : offset + n]
