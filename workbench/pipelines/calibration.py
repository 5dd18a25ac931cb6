"""The calibration driver: chessboard images -> one OpenCV camera, written as camera.json and
OpenCV's YAML (``dataio.camera_file``), the flow of ``workbench calibrate``.

    result = main(ChessboardConfig(9, 6, 0.025), images, out / "camera.json")
    result.camera.intrinsics, result.rms, result.per_image

read (each image once: the same view twice is refused) -> corners (``sfm.calibrate``) ->
calibrate -> write (both files owned and atomic, checked before any work).
"""

from __future__ import annotations

from pathlib import Path

from workbench.dataio.atomic import check_output_file
from workbench.dataio.camera_file import is_camera_file, write_calibration
from workbench.dataio.images import check_distinct_images, read_gray
from workbench.pipelines.progress import Progress, progress_or_quiet
from workbench.sfm.calibrate import Calibration, ChessboardConfig, calibrate, find_corners


def yaml_path_for(out: Path, yaml_path: Path | None) -> Path:
    """The OpenCV YAML beside ``out`` (camera.json -> camera.yml) unless given; ValueError
    when both name one file."""
    yaml_path = Path(yaml_path) if yaml_path else Path(out).with_suffix(".yml")
    if yaml_path.resolve() == Path(out).resolve():
        raise ValueError(f"--yaml and --out are the same file ({yaml_path}); --out is camera.json")
    return yaml_path


def main(
    config: ChessboardConfig,
    images: list[Path],
    out: Path,
    yaml_path: Path | None = None,
    *,
    progress: Progress | None = None,
) -> Calibration:
    """Calibrate from ``images`` and write ``out`` (camera.json) and its OpenCV YAML."""
    progress = progress_or_quiet(progress)
    images = [Path(p) for p in images]
    yaml_path = yaml_path_for(out, yaml_path)
    for path, option in ((out, "--out"), (yaml_path, "--yaml")):
        check_output_file(path, images, is_camera_file, option, "camera file")
    check_distinct_images(images)
    corners, sizes = [], []
    with progress.step(f"chessboard corners in {len(images)} images"):
        for path in images:
            gray = read_gray(path)
            sizes.append((gray.shape[1], gray.shape[0]))
            corners.append(find_corners(gray, config))
    result = calibrate(corners, sizes, [str(p) for p in images], config)
    write_calibration(out, yaml_path, result, config, inputs=images)
    return result
