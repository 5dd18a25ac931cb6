"""The localisation table: trained keypoint models on labelled rooms none of them was
trained on, with every metric of the thesis (chapter 5).

    python benchmarks/localisation_table.py --model models/indoor_keypoints \\
        --model models_out/kp_singleshot \\
        --room data/scenes/indoor_rooms_s3 data/labels/indoor_rooms_default_s3 \\
        --crops models/indoor_keypoint_crops

Per model, alone and followed by each ``--crops`` stage (its head, training frames and
time from its manifest), room, association gate (``model``: twice the last stage's
measured validation error, the default; or pixels), ambiguity margin (``--ambiguity-margin``,
a fraction of the gate; a large one, 1e9, refuses every frame another association fits as
well) and final RANSAC threshold (``model``: the last stage's measured mean error; or
pixels): frames
localised (and why not), how many of them lie within 10 degrees and 50 cm of the stored
pose, the median camera rotation (deg) and translation (cm) errors
against the stored poses, the 5-px accuracy of the mesh vertices and of the 9 points, the
ADD accuracy (ADD-S for symmetric objects, under 10 % of the diameter; objects not found
count as failures in all three), the mean 9-point error, the same against the true boxes'
projections and the labels' own (generated scenes: how far the labels, made from the
degraded reconstruction, are from what the image shows), the corner-order error and the
object pose's median errors over the found objects, and the share found. Then the same
object metrics per class. With several ``--room``, each stage and association rule also
gets a row pooled over the rooms (``all N rooms``: every frame and labelled object of them
together). ``--test-windows`` runs each crop stage with each number of windows its last pass
averages (``CropConfig.test_windows``; default: the stage's own), and ``--flip-classes``
with each set of classes whose windows it also reads mirrored (``CropConfig.flip_classes``;
``none``: no class; default: the stage's own). ``--fit-boxes off equal measured`` runs every
stage without its points made the projection of the closest box (``pose.box_fit``), with
the fit weighting every point alike, and weighted by the crop stage's measured error per
class and point (``measured_point_sigmas``; equal for a first stage alone or a stage
without them); default: ``LocalisationConfig.fit_boxes``, weighted as the workflow does.
Prints Markdown tables.

``--true-points`` adds a row for the image's own points: every labelled object at its true
box's projection under the true camera (generated scenes), what a perfect network would
predict from the image. Its errors against the labels are the floor the labels set under
every model's (the labels come from the degraded reconstruction and the stored, noisy
poses), and its accuracies are the most a network can reach by these measures.
"""

from __future__ import annotations

import argparse
import itertools
from dataclasses import replace
from pathlib import Path

import pandas as pd

from workbench.dataio.label_dataset import read_label_dataset
from workbench.dataio.models import read_model_manifest
from workbench.dataio.scene_folder import read_scene
from workbench.models.keypoint_crop_train import flip_class_indices
from workbench.models.keypoint_crops import TEST_WINDOWS
from workbench.pipelines.keypoint_crops import (
    crop_stage_classes,
    load_crop_model,
    measured_point_sigmas,
)
from workbench.pipelines.keypoints import load_keypoint_model, measured_point_error
from workbench.pipelines.localisation import (
    KeypointPredictor,
    LocalisationConfig,
    localize_scene,
    summarize,
)
from workbench.pipelines.localisation_truth import TruePointsPredictor
from workbench.pose.localize import LocalizeConfig


def _object_cells(s: dict) -> str:
    return (
        f"{s['acc5_mesh']:.3f} | {s['acc5_points']:.3f} | {s['add_accuracy']:.3f} | "
        f"{s['mean_points_px']:.1f} | {s['mean_points_truth_px']:.1f} / "
        f"{s['mean_label_error_px']:.1f} | {s['corner_order_error']:.3f} | "
        f"{s['median_object_rotation_deg']:.1f} / {s['median_object_translation_cm']:.0f} | "
        f"{s['found']:.3f}"
    )


class PredictOnce:
    """A predictor that runs its network once per frame of one room and hands back the
    same predictions to every association rule measured after."""

    def __init__(self, predictor: KeypointPredictor):
        self.predictor, self.cache = predictor, {}
        self.class_names, self.gate_px = predictor.class_names, predictor.gate_px
        self.ransac_px = predictor.ransac_px

    def __call__(self, frames, images):
        keys = [frame.frame_id for frame in frames]
        missing = [j for j, key in enumerate(keys) if key not in self.cache]
        if missing:
            found = self.predictor([frames[j] for j in missing], [images[j] for j in missing])
            self.cache.update({keys[j]: f for j, f in zip(missing, found, strict=True)})
        return [[dict(d) for d in self.cache[key]] for key in keys]


def _localize_config(gate: str, margin: float, ransac: str) -> LocalizeConfig:
    """The association rules of one case: 'model' leaves the gate or the RANSAC threshold to
    the predictor's measured error, else pixels."""
    return LocalizeConfig(None if gate == "model" else float(gate), margin,
                          None if ransac == "model" else float(ransac))  # fmt: skip


