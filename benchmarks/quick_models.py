"""What a model set gives each learned workflow on seeds its training never saw: the quick
set (`make models-quick`) by default, or the full set (`--models models`).

    python benchmarks/quick_models.py                       # models/quick, scenes under data/
    python benchmarks/quick_models.py --models models       # the full set, for comparison

Each row runs the workflow's own command on an unseen seed (its scene rendered first when
missing, with the default preset) and reads the numbers from its outputs:
- detector (reef): COCO AP50 on reef seed 2 against the instance masks' boxes;
- keypoints: camera localisation on indoor room seed 3 (its labels made when missing);
- detector + MultiBin (harbour): `mono3d` on harbour seed 5, camera only;
- detector + refinement (worksite): `worksite --refine` on worksite seed 5.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import data_recipes
from workbench.cli import main as workbench
from workbench.dataio.scene_folder import read_scene
from workbench.dataio.summary_json import measured
from workbench.pipelines.detection import detect_scene, evaluate_scene, load_detector


def scene(data: Path, recipe: str, seed: int) -> Path:
    folder = data / "scenes" / f"{recipe}_s{seed}"
    if not (folder / "scene.json").is_file():
        data_recipes.run(recipe, folder, preset="default", seed=seed, progress=False)
    return folder


def run(*args) -> float:
    """A workbench command, quiet (one torch thread where it runs a model); its seconds."""
    start = time.perf_counter()
    threads = ["--threads", "1"] if args[0] != "priors" else []
    code = workbench([*map(str, args), "--quiet", *threads])
    if code != 0:
        raise SystemExit(f"workbench {' '.join(map(str, args))} failed ({code})")
    return time.perf_counter() - start


def main(models: Path, data: Path) -> None:
    out = Path(tempfile.mkdtemp(prefix="quick_models_"))
    rows = []

    reef = read_scene(scene(data, "reef_survey", 2))
    start = time.perf_counter()
    stats = evaluate_scene(reef, detect_scene(reef, load_detector(models / "reef_survey", threads=1))).result.stats  # fmt: skip
    rows.append(("detector (reef)", reef.name, f"AP50 {stats['AP50']:.3f}, AP {stats['AP']:.3f}", time.perf_counter() - start))  # fmt: skip

    room = scene(data, "indoor_rooms", 3)
    labels = data / "labels" / "indoor_rooms_default_s3"
    if not (labels / "manifest.json").is_file():
        workbench(["labels", str(room), "--out", str(data / "labels"), "--quiet"])
    seconds = run("localisation", room, "--labels", labels, "--model", models / "indoor_keypoints", "--out", out / "loc")  # fmt: skip
    s = json.loads((out / "loc" / "summary.json").read_text())
    rows.append(("keypoints", room.name, f"{s['n_localised']} / {s['n_frames']} frames localised, median {s['median_rotation_error_deg']:.1f} deg / {s['median_translation_error_cm']:.0f} cm; 9-point error {s['mean_points_px']:.1f} px", seconds))  # fmt: skip

    harbour = scene(data, "harbour", 5)
    seconds = run("mono3d", harbour, "--detector", models / "harbour", "--multibin", models / "harbour_multibin", "--out", out / "mono3d")  # fmt: skip
    s = json.loads((out / "mono3d" / "summary.json").read_text())
    shown = "; ".join(
        f"{r['class']} ({r['n']}): OS {measured(r['OS'], '.2f')}, yaw {measured(r['median_yaw_error_deg'], '.1f', ' deg')}, "
        f"ground {measured(r['median_ground_error_m'], '.1f', ' m')}"
        for r in s["evaluation"] if r["source"] == "camera"
    )  # fmt: skip
    rows.append(("detector + MultiBin (harbour), camera only", harbour.name, f"lifted {s['n_lifted']} of {s['n_detections']}; {shown}", seconds))  # fmt: skip

    site = scene(data, "worksite_rgbd", 5)
    priors = data / "worksite_priors_quick.json"
    if not priors.is_file():  # `make worksite`'s priors for the quick set, from its sequences
        priors = out / "priors.json"
        run("priors", scene(data, "worksite_rgbd", 0), scene(data, "worksite_rgbd", 1), "--out", priors)  # fmt: skip
    seconds = run("worksite", site, "--model", models / "worksite_rgbd", "--priors", priors, "--out", out / "geometric")  # fmt: skip
    s = json.loads((out / "geometric" / "summary.json").read_text())
    rows.append(("detector, geometric lifting + priors (worksite)", site.name, f"building model P {s['precision']:.2f} / R {s['recall']:.2f} / F1 {s['f1']:.2f}, {s['n_objects']} objects", seconds))  # fmt: skip
    seconds = run("worksite", site, "--model", models / "worksite_rgbd", "--refine", models / "worksite_refine3d", "--out", out / "ws")  # fmt: skip
    s = json.loads((out / "ws" / "summary.json").read_text())
    rows.append(("detector + learned refinement (worksite)", site.name, f"building model P {s['precision']:.2f} / R {s['recall']:.2f} / F1 {s['f1']:.2f}, {s['n_objects']} objects", seconds))  # fmt: skip

    print(f"\nmodels {models}\n\n| models | unseen scene | result | run (s) |\n|---|---|---|---|")
    for name, where, result, seconds in rows:
        print(f"| {name} | {where} | {result} | {seconds:.0f} |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=Path, default=Path("models/quick"))
    parser.add_argument("--data", type=Path, default=Path("data"))
    args = parser.parse_args()
    main(args.models, args.data)
