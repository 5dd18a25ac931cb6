"""COCO bbox evaluation of 5,000 images x 50 detections: ours next to pycocotools and
faster-coco-eval in the same run, with the 12 summary numbers compared.

    python benchmarks/bench_coco_eval.py [--images N] [--skip-pycocotools]
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.evaluate.coco_cases import dataset_from_dict, random_case, results_frame  # noqa: E402
from workbench.evaluate.coco import STAT_NAMES, evaluate_coco  # noqa: E402


def make_case(n_images: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    data, results = random_case(rng, n_images=n_images, n_cats=20, max_gt=14, max_det=50)
    # Exactly 50 detections per image, as the benchmark is specified.
    by_image: dict[int, list] = {}
    for r in results:
        by_image.setdefault(r["image_id"], []).append(r)
    fixed = []
    for img in data["images"]:
        dets = by_image.get(img["id"], [])
        while len(dets) < 50:
            w, h = np.exp(rng.uniform(np.log(4), np.log(250), 2))
            dets.append({"image_id": img["id"], "category_id": data["categories"][int(rng.integers(20))]["id"],
                         "bbox": [float(rng.uniform(0, 640 - w)), float(rng.uniform(0, 480 - h)), float(w), float(h)],
                         "score": float(rng.random())})  # fmt: skip
        fixed += dets[:50]
    return data, fixed


def run_pycocotools(data, results, module: str):
    if module == "pycocotools":
        from pycocotools.coco import COCO
        from pycocotools.cocoeval import COCOeval
    else:
        from faster_coco_eval import COCO
        from faster_coco_eval import COCOeval_faster as COCOeval
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = copy.deepcopy(data)
        gt.createIndex()
        dt = gt.loadRes(copy.deepcopy(results))
        start = time.perf_counter()
        ev = COCOeval(gt, dt, "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
        elapsed = time.perf_counter() - start
    return dict(zip(STAT_NAMES, np.asarray(ev.stats[:12], dtype=float), strict=True)), elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--images", type=int, default=5000)
    parser.add_argument("--skip-pycocotools", action="store_true")
    args = parser.parse_args()
    data, results = make_case(args.images)
    gt, res = dataset_from_dict(data), results_frame(results)
    print(
        f"{len(data['images'])} images, {len(data['annotations'])} ground truth, {len(results)} detections"
    )
    start = time.perf_counter()
    ours = evaluate_coco(gt, res).stats
    t_ours = time.perf_counter() - start
    rows = [("workbench", t_ours, ours)]
    for name in ("faster_coco_eval",) + (() if args.skip_pycocotools else ("pycocotools",)):
        stats, elapsed = run_pycocotools(data, results, name)
        rows.append((name, elapsed, stats))
    reference = rows[-1][2]
    for name, elapsed, stats in rows:
        diff = max(abs(stats[k] - reference[k]) for k in STAT_NAMES)
        print(
            f"{name:<18} {elapsed:8.2f} s   ratio to ours {elapsed / t_ours:6.2f}   max |stat - {rows[-1][0]}| = {diff:.2e}"
        )
    print("stats:", {k: round(v, 4) for k, v in ours.items()})


if __name__ == "__main__":
    main()