def _print_row(name: str, margin: float, room: str, s: dict) -> None:
    refusals = ", ".join(f"{k} {v}" for k, v in s["refusals"].items())
    poses = s["poses"][s["poses"]["status"] == ""]
    close = int(((poses["rotation_error_deg"] < CLOSE_DEG)
                 & (poses["translation_error_cm"] < CLOSE_CM)).sum())  # fmt: skip
    print(
        f"| {name} | {s['gate_px']:.1f} | {margin:g} | {s['ransac_px']:.1f} | "
        f"{room} | {s['n_localised']} / "
        f"{s['n_frames']} ({refusals}) | {close} | {s['median_rotation_error_deg']:.2f} | "
        f"{s['median_translation_error_cm']:.1f} | {_object_cells(s)} |",
        flush=True,
    )


def _class_rows(label: str, room: str, summary: dict) -> list[str]:
    return [f"| {label} | {room} | {c} | {cs['n_objects']} | {_object_cells(cs)} |"
            for c, cs in summary["per_class"].items()]  # fmt: skip


def _flips(classes: tuple[str, ...]) -> str:
    """The mirrored windows' classes in a table cell."""
    return f"mirrored: {', '.join(classes)}" if classes else "no mirrored windows"


def _windows(n: int) -> str:
    return f"{n} test window" + ("s" if n != 1 else "")


def _with_poses(result) -> dict:
    return {**result.summary, "poses": result.poses}


def _pooled(results: list) -> dict:
    """One summary over several rooms' results of the same stage and rules: every frame
    and labelled object together (the gate and RANSAC threshold are the stage's, the same
    in every room)."""
    poses = pd.concat([r.poses for r in results], ignore_index=True)
    summary = summarize(poses, pd.concat([r.objects for r in results], ignore_index=True))
    return {**summary, "poses": poses, "gate_px": results[0].summary["gate_px"],
            "ransac_px": results[0].summary["ransac_px"]}  # fmt: skip


# A localised frame counts as close to its stored pose within the four-room target's bars.
CLOSE_DEG, CLOSE_CM = 10.0, 50.0


