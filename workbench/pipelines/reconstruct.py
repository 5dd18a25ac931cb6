"""Reconstruction from images into a scene folder: the SfM paper's two-view pipeline
(``sfm.two_view``) or COLMAP's incremental mapping through pycolmap for many views.

Both give the scene folder every other stage reads: the registered images as frames (each
with its T_world_from_cam, the first registered camera at the origin), the mesh (the
two-view Delaunay surface, or ball pivoting over COLMAP's points), and beside them
``reconstruction/points.parquet`` (the sparse points, with the reason for each one left
out of the mesh) and ``reconstruction/report.json`` (counts, scale, the images that were
not registered and why).
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from workbench.dataio.atomic import check_output_dir
from workbench.dataio.camera_file import read_camera
from workbench.dataio.colmap import colmap_workspace
from workbench.dataio.errors import DataFormatError
from workbench.dataio.images import read_color
from workbench.dataio.reconstruction import write_reconstruction
from workbench.pipelines.progress import Progress, progress_or_quiet
from workbench.sfm.colmap import reader_options, reconstruction_arrays
from workbench.sfm.meshing import ball_pivoting_mesh, surface_points
from workbench.sfm.two_view import TwoViewConfig, TwoViewResult, reconstruct_two_view
from workbench.structs import Camera, Frame, Scene
from workbench.transforms import compose_poses, invert_pose

BACKENDS = ("two_view", "pycolmap")


@dataclass(frozen=True)
class ColmapConfig:
    """pycolmap's settings: SIFT on images up to ``max_image_size`` px with at most
    ``max_features``; exhaustive matching; incremental mapping with the calibrated camera
    fixed unless ``refine_intrinsics``. Points seen by fewer than ``min_track_length`` images
    or with a mean reprojection error over ``max_point_error_px`` are left out of the mesh.
    One thread and a fixed ``seed`` give the same poses run after run (more threads are
    faster but not bit-identical); ``verbose`` lets COLMAP's log through."""

    max_image_size: int = 2000
    max_features: int = 8192
    min_num_matches: int = 15
    refine_intrinsics: bool = False
    min_track_length: int = 3
    max_point_error_px: float = 2.0
    threads: int = 1
    seed: int = 0
    verbose: bool = False


