"""Reconstruction timings as ratios against pycolmap run on the same images in this process.

    python benchmarks/bench_sfm.py [--data ../shared/data] [--quick]

Two views: our pipeline (OpenCV FAST + ORB, FLANN, five-point USAC, triangulation, point
filters, Delaunay) per pair, against COLMAP's SIFT extraction, exhaustive matching and
two-view geometry on the same two images. Many views: ``workbench reconstruct --backend
pycolmap`` (COLMAP's incremental mapping, then the conversion, ball-pivoting mesh and
filters) per image, against the bare pycolmap calls on the same images. Both on the
Middlebury temple (640 x 480, real images); one thread each.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import pycolmap

from workbench.dataio.images import read_color
from workbench.dataio.middlebury import read_middlebury_cameras
from workbench.pipelines.reconstruct import ReconstructConfig, reconstruct
from workbench.sfm.colmap import reader_options
from workbench.sfm.two_view import reconstruct_two_view

PAIRS = [(8, 9), (12, 13), (6, 7), (1, 2)]


def colmap_session(paths: list[Path], camera, work: Path, mapping: bool):
    """Bare pycolmap: SIFT, exhaustive matching (with two-view geometry), and optionally
    incremental mapping; one thread, the calibrated camera fixed."""
    images = work / "images"
    images.mkdir()
    for path in paths:
        shutil.copyfile(path, images / path.name)
    database = work / "database.db"
    reader = reader_options(camera)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = 1
    device = pycolmap.Device.cpu
    pycolmap.extract_features(database, images, [p.name for p in paths], pycolmap.CameraMode.SINGLE,
                              reader, extraction, device)  # fmt: skip
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = 1
    pycolmap.match_exhaustive(database, matching, device=device)
    if mapping:
        options = pycolmap.IncrementalPipelineOptions()
        options.num_threads = 1
        options.ba_refine_focal_length = options.ba_refine_extra_params = False
        options.ba_refine_principal_point = False
        pycolmap.incremental_mapping(database, images, work / "sparse", options)


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main(data: Path, quick: bool) -> None:
    pycolmap.logging.minloglevel = 2
    import open3d  # noqa: F401  imported before timing: a first import costs ~2 s

    folder = data / "middlebury_templeSR"
    table = read_middlebury_cameras(folder / "templeSR_par.txt")
    paths = [folder / name for name in table["name"]]
    camera = table["camera"][0]
    pairs = PAIRS[:2] if quick else PAIRS
    ours = base = 0.0
    for i, j in pairs:
        a, b = read_color(paths[i - 1]), read_color(paths[j - 1])
        cam1, cam2 = table["camera"][i - 1], table["camera"][j - 1]
        start = time.perf_counter()
        reconstruct_two_view(a, b, cam1, cam2)
        ours += time.perf_counter() - start
        with tempfile.TemporaryDirectory() as work:
            start = time.perf_counter()
            colmap_session([paths[i - 1], paths[j - 1]], camera, Path(work), False)
            base += time.perf_counter() - start
    n = len(pairs)
    print(f"{'two views, per pair':<36} ours {ours / n:7.3f} s   pycolmap SIFT+match+geometry "
          f"{base / n:7.3f} s   ratio {ours / base:5.2f}")  # fmt: skip
    views = paths[:8] if quick else paths
    config = ReconstructConfig(backend="pycolmap")
    ours = timed(lambda: reconstruct(views, camera, config))
    with tempfile.TemporaryDirectory() as work:
        base = timed(lambda: colmap_session(views, camera, Path(work), True))
    n = len(views)
    print(f"{f'{n} views, per image':<36} ours {ours / n:7.3f} s   bare pycolmap mapping        "
          f"{base / n:7.3f} s   ratio {ours / base:5.2f}")  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--data", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared" / "data"
    )
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    if not (args.data / "middlebury_templeSR").is_dir():
        print(f"skipped: {args.data}/middlebury_templeSR is absent")
    else:
        main(args.data, args.quick)