def main(models: list[Path], rooms: list[tuple[Path, Path]], threads: int, gates, crops: list[Path],
         margins: list[float], ransacs: list[str], true_points: bool = False,
         test_windows: list[int | None] = (None,),
         flip_classes: list[tuple[str, ...] | None] = (None,),
         fit_boxes: list[str] = ("measured" if LocalisationConfig.fit_boxes else "off",)) -> None:  # fmt: skip
    print("| model (head, epochs, training frames, minutes) | gate (px) | ambiguity margin | "
          "RANSAC threshold (px) | room | localised | within 10 deg and 50 cm | "
          "median rotation (deg) | median translation (cm) | acc 5 px (mesh) | acc 5 px (9 points) | "
          "ADD 10 % | mean 9-point error (px) | against the true boxes: predictions / labels (px) | "
          "corner-order error | object rotation (deg) / translation (cm), medians | found |")  # fmt: skip
    print("|" + " --- |" * 17)
    per_class = []
    stages = [(m, None, None, None, b) for m in models for b in fit_boxes]
    stages += [
        (m, c, w, f, b) for m in models for c in crops for w in test_windows
        for f in flip_classes for b in fit_boxes
    ]  # fmt: skip
    if true_points:
        for scene_dir, labels_dir in rooms:
            scene, labels = read_scene(scene_dir), read_label_dataset(labels_dir)
            predictor = TruePointsPredictor(
                scene, labels, tuple(read_model_manifest(models[0])["classes"])
            )
            for gate, margin, ransac in itertools.product(gates, margins, ransacs):
                localize = _localize_config(gate, margin, ransac)
                result = localize_scene(scene, labels, predictor, LocalisationConfig(localize))
                name = "the image's own points (true boxes, true cameras)"
                _print_row(name, margin, scene.name, _with_poses(result))
                per_class += _class_rows("true points", scene.name, result.summary)
    for model_dir, crops_dir, windows, flips, fit in stages:
        model, config = load_keypoint_model(model_dir, threads=threads)
        manifest = read_model_manifest(model_dir)
        minutes = manifest.get("training_seconds", float("nan")) / 60
        name = (f"{model_dir.name} ({config.keypoints.head}, {manifest['epochs_done']} epochs, "
                f"{manifest['n_train_images']} frames, {minutes:.0f} min)")  # fmt: skip
        crop_model = crop_classes = None
        if crops_dir is not None:
            crop_model = load_crop_model(crops_dir, threads=threads)[0]
            if windows is not None:
                crop_model.config = replace(crop_model.config, test_windows=windows)
            if flips is not None:
                crop_model.config = replace(crop_model.config, flip_classes=flips)
                try:
                    flip_class_indices(crop_model.config)
                except ValueError as err:
                    raise SystemExit(f"--flip-classes for {crops_dir}: {err}") from None
            crop_classes = crop_stage_classes(crops_dir, model_dir)
            crop_manifest = read_model_manifest(crops_dir)
            name += (f" + crops {crops_dir.name} ({crop_manifest['epochs_done']} epochs, "
                     f"{crop_manifest['n_train_objects']} objects, "
                     f"{crop_manifest.get('training_seconds', float('nan')) / 60:.0f} min, "
                     f"refining {'every class' if crop_classes is None else ', '.join(crop_classes) or 'no class'}, "
                     f"{_windows(crop_model.config.test_windows)}, "
                     f"{_flips(crop_model.config.flip_classes)})")  # fmt: skip
        sigmas = measured_point_sigmas(crops_dir) if crops_dir and fit == "measured" else None
        fit_name = (
            "" if fit == "off" else " + box fit (measured weights)" if sigmas else " + box fit"
        )
        name += fit_name
        measured = measured_point_error(crops_dir or model_dir)
        mean = measured_point_error(crops_dir or model_dir, "mean_px")
        cases = itertools.product(rooms, gates, margins, ransacs)
        by_rules: dict[tuple, list] = {}
        label = model_dir.name + (f" + {crops_dir.name}" if crops_dir else "")
        if windows is not None:
            label += f" ({_windows(windows)})"
        if flips is not None:
            label += f" ({_flips(flips)})"
        label += fit_name
        for first, ((scene_dir, labels_dir), gate, margin, ransac) in enumerate(cases):
            scene = read_scene(scene_dir)
            if first % (len(gates) * len(margins) * len(ransacs)) == 0:  # a new room
                predictor = PredictOnce(KeypointPredictor(
                    model, config, gate_px=measured, crops=crop_model, ransac_px=mean,
                    crop_classes=crop_classes, fit_boxes=fit != "off", point_sigmas=sigmas,
                ))  # fmt: skip
            localize = _localize_config(gate, margin, ransac)
            result = localize_scene(
                scene, read_label_dataset(labels_dir), predictor, LocalisationConfig(localize),
                match_px=config.match_px,
            )  # fmt: skip
            _print_row(name, margin, scene.name, _with_poses(result))
            by_rules.setdefault((gate, margin, ransac), []).append(result)
            if first % (len(gates) * len(margins) * len(ransacs)) == 0:
                per_class += _class_rows(label, scene.name, result.summary)
        if len(rooms) > 1:
            pooled_room = f"all {len(rooms)} rooms"
            for rules, results in by_rules.items():
                _print_row(name, rules[1], pooled_room, _pooled(results))
            first_rules = next(iter(by_rules.values()))
            per_class += _class_rows(label, pooled_room, _pooled(first_rules))
    print("\n| model | room | class | objects | acc 5 px (mesh) | acc 5 px (9 points) | ADD 10 % | "
          "mean 9-point error (px) | against the true boxes: predictions / labels (px) | "
          "corner-order error | object rotation (deg) / translation (cm), medians | found |")  # fmt: skip
    print("|" + " --- |" * 12)
    print("\n".join(per_class))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, action="append", required=True)
    parser.add_argument("--room", type=Path, nargs=2, action="append", required=True,
                        metavar=("SCENE", "LABELS"))  # fmt: skip
    parser.add_argument("--gate-px", nargs="+", default=["model"],
                        help="'model' (the model's measured error) or pixels")  # fmt: skip
    parser.add_argument("--ambiguity-margin", type=float, nargs="+", default=[0.3],
                        help="fractions of the gate (LocalizeConfig.ambiguity_margin)")  # fmt: skip
    parser.add_argument("--ransac-px", nargs="+", default=["model"],
                        help="'model' (the model's measured mean error) or pixels")  # fmt: skip
    parser.add_argument("--crops", type=Path, action="append", default=[],
                        help="a crop stage (train keypoint-crops): every model is also run with it")  # fmt: skip
    parser.add_argument("--test-windows", type=int, nargs="+", choices=TEST_WINDOWS,
                        help="run each crop stage with each number of test windows (default: its own)")  # fmt: skip
    parser.add_argument("--flip-classes", nargs="+", action="append", metavar="CLASS",
                        help="run each crop stage with these classes' windows also read mirrored "
                             "('none': no class); repeat for several sets (default: its own)")  # fmt: skip
    parser.add_argument("--fit-boxes", nargs="+", choices=("off", "equal", "measured"),
                        help="run each stage without the box fit, with it weighting every point "
                             "alike, and weighted by the crop stage's measured errors "
                             "(default: LocalisationConfig's, measured weights)")  # fmt: skip
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--true-points", action="store_true",
                        help="add the image's own points (true boxes, true cameras) as a row")  # fmt: skip
    args = parser.parse_args()
    main(
        args.model,
        [tuple(r) for r in args.room],
        args.threads,
        args.gate_px,
        args.crops,
        args.ambiguity_margin,
        args.ransac_px,
        args.true_points,
        args.test_windows or [None],
        [() if f == ["none"] else tuple(f) for f in args.flip_classes]
        if args.flip_classes
        else [None],
        args.fit_boxes or ["measured" if LocalisationConfig.fit_boxes else "off"],
    )
