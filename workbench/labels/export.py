"""Writing a labelled scene: objects.parquet, frame_labels.parquet, sweeps.parquet, coco.json
(boxes + the 9 keypoints), singleshotpose/ text labels and manifest.json, atomically.

singleshotpose (Tekin et al.) labels are 21 numbers per object and image: class index,
centroid (x, y), the 8 corners in their order, then the x and y ranges of those points, all
normalised by the image size. Their corner order (from ``get_3D_corners``: min/max over x,
then y, then z) differs from ours; SSP_CORNER_ORDER maps it.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.atomic import MARKER, atomic_directory

# singleshotpose corner k is our corner SSP_CORNER_ORDER[k] (signs -,-,-; -,-,+; -,+,-; ...).
SSP_CORNER_ORDER = (0, 4, 3, 7, 1, 5, 2, 6)
KEYPOINT_NAMES = [f"corner{k}" for k in range(8)] + ["centre"]


def hash_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def hash_inputs(scene_dir: Path) -> str:
    """SHA-256 over the scene folder's input files (everything but truth/), names and bytes.

    The walk does not leave the folder: symbolic links are followed only where they resolve
    inside it (read_scene refuses frames whose images lie elsewhere), so every file a label
    result depends on is hashed and nothing outside the scene is read."""
    scene_dir = Path(scene_dir)
    base = scene_dir.resolve()
    digest = hashlib.sha256()
    files = []
    for folder, dirs, names in os.walk(scene_dir):
        rel_folder = Path(folder).relative_to(scene_dir)
        if rel_folder.parts[:1] == ("truth",):
            dirs[:] = []
            continue
        dirs.sort()
        files += [rel_folder / name for name in names]
    for rel in sorted(files, key=str):
        path = scene_dir / rel
        real = path.resolve()
        if base not in real.parents or not real.is_file():
            continue
        digest.update(str(rel).encode())
        digest.update(hash_file(real).encode())
    return digest.hexdigest()


def output_hashes(folder: Path) -> dict[str, str]:
    """{relative path: SHA-256} of every file in an output folder (the marker excluded)."""
    hashes = {}
    for path in sorted(Path(folder).rglob("*")):
        if path.is_file() and path.name != MARKER:
            hashes[path.relative_to(folder).as_posix()] = hash_file(path)
    return hashes


def outputs_intact(folder: Path, hashes: dict) -> bool:
    """True when every file listed in ``hashes`` exists in ``folder`` with that hash."""
    if not isinstance(hashes, dict) or not hashes:
        return False
    for rel, expected in hashes.items():
        path = Path(folder) / str(rel)
        if ".." in Path(str(rel)).parts or not path.is_file() or hash_file(path) != expected:
            return False
    return True


def config_hash(config_dict: dict) -> str:
    return hashlib.sha256(json.dumps(config_dict, sort_keys=True, default=str).encode()).hexdigest()


def package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in (
        "workbench",
        "numpy",
        "pandas",
        "pyarrow",
        "open3d",
        "opencv-python-headless",
        "scipy",
    ):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def coco_dict(scene, frame_labels: pd.DataFrame, classes: list[str]) -> dict:
    """COCO detection + keypoint JSON of the kept labels (bbox from the projected box,
    keypoints the 9 control points; v = 2 inside the image, 1 outside)."""
    categories = [
        {
            "id": k + 1,
            "name": name,
            "supercategory": "",
            "keypoints": KEYPOINT_NAMES,
            "skeleton": [],
        }
        for k, name in enumerate(classes)
    ]
    frames = {f.frame_id: f for f in scene.frames}
    kept = frame_labels[frame_labels["kept"]]
    images, annotations = [], []
    for frame_id in sorted(kept["frame_id"].unique()):
        f = frames[int(frame_id)]
        images.append(
            {
                "id": int(frame_id),
                "file_name": f.color_path,
                "width": f.camera.intrinsics.width,
                "height": f.camera.intrinsics.height,
            }
        )
    for n, row in enumerate(kept.to_dict("records"), start=1):
        K = frames[int(row["frame_id"])].camera.intrinsics
        keypoints = []
        for k in range(9):
            u, v = row[f"u{k}"], row[f"v{k}"]
            inside = -0.5 <= u < K.width - 0.5 and -0.5 <= v < K.height - 0.5
            keypoints += [float(u), float(v), 2 if inside else 1]
        w, h = row["x2"] - row["x1"], row["y2"] - row["y1"]
        annotations.append(
            {"id": n, "image_id": int(row["frame_id"]), "category_id": classes.index(row["class"]) + 1,
             "bbox": [float(row["x1"]), float(row["y1"]), float(w), float(h)], "area": float(w * h), "iscrowd": 0,
             "keypoints": keypoints, "num_keypoints": 9, "object_id": int(row["object_id"])}
        )  # fmt: skip
    return {"images": images, "annotations": annotations, "categories": categories}


def singleshotpose_lines(
    frame_labels: pd.DataFrame, scene, classes: list[str]
) -> dict[int, list[str]]:
    frames = {f.frame_id: f for f in scene.frames}
    out: dict[int, list[str]] = {}
    kept = frame_labels[frame_labels["kept"]]
    for row in kept.to_dict("records"):
        K = frames[int(row["frame_id"])].camera.intrinsics
        u = np.array([row[f"u{k}"] for k in range(9)]) / K.width
        v = np.array([row[f"v{k}"] for k in range(9)]) / K.height
        values = [classes.index(row["class"])]
        for k in (8, *SSP_CORNER_ORDER):
            values += [u[k], v[k]]
        values += [u.max() - u.min(), v.max() - v.min()]
        out.setdefault(int(row["frame_id"]), []).append(
            " ".join([str(values[0])] + [f"{x:.6f}" for x in values[1:]])
        )
    return out


MANIFEST_FORMAT = "workbench-labels/1"


def write_label_dataset(
    out_dir: Path, scene, result, config_dict: dict, input_hash: str, inputs=()
) -> Path:
    """Write one scene's labels to ``out_dir`` (replaced atomically, and only when it is a
    label output the workbench wrote). The manifest lists every file with its SHA-256."""
    classes = list(scene.classes) or sorted(result.objects["class"].unique())
    inputs = list(inputs) or ([scene.root] if scene.root is not None else [])
    with atomic_directory(out_dir, "labels", inputs) as tmp:
        result.objects.to_parquet(tmp / "objects.parquet", index=False)
        result.frame_labels.to_parquet(tmp / "frame_labels.parquet", index=False)
        result.sweeps.to_parquet(tmp / "sweeps.parquet", index=False)
        (tmp / "coco.json").write_text(json.dumps(coco_dict(scene, result.frame_labels, classes)))
        ssp = tmp / "singleshotpose"
        ssp.mkdir()
        for frame_id, lines in singleshotpose_lines(result.frame_labels, scene, classes).items():
            (ssp / f"{frame_id:06d}.txt").write_text("\n".join(lines) + "\n")
        manifest = {
            "format": MANIFEST_FORMAT,
            "scene": scene.name,
            "scene_dir": str(scene.root),
            "config": config_dict,
            "config_hash": config_hash(config_dict),
            "input_hash": input_hash,
            "counts": result.counts(),
            "n_objects": int(len(result.objects)),
            "n_objects_kept": int(result.objects["kept"].sum()),
            "n_labels_kept": int(result.frame_labels["kept"].sum()),
            "classes": classes,
            "versions": package_versions(),
            "files": output_hashes(tmp),
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2, default=str) + "\n")
    return out_dir
