"""How far the keypoint labels of generated rooms are from what the image shows, and why:
every kept label's 9 points against the true box seen from the true camera, split into the
two causes, each alone (generated scenes only: they need ``truth/``).

    python benchmarks/keypoint_label_error.py \\
        --room data/scenes/indoor_rooms_s3 data/labels/indoor_rooms_default_s3

Per room and class, the mean 9-point error (closest equivalent corner order, pixels) and
the share under 5 px of:
- the labels: their stored points, the labelled box seen from the stored (noisy) camera;
- the box: the labelled box seen from the true camera (the fit to the degraded
  reconstruction alone);
- the pose: the true box seen from the stored camera (the pose noise alone);
- the labels against their own box from the stored camera (0 when the label stage wrote
  the box's projection: a check of this benchmark's reading).
A keypoint network trained on these labels can at best learn the box's bias, never the
noise, so the labels' error bounds what "within 5 px of the labels" can reach. Prints a
Markdown table.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from workbench.box_table import boxes_from_table
from workbench.camera import Camera, project
from workbench.dataio.label_dataset import read_label_dataset
from workbench.dataio.scene_folder import read_scene
from workbench.models.keypoint_train import symmetric_point_error
from workbench.pipelines.keypoints import label_points, object_symmetry
from workbench.pipelines.localisation_truth import TrueProjections

SOURCES = ("labels", "box", "pose", "labels vs own box")


def label_errors(scene_dir: Path, labels_dir: Path) -> dict[str, dict[str, list[float]]]:
    """class -> source -> the 9-point error of every kept label with truth (pixels)."""
    scene, labels = read_scene(scene_dir), read_label_dataset(labels_dir)
    truth = TrueProjections(scene)
    if not truth.boxes or not truth.poses:
        raise SystemExit(f"{scene_dir}: no truth/objects.parquet or truth/poses.parquet")
    kept = labels.objects[labels.objects["kept"]]
    boxes = dict(zip(kept["object_id"].astype(int), boxes_from_table(kept, "objects.parquet"), strict=True))  # fmt: skip
    symmetry = object_symmetry(kept, "objects.parquet")
    errors: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for frame in scene.frames:
        points, ids, names = label_points(labels.frame_labels, frame.frame_id)
        true_camera = Camera(frame.camera.intrinsics, frame.camera.distortion,
                             truth.poses.get(frame.frame_id, frame.camera.T_world_from_cam))  # fmt: skip
        for t, object_id in enumerate(ids):
            object_id = int(object_id)
            seen = truth.points(frame, object_id)
            if seen is None or object_id not in boxes:
                continue
            sym = symmetry.get(object_id, "none")
            box_true_camera, ok1 = project(true_camera, boxes[object_id].control_points())
            true_stored_camera, ok2 = project(frame.camera, truth.boxes[object_id].control_points())  # fmt: skip
            own, ok3 = project(frame.camera, boxes[object_id].control_points())
            if not (ok1.all() and ok2.all() and ok3.all()):
                continue
            for name, a, b in (("labels", points[t], seen), ("box", box_true_camera, seen),
                               ("pose", true_stored_camera, seen), ("labels vs own box", points[t], own)):  # fmt: skip
                errors[names[t]][name].append(symmetric_point_error(a, b, sym))
    return errors


def main(rooms: list[tuple[Path, Path]]) -> None:
    print("| room | class | labels | " + " | ".join(f"{s}: mean (px) / under 5 px" for s in SOURCES) + " |")  # fmt: skip
    print("|" + " --- |" * (3 + len(SOURCES)))
    for scene_dir, labels_dir in rooms:
        errors = label_errors(scene_dir, labels_dir)
        every = {s: [e for c in errors.values() for e in c[s]] for s in SOURCES}
        for name, by_source in [*sorted(errors.items()), ("all", every)]:
            cells = [f"{np.mean(by_source[s]):.1f} / {np.mean(np.asarray(by_source[s]) < 5):.3f}" for s in SOURCES]  # fmt: skip
            print(f"| {scene_dir.name} | {name} | {len(by_source['labels'])} | " + " | ".join(cells) + " |")  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--room", type=Path, nargs=2, action="append", required=True,
                        metavar=("SCENE", "LABELS"))  # fmt: skip
    main([tuple(r) for r in parser.parse_args().room])
