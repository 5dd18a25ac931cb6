"""Learning curves of keypoint models from their manifests: the validation error against
epochs (every model's history) and against training frames (each model's last epoch).

    python benchmarks/keypoint_learning_curve.py models/indoor_keypoints models_out/kp_grid

The validation is the model's own ``--val`` split (a room it was not trained on); the
error is the mean 9-point error of the matched objects in frame pixels, with the 90th
percentile, the 5-px accuracy and the share found. Prints Markdown tables.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.dataio.models import read_model_manifest


def _name(manifest: dict, folder: Path) -> str:
    if "crops" in manifest["config"]:  # a crop stage (train keypoint-crops)
        return f"{folder.name} (crop stage)"
    head = manifest["config"].get("keypoints", {}).get("head", "singleshot")
    return f"{folder.name} ({head})"


def _cells(v: dict) -> str:
    p90 = v.get("p90_px", float("nan"))
    return f"{v['mean_px']:.1f} / {p90:.1f} / {v['acc5_points']:.3f} / {v['found']:.2f}"


def main(models: list[Path], every: int) -> None:
    manifests = [(folder, read_model_manifest(folder)) for folder in models]
    print("Validation 9-point error against epochs: mean (px) / 90th percentile (px) / "
          "5-px accuracy / found\n")  # fmt: skip
    print("| epoch | " + " | ".join(_name(m, f) for f, m in manifests) + " |")
    print("|" + " --- |" * (len(manifests) + 1))
    longest = max(len(m["history"]) for _, m in manifests)
    for epoch in range(1, longest + 1):
        if epoch % every and epoch != longest:
            continue
        cells = []
        for _, m in manifests:
            entry = next((h for h in m["history"] if h["epoch"] == epoch), None)
            cells.append(_cells(entry["validation"]) if entry and entry["validation"] else "-")
        print(f"| {epoch} | " + " | ".join(cells) + " |")
    print("\nAgainst training frames (last epoch):\n")
    print("| model | training frames | epochs | minutes | validation: mean / p90 (px) / "
          "5-px accuracy / found |")  # fmt: skip
    print("| --- | --- | --- | --- | --- |")
    for folder, m in sorted(manifests, key=lambda fm: fm[1]["n_train_images"]):
        last = next((h for h in reversed(m["history"]) if h["validation"]), None)
        print(f"| {_name(m, folder)} | {m['n_train_images']} | {m['epochs_done']} | "
              f"{m.get('training_seconds', float('nan')) / 60:.0f} | "
              f"{_cells(last['validation']) if last else '-'} |")  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", type=Path, nargs="+")
    parser.add_argument("--every", type=int, default=5, help="print every this many epochs")
    args = parser.parse_args()
    main(args.models, args.every)
