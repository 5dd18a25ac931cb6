"""Are the outputs of `workbench labels`, `backproject` (every method), `worksite`,
`mono3d` (camera only and with the lidar), `localize` and `train` (all four models) on the
tiny presets byte-identical between two revisions? Runs the command line of each revision
(a git worktree of ``--base``, and this checkout) on the same recipe scenes, in separate
processes, and compares every output file by SHA-256; the workflows read the same small
models, trained once by this checkout, and each revision trains its own small models too.
manifest.json is compared without the fields that name the machine (``scene_dir``,
``versions``), the per-file hashes (the files themselves are compared) and the training
time (``training_seconds``, each epoch's ``seconds`` and ``images_per_second``);
summary.json without the run's speed (``frames_per_second``, ``seconds``).

    python benchmarks/same_outputs.py --base REV [--methods METHOD ...]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RECIPES = ("indoor_rooms", "reef_survey", "worksite_rgbd", "harbour")
MACHINE_FIELDS = ("scene_dir", "versions", "files", "format")
SPEED_FIELDS = ("frames_per_second", "seconds")
# Small models, trained once by this checkout and read by both revisions (seconds each).
BACKBONE = {"stem_channels": 8, "pyramid_channels": 8}
KEYPOINTS = {"epochs": 1, "batch_size": 4, "warmup_steps": 2, "input_scale": 1.0, "threads": 1,
             "keypoints": {"head_channels": 16, "backbone": {"widths": [8, 16, 16, 16], **BACKBONE}}}  # fmt: skip
DETECTOR = {"epochs": 1, "batch_size": 4, "warmup_steps": 2, "threads": 1,
            "detector": {"head_channels": 16, "backbone": {"widths": [8, 16, 16, 16], **BACKBONE}}}  # fmt: skip
REFINE3D = {"epochs": 1, "batch_size": 8, "warmup_steps": 1, "threads": 1, "grid_size": 16,
            "channels": [4, 8], "hidden": 16, "frame_step": 4}  # fmt: skip
TIME_FIELDS = ("training_seconds",)
EPOCH_TIME_FIELDS = ("seconds", "images_per_second")
MULTIBIN = {"epochs": 1, "batch_size": 8, "warmup_steps": 1, "threads": 1, "crop_size": 32,
            "dims_hidden": 16, "orientation_hidden": 16,
            "backbone": {"widths": [8, 8, 8, 8], "blocks": [1, 1, 1, 1], **BACKBONE}}  # fmt: skip


def workbench(checkout: Path, *args) -> None:
    code = "import sys; from workbench.cli import main; sys.exit(main(sys.argv[1:]))"
    subprocess.run(
        [sys.executable, "-c", code, *map(str, args)],
        cwd=checkout, check=True, stdout=subprocess.DEVNULL,
        env={**os.environ, "PYTHONPATH": str(checkout)},
    )  # fmt: skip


MANIFESTS: dict[str, dict] = {}


def fingerprint(folder: Path) -> dict[str, str]:
    """{relative path: sha256}; manifests without machine fields; markers left out (new)."""
    prints = {}
    for path in sorted(folder.rglob("*")):
        if not path.is_file() or path.name == ".workbench-output.json":
            continue
        data = path.read_bytes()
        if path.name == "manifest.json":
            manifest = json.loads(data)
            for key in MACHINE_FIELDS + TIME_FIELDS:
                manifest.pop(key, None)
            for epoch in manifest.get("history", []):
                for key in EPOCH_TIME_FIELDS:
                    epoch.pop(key, None)
            # the revision's own work folder (a model's training data) named alike
            data = json.dumps(manifest, sort_keys=True).replace(str(folder.parent), "<work>").encode()  # fmt: skip
            MANIFESTS.setdefault(str(path), manifest)
        elif path.name == "summary.json":
            summary = json.loads(data)
            for key in SPEED_FIELDS:
                summary.pop(key, None)
            data = json.dumps(summary, sort_keys=True).encode()
        prints[str(path.relative_to(folder))] = hashlib.sha256(data).hexdigest()
    return prints


def outputs(checkout: Path, scenes: dict[str, Path], models: dict[str, Path], work: Path, methods) -> dict[str, str]:  # fmt: skip
    prints = {}
    labelled = [scenes[name] for name in RECIPES if name != "harbour"]
    workbench(checkout, "labels", *labelled, "--out", work / "labels", "--quiet")
    prints.update({f"labels/{k}": v for k, v in fingerprint(work / "labels").items()})
    for name in ("reef_survey", "indoor_rooms"):
        for method in methods:
            out = work / f"bp_{name}_{method}"
            workbench(
                checkout,
                "backproject",
                scenes[name],
                "--oracle",
                "default",
                "--method",
                method,
                "--out",
                out,
            )
            prints.update({f"{out.name}/{k}": v for k, v in fingerprint(out).items()})
    runs = {
        "worksite": ["worksite", scenes["worksite_rgbd"], "--oracle", "default"],
        "mono3d_camera": [
            "mono3d",
            scenes["harbour"],
            "--oracle",
            "default",
            "--multibin",
            models["multibin"],
        ],  # fmt: skip
        "mono3d_lidar": [
            "mono3d",
            scenes["harbour"],
            "--oracle",
            "default",
            "--multibin",
            models["multibin"],
            "--lidar",
        ],  # fmt: skip
        "localize": [
            "localize",
            scenes["indoor_rooms"],
            "--labels",
            label_folder(work / "labels", scenes["indoor_rooms"]),
            "--model",
            models["keypoints"],
            "--threads",
            "1",
        ],  # fmt: skip
    }
    for name, args in runs.items():
        workbench(checkout, *args, "--out", work / name, "--quiet")
        prints.update({f"{name}/{k}": v for k, v in fingerprint(work / name).items()})
    trainings = {
        "detector": [scenes["indoor_rooms"], DETECTOR],
        "keypoints": [label_folder(work / "labels", scenes["indoor_rooms"]), KEYPOINTS],
        "refine3d": [scenes["worksite_rgbd"], REFINE3D],
        "multibin": [scenes["harbour"], MULTIBIN],
    }
    for kind, (data, config) in trainings.items():
        (work / f"{kind}.json").write_text(json.dumps(config))
        out = work / f"train_{kind}"
        workbench(checkout, "train", kind, data, "--out", out, "--config", work / f"{kind}.json", "--quiet")  # fmt: skip
        prints.update({f"{out.name}/{k}": v for k, v in fingerprint(out).items()})
    return prints


def label_folder(labels: Path, scene_dir: Path) -> Path:
    """The folder ``workbench labels`` wrote for ``scene_dir`` (named after its scene)."""
    name = json.loads((scene_dir / "scene.json").read_text())["name"]
    return labels / name


def train_models(scenes: dict[str, Path], work: Path) -> dict[str, Path]:
    """The small keypoint model and MultiBin both revisions run (trained by this checkout)."""
    work.mkdir(parents=True)
    (work / "keypoints.json").write_text(json.dumps(KEYPOINTS))
    (work / "multibin.json").write_text(json.dumps(MULTIBIN))
    workbench(REPO, "labels", scenes["indoor_rooms"], "--out", work / "labels", "--quiet")
    labels = label_folder(work / "labels", scenes["indoor_rooms"])
    workbench(REPO, "train", "keypoints", labels, "--out", work / "keypoints",
              "--config", work / "keypoints.json", "--quiet")  # fmt: skip
    workbench(REPO, "train", "multibin", scenes["harbour"], "--out", work / "multibin",
              "--config", work / "multibin.json", "--quiet")  # fmt: skip
    return {"keypoints": work / "keypoints", "multibin": work / "multibin"}


def main(base: str, methods) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(tmp / "base"), base],
            cwd=REPO,
            check=True,
            capture_output=True,
        )
        try:
            scenes = {}
            for name in RECIPES:  # scenes from this checkout's recipes, read by both
                scenes[name] = tmp / "scenes" / name
                workbench(
                    REPO, "recipe", name, "--preset", "tiny", "--out", scenes[name], "--quiet"
                )
            models = train_models(scenes, tmp / "models")
            before = outputs(tmp / "base", scenes, models, tmp / "before", methods)
            after = outputs(REPO, scenes, models, tmp / "after", methods)
        finally:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(tmp / "base")], cwd=REPO, check=True
            )
    differ = sorted(k for k in before.keys() & after.keys() if before[k] != after[k])
    only = sorted(before.keys() ^ after.keys())
    print(
        f"{len(before.keys() & after.keys())} output files compared between {base} and the working tree"
    )
    for key in differ:
        print(f"  differs: {key}")
        if key.endswith("manifest.json"):
            a, b = (MANIFESTS[str(tmp / side / key)] for side in ("before", "after"))
            print(
                f"    manifest fields: {sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))}"
            )
    for key in only:
        print(f"  only in {'base' if key in before else 'working tree'}: {key}")
    if not differ and not only:
        print("  all identical")
    return 1 if differ or only else 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", required=True, help="git revision to compare with")
    parser.add_argument(
        "--methods",
        nargs="+",
        default=[
            "core",
            "faces",
            "faces_cc",
            "dense",
            "dense_faces",
            "dense_faces_cc",
            "faces_cc_whole",
        ],
    )
    args = parser.parse_args()
    sys.exit(main(args.base, args.methods))