@dataclass(frozen=True)
class ReconstructConfig:
    """Which backend, its settings, and the scale: ``baseline`` (metres) is the distance
    between the first two registered cameras; ``known_length`` (u1, v1, u2, v2, metres)
    says that the surface points under two pixels of the first registered image are that
    far apart; without either the scale is arbitrary."""

    backend: str = "two_view"
    two_view: TwoViewConfig = field(default_factory=TwoViewConfig)
    colmap: ColmapConfig = field(default_factory=ColmapConfig)
    baseline: float | None = None
    known_length: tuple[float, float, float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.baseline is not None and not self.baseline > 0:
            raise ValueError(f"baseline must be > 0 metres, got {self.baseline}")
        if self.known_length is not None:
            if self.baseline is not None:
                raise ValueError("give a baseline or a known length, not both")
            if len(self.known_length) != 5 or not self.known_length[4] > 0:
                raise ValueError(
                    f"known_length is (u1, v1, u2, v2, metres > 0), got {self.known_length}"
                )


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """A reconstruction: the scene (frames and mesh, not yet written), the sparse points in
    the world frame (x, y, z, r, g, b, error_px, reason: "" when meshed), one row per input
    image (name, frame_id, registered, reason) and the report written beside it."""

    scene: Scene
    points: pd.DataFrame
    images: pd.DataFrame
    report: dict
    two_view: TwoViewResult | None = None


def _read_images(paths: list[Path], camera: Camera) -> list[np.ndarray]:
    K = camera.intrinsics
    images = []
    for path in paths:
        image = read_color(path)
        if image.shape[:2] != (K.height, K.width):
            raise DataFormatError(
                path, f"image is {image.shape[1]}x{image.shape[0]}, the camera {K.width}x{K.height}"
            )
        images.append(image)
    return images


def _scale_note(scaled: bool, baseline: float | None) -> str:
    return f"metres (baseline {baseline:g} m)" if scaled else "arbitrary (no baseline given)"


def two_view_reconstruction(
    result: TwoViewResult, paths, camera: Camera, name: str, baseline: float | None = None
) -> Reconstruction:
    """A ``sfm.two_view`` result as a Reconstruction: the first camera at the origin, the
    points in its frame, the report (the scale is metres when ``baseline`` was given)."""
    poses = [np.eye(4), invert_pose(result.T_cam2_from_cam1)]
    frames = tuple(
        Frame(i, Camera(camera.intrinsics, camera.distortion, T), float(i), f"frames/color/{i:06d}.png")
        for i, T in enumerate(poses)
    )  # fmt: skip
    points = result.points.drop(columns=["u1", "v1", "u2", "v2"])
    images = pd.DataFrame(
        {
            "name": [Path(p).name for p in paths],
            "frame_id": [0, 1],
            "registered": True,
            "reason": "",
        }
    )
    counts = {k: (float(v) if isinstance(v, float) else int(v)) for k, v in result.counts.items()}
    report = {
        "backend": "two_view",
        "scale": _scale_note(result.scaled, baseline),
        "counts": counts,
        "points_dropped": points["reason"][points["reason"] != ""].value_counts().to_dict(),
    }
    source = f"reconstruct:two_view scale={report['scale']}"
    scene = Scene(name, result.mesh, frames, (), "-y", source)
    return Reconstruction(scene, points, images, report, result)


def reconstruct_pair(paths: list[Path], camera: Camera, config: ReconstructConfig, name: str):
    """The two_view backend on exactly two image files: (Reconstruction, the images)."""
    if len(paths) != 2:
        raise ValueError(f"the two_view backend takes exactly two images, got {len(paths)}")
    image1, image2 = _read_images(paths, camera)
    result = reconstruct_two_view(image1, image2, camera, camera, config.two_view, config.baseline)
    reconstruction = two_view_reconstruction(result, paths, camera, name, config.baseline)
    return reconstruction, [image1, image2]


def _colmap_run(
    work: Path,
    image_dir: Path,
    names: list[str],
    camera: Camera,
    config: ColmapConfig,
    registered: Callable[[int], None] | None = None,
):
    """COLMAP's features, exhaustive matching and incremental mapping in ``work``;
    ``registered(n)`` is called as the mapping registers n more images (2 for the initial
    pair, then 1 per image), so that a long mapping shows its progress."""
    import pycolmap  # heavy: loaded on first use, so importing this module stays cheap

    database = work / "database.db"
    reader = reader_options(camera)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.max_image_size = config.max_image_size
    extraction.sift.max_num_features = config.max_features
    extraction.num_threads = config.threads
    device = pycolmap.Device.cpu
    pycolmap.extract_features(
        database, image_dir, names, pycolmap.CameraMode.SINGLE, reader, extraction, device
    )
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = config.threads
    pycolmap.match_exhaustive(database, matching, device=device)
    options = pycolmap.IncrementalPipelineOptions()
    options.min_num_matches = config.min_num_matches
    options.ba_refine_focal_length = config.refine_intrinsics
    options.ba_refine_principal_point = False
    options.ba_refine_extra_params = config.refine_intrinsics
    options.num_threads = config.threads
    options.random_seed = config.seed
    options.multiple_models = False
    callbacks = {}
    if registered is not None:
        callbacks = {
            "initial_image_pair_callback": lambda: registered(2),
            "next_image_callback": lambda: registered(1),
        }
    models = pycolmap.incremental_mapping(
        database, image_dir, work / "sparse", options, **callbacks
    )
    counts = _database_counts(database, names)
    return names, models, counts


@contextlib.contextmanager
def registered_bar(total: int, enabled: bool):
    """A tqdm bar of the ``total`` images as the mapping registers them, as its ``update``;
    None when not ``enabled``. The mapping may stop short of the total (images it cannot
    register), so the bar is left as it stands."""
    if not enabled:
        yield None
        return
    with tqdm(total=total, desc="images registered", unit="image") as bar:
        yield bar.update


@contextlib.contextmanager
def _colmap_log(quiet: bool):
    """COLMAP's INFO lines (hundreds per run) only when asked for."""
    import pycolmap  # heavy: loaded on first use, so importing this module stays cheap

    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 1 if quiet else level
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = level


def _database_counts(database: Path, names: list[str]) -> dict[str, tuple[int, int]]:
    """(keypoints, verified matches with any other image) per image name."""
    import pycolmap  # heavy: loaded on first use, so importing this module stays cheap

    counts = {}
    with pycolmap.Database.open(database) as db:
        by_id = {image.image_id: image.name for image in db.read_all_images()}
        keypoints = {by_id[i]: db.num_keypoints_for_image(i) for i in by_id}
        matched = dict.fromkeys(by_id.values(), 0)
        pair_ids, geometries = db.read_two_view_geometries()
        for pair_id, geometry in zip(pair_ids, geometries, strict=True):
            a, b = pycolmap.pair_id_to_image_pair(pair_id)
            n = len(geometry.inlier_matches)
            matched[by_id[a]] += n
            matched[by_id[b]] += n
    for name in names:
        counts[name] = (keypoints.get(name, 0), matched.get(name, 0))
    return counts


def reconstruct_many(
    paths: list[Path], camera: Camera, config: ReconstructConfig, name: str, bars: bool = False
):
    """The pycolmap backend on two or more image files: (Reconstruction, the images);
    ``bars``: a bar of the images registered during the mapping."""
    if len(paths) < 2:
        raise ValueError(f"the pycolmap backend needs at least two images, got {len(paths)}")
    images = _read_images(paths, camera)
    with colmap_workspace(paths) as (work, image_dir, names), registered_bar(len(paths), bars) as registered:  # fmt: skip
        with _colmap_log(not config.colmap.verbose):
            names, models, counts = _colmap_run(
                work, image_dir, names, camera, config.colmap, registered
            )
    if not models:
        raise ValueError(
            f"COLMAP registered no image pair out of {len(paths)} images (too few matches; "
            "more overlap between views, or --backend two_view on a good pair)"
        )
    best = max(models.values(), key=lambda r: r.num_reg_images())
    registered, points = reconstruction_arrays(best)
    by_name = {n: i for i, n in enumerate(names)}
    registered["index"] = [by_name[n] for n in registered["name"]]
    registered = registered.sort_values("index", ignore_index=True)
    origin = invert_pose(registered["camera"].iloc[0].T_world_from_cam)
    scale = 1.0
    if config.baseline is not None and len(registered) >= 2:
        c0, c1 = (c.T_world_from_cam[:3, 3] for c in registered["camera"].iloc[:2])
        scale = config.baseline / float(np.linalg.norm(c1 - c0))
    frames, image_rows = [], []
    for row in registered.itertuples(index=False):
        T = compose_poses(origin, row.camera.T_world_from_cam)
        T[:3, 3] *= scale
        frames.append(
            Frame(row.index, Camera(camera.intrinsics, camera.distortion, T), float(row.index),
                  f"frames/color/{row.index:06d}.png")
        )  # fmt: skip
    done = set(registered["index"])
    for i, path in enumerate(paths):
        keypoints, matched = counts[names[i]]
        if i in done:
            reason = ""
        elif keypoints == 0:
            reason = "no features"
        elif matched < config.colmap.min_num_matches:
            reason = f"too few verified matches ({matched})"
        else:
            reason = "not registered by incremental mapping"
        image_rows.append({"name": path.name, "frame_id": i, "registered": i in done, "reason": reason,
                           "keypoints": keypoints, "verified_matches": matched})  # fmt: skip
    xyz = points[["x", "y", "z"]].to_numpy()
    xyz = (xyz @ origin[:3, :3].T + origin[:3, 3]) * scale
    points[["x", "y", "z"]] = xyz
    reason = np.full(len(points), "", dtype=object)
    reason[points["error_px"].to_numpy() > config.colmap.max_point_error_px] = "reprojection"
    reason[points["track_length"].to_numpy() < config.colmap.min_track_length] = "short track"
    points["reason"] = reason.astype(str)
    kept = points[points["reason"] == ""]
    centres = np.array([f.camera.center for f in frames])
    mesh = ball_pivoting_mesh(
        kept[["x", "y", "z"]].to_numpy(), kept[["r", "g", "b"]].to_numpy(np.uint8), centres
    )
    scaled = config.baseline is not None and len(registered) >= 2
    report = {
        "backend": "pycolmap",
        "scale": _scale_note(scaled, config.baseline),
        "counts": {
            "images": len(paths),
            "registered": len(frames),
            "points": int(len(points)),
            "meshed_points": int(len(kept)),
            "faces": int(mesh.n_faces),
        },  # fmt: skip
        "points_dropped": points["reason"][points["reason"] != ""].value_counts().to_dict(),
        "unregistered": [
            {"name": r["name"], "reason": r["reason"]} for r in image_rows if not r["registered"]
        ],
    }
    scene = Scene(
        name, mesh, tuple(frames), (), "-y", f"reconstruct:pycolmap scale={report['scale']}"
    )
    return Reconstruction(scene, points, pd.DataFrame(image_rows), report), images


def scaled_to_known_length(result: Reconstruction, known_length) -> Reconstruction:
    """``result`` scaled so that the mesh points under pixels (u1, v1) and (u2, v2) of the
    first frame are ``metres`` apart (the origin, the first camera, stays put)."""
    u1, v1, u2, v2, metres = known_length
    first = result.scene.frames[0]
    K = first.camera.intrinsics
    for u, v in ((u1, v1), (u2, v2)):
        if not (-0.5 <= u <= K.width - 0.5 and -0.5 <= v <= K.height - 0.5):
            raise ValueError(
                f"known length: pixel ({u:g}, {v:g}) is outside the {K.width}x{K.height} image"
            )
    ends = surface_points(result.scene.mesh, first.camera, np.array([[u1, v1], [u2, v2]]))
    if not np.all(np.isfinite(ends)):
        missed = [f"({u:g}, {v:g})" for (u, v), p in zip([(u1, v1), (u2, v2)], ends, strict=True)
                  if not np.all(np.isfinite(p))]  # fmt: skip
        raise ValueError(
            f"known length: pixel {' and '.join(missed)} of the first image sees no "
            "reconstructed surface; pick points on the mesh"
        )
    length = float(np.linalg.norm(ends[1] - ends[0]))
    if length == 0:
        raise ValueError("known length: the two pixels see the same surface point")
    scale = metres / length
    frames = []
    for frame in result.scene.frames:
        T = frame.camera.T_world_from_cam.copy()
        T[:3, 3] *= scale
        frames.append(
            dataclasses.replace(frame, camera=dataclasses.replace(frame.camera, T_world_from_cam=T))
        )
    mesh = result.scene.mesh
    mesh = dataclasses.replace(mesh, vertices=mesh.vertices * scale)
    points = result.points.copy()
    points[["x", "y", "z"]] = points[["x", "y", "z"]].to_numpy() * scale
    note = (
        f"metres (known length {metres:g} m between pixels ({u1:g}, {v1:g}) and ({u2:g}, {v2:g}))"
    )
    report = {**result.report, "scale": note}
    source = result.scene.source.split(" scale=")[0] + f" scale={note}"
    scene = dataclasses.replace(result.scene, frames=tuple(frames), mesh=mesh, source=source)
    return dataclasses.replace(result, scene=scene, points=points, report=report)


def reconstruct(
    image_paths,
    camera: Camera,
    config: ReconstructConfig | None = None,
    name: str = "reconstruction",
    classes: tuple[str, ...] = (),
    bars: bool = False,
) -> tuple[Reconstruction, list[np.ndarray]]:
    """Reconstruct the images at ``image_paths`` taken by ``camera`` (intrinsics and
    distortion; its pose is ignored). ``classes`` names the scene's classes (those of the
    detector whose detections will be back-projected onto it). Returns the reconstruction
    and the images read (RGB, in input order), for ``dataio.reconstruction.write_reconstruction``.
    ``bars``: pycolmap's mapping shows the images it registers as a progress bar."""
    config = config or ReconstructConfig()
    paths = [Path(p) for p in image_paths]
    for path in paths:
        if not path.is_file():
            raise DataFormatError(path, "image not found")
    if len({p.resolve() for p in paths}) != len(paths):
        raise ValueError("the same image is given twice")
    if config.backend == "two_view":
        result, images = reconstruct_pair(paths, camera, config, name)
    else:
        result, images = reconstruct_many(paths, camera, config, name, bars)
    if config.known_length is not None:
        result = scaled_to_known_length(result, config.known_length)
    scene = dataclasses.replace(result.scene, classes=tuple(classes))
    return dataclasses.replace(result, scene=scene), images


def main(
    config: ReconstructConfig,
    image_paths,
    out_dir: str | Path,
    camera_file: str | Path,
    *,
    name: str | None = None,
    classes: tuple[str, ...] = (),
    progress: Progress | None = None,
) -> tuple[Reconstruction, list[np.ndarray]]:
    """The reconstruction workflow: read the camera (``camera_file``, ``workbench
    calibrate``'s JSON) -> reconstruct the images -> write the scene folder ``out_dir``
    (``dataio.reconstruction``; refused before any work when it is not the workbench's to
    replace). ``name``: the scene's (default: the folder's). Returns what ``reconstruct``
    does."""
    progress = progress_or_quiet(progress)
    camera = read_camera(camera_file)
    inputs = [*map(Path, image_paths), Path(camera_file)]
    check_output_dir(out_dir, "scene", inputs)
    with progress.step(f"{config.backend} reconstruction of {len(inputs) - 1} images"):
        result, images = reconstruct(
            image_paths, camera, config, name or Path(out_dir).name, tuple(classes), progress.bars
        )
    write_reconstruction(
        out_dir, result.scene, images, result.points, result.images, result.report, inputs
    )
    return result, images
