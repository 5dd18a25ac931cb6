"""Random COCO ground truth + detections, and pycocotools as the oracle."""

import contextlib
import copy
import io

import numpy as np
import pandas as pd

from workbench.dataio.coco import CocoDataset


def random_case(rng, n_images=None, n_cats=None, max_gt=8, max_det=15):
    n_images = n_images or int(rng.integers(1, 25))
    n_cats = n_cats or int(rng.integers(1, 6))
    images = [
        {"id": int(i), "file_name": f"{i}.png", "width": 640, "height": 480}
        for i in rng.permutation(np.arange(1, n_images + 1) * 3)
    ]
    cat_ids = sorted(rng.choice(np.arange(1, max(20, 2 * n_cats)), n_cats, replace=False).tolist())
    categories = [{"id": int(c), "name": f"c{c}", "supercategory": ""} for c in cat_ids]
    annotations, results = [], []
    ann_id = 1
    tie_scores = rng.random() < 0.5
    # On a coarse grid many IoUs tie exactly, which exercises pycocotools' tie rules.
    grid = 5.0 if rng.random() < 0.3 else 0.0

    def snap(v):
        return float(np.round(v / grid) * grid) if grid else float(v)

    for img in images:
        n_gt = int(rng.integers(0, max_gt + 1)) if rng.random() > 0.15 else 0
        gts = []
        for _ in range(n_gt):
            w, h = np.exp(rng.uniform(np.log(4), np.log(250), 2))
            x, y = rng.uniform(0, 640 - w), rng.uniform(0, 480 - h)
            x, y, w, h = snap(x), snap(y), max(snap(w), 5.0), max(snap(h), 5.0)
            crowd = int(rng.random() < 0.1)
            area = float(w * h * (rng.uniform(0.5, 1.0) if rng.random() < 0.5 else 1.0))
            cat = int(rng.choice(cat_ids))
            annotations.append(
                {
                    "id": ann_id,
                    "image_id": img["id"],
                    "category_id": cat,
                    "bbox": [float(x), float(y), float(w), float(h)],
                    "area": area,
                    "iscrowd": crowd,
                }
            )
            gts.append((cat, x, y, w, h))
            ann_id += 1
        n_det = int(rng.integers(0, max_det + 1)) if rng.random() > 0.1 else 0
        if rng.random() < 0.03:
            n_det = 130  # beyond maxDets[-1]
        for _ in range(n_det):
            if gts and rng.random() < 0.7:
                cat, x, y, w, h = gts[int(rng.integers(len(gts)))]
                if rng.random() < 0.15:
                    cat = int(rng.choice(cat_ids))
                jitter = rng.normal(0, 0.12, 4) * [w, h, w, h]
                x, y, w, h = (
                    x + jitter[0],
                    y + jitter[1],
                    max(1.0, w + jitter[2]),
                    max(1.0, h + jitter[3]),
                )
            else:
                cat = int(rng.choice(cat_ids))
                w, h = np.exp(rng.uniform(np.log(4), np.log(250), 2))
                x, y = rng.uniform(0, 640 - w), rng.uniform(0, 480 - h)
            x, y, w, h = snap(x), snap(y), max(snap(w), 1.0), max(snap(h), 1.0)
            score = float(np.round(rng.random(), 1) if tie_scores else rng.random())
            results.append(
                {
                    "image_id": img["id"],
                    "category_id": cat,
                    "bbox": [float(x), float(y), float(w), float(h)],
                    "score": score,
                }
            )
    return {"images": images, "annotations": annotations, "categories": categories}, results


def dataset_from_dict(data) -> CocoDataset:
    ann = pd.DataFrame(
        [
            {
                "id": a["id"],
                "image_id": a["image_id"],
                "category_id": a["category_id"],
                "x": a["bbox"][0],
                "y": a["bbox"][1],
                "w": a["bbox"][2],
                "h": a["bbox"][3],
                "area": a["area"],
                "iscrowd": a["iscrowd"],
                "ignore": 0,
            }
            for a in data["annotations"]
        ],
        columns=["id", "image_id", "category_id", "x", "y", "w", "h", "area", "iscrowd", "ignore"],
    )
    return CocoDataset(pd.DataFrame(data["images"]), ann, pd.DataFrame(data["categories"]))


def results_frame(results) -> pd.DataFrame:
    return pd.DataFrame(
        [(r["image_id"], r["category_id"], *r["bbox"], r["score"]) for r in results],
        columns=["image_id", "category_id", "x", "y", "w", "h", "score"],
    )


def pycocotools_eval(data, results):
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = copy.deepcopy(data)
        gt.createIndex()
        dt = gt.loadRes(copy.deepcopy(results))
        ev = COCOeval(gt, dt, "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return ev
