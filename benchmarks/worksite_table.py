"""The README's worksite tables, in the shape of the worksite paper's Tables 2-4, on generated
worksite_rgbd sequences.

    python benchmarks/worksite_table.py data/scenes/worksite_rgbd_s0 data/scenes/worksite_rgbd_s5 \\
        --priors data/worksite_priors.json [--refine models/worksite_refine3d] \\
        [--box-quality data/worksite_box_quality.json] [--detector models/worksite_rgbd] [--oracle default]

Per detector (the noisy oracle, and the trained detector when given), pooled over the scenes:
- Table 2: 2D AP per class (VOC 11-point, IoU 0.5) against the truth boxes of the instance
  masks (objects with 50 pixels or more).
- Table 3: 3D AP per class (11-point, IoU_vol 0.5) of the per-frame lifted boxes for each
  lifting (raw anchor, carved voxels, geometric object points with the size priors, learned;
  with ``--box-quality`` also the geometric boxes ranked by the learned box quality; for a
  refinement that scores its boxes, also its boxes ranked by the 2D score, none refused)
  against the true boxes of the objects the depth sensor can measure in that frame
  (``pipelines.worksite.measurable``), where that frame's sensor saw them
  (``truth_boxes_per_frame``: the odometry's drift left out), beside the paper's column and
  two references: "true boxes", each detection with depth given its object's true box
  (detections of no measurable object keep their anchor cube), and "upper bound", what any
  lifting of these detections can reach: the true box for the best-scored detection of
  each measurable object in a frame, every other detection refused (the 2D detector's
  misses and its scores' order stay).
- Table 4: the building model's precision / recall / F1 at IoU_vol 0.5 (moving objects
  ignored; objects shown too little to count ignored, ``ignored_truth``) for the full
  system, without tracking, and without tracking and merging; for the geometric lifting
  also with the boxes averaged instead of fitted to the fused points; and per class for
  each lifting's full system.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.scene_folder import read_scene
from workbench.evaluate.metrics3d import evaluate_3d, scene_precision_recall
from workbench.evaluate.voc import evaluate_voc
from workbench.pipelines import worksite as ws

ABLATIONS = (("full system", True, True, True), ("full system, boxes averaged", True, True, False),
             ("without tracking", False, True, True),
             ("without tracking / merging", False, False, True))  # fmt: skip
# The worksite paper's Table 3 (Object R-CNN, 3D AP at IoU_vol 0.5), for the side-by-side column.
PAPER_TABLE3 = {"bucket": 0.65, "gas_canister": 0.81, "hard_hat": 0.76, "person": 0.75,
                "recycle_bin": 0.80, "safety_cone": 0.88, "safety_gloves": 0.80, "mAP": 0.79}  # fmt: skip


def markdown(table: pd.DataFrame) -> str:
    lines = ["| " + " | ".join(map(str, table.columns)) + " |", "|" + " --- |" * len(table.columns)]
    for row in table.itertuples(index=False):
        lines.append("| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in row) + " |")  # fmt: skip
    return "\n".join(lines)


def with_true_boxes(lifted: pd.DataFrame, detections: pd.DataFrame, truth: pd.DataFrame):
    """Every detection with depth (``lifted``, the anchor lifting's rows) given its object's
    true box in that frame where ``truth`` (the measurable objects) has one, with a
    ``truth_object`` column; and which rows got one. The others (the oracle's false
    positives, objects the sensor cannot measure) keep their anchor cube."""
    truth_of = dict(zip(detections["det_id"], detections["truth_object_id"], strict=True))
    true_rows = {(s, o): row for s, o, row in zip(truth["scene"], truth["object_id"], truth.to_dict("records"), strict=True)}  # fmt: skip
    out = lifted.copy()
    out["truth_object"] = [truth_of.get(d, -1) for d in lifted["object_id"]]
    matched = np.zeros(len(out), bool)
    columns = ["cx", "cy", "cz", "sx", "sy", "sz", "yaw"]
    for k, key in enumerate(zip(out["scene"], out["truth_object"], strict=True)):
        row = true_rows.get(key)
        if row is not None:
            out.loc[out.index[k], columns] = [row[c] for c in columns]
            out.at[out.index[k], "R"] = row["R"]
            matched[k] = True
    return out, matched


def main(scene_dirs: list[Path], refine: Path | None, detector: Path | None, oracle: str,
         priors_path: Path | None, quality_path: Path | None = None) -> None:  # fmt: skip
    from workbench.dataio.box_quality_file import read_box_quality
    from workbench.dataio.size_priors_file import read_size_priors

    priors = read_size_priors(priors_path) if priors_path else None
    quality = read_box_quality(quality_path) if quality_path else None
    refiner = None
    if refine is not None:
        from workbench.pipelines.refine3d import load_refiner

        refiner = load_refiner(refine)
    liftings = ["anchor", "carved", "geometric"] + (["learned"] if refiner else []) + (["geometric, learned score"] if quality else [])  # fmt: skip
    sources = [f"oracle:{oracle}"] + ([f"detector:{detector}"] if detector else [])
    scenes = []
    for folder in scene_dirs:
        scene = read_scene(folder, load_mesh=False)
        truth_2d = ws.measurable_truth_2d(scene)
        scenes.append((scene, truth_2d))
    for source in sources:
        runs: dict[tuple, list] = {}
        gt2d, det2d, gt3d, det3d, truths, ignored = [], [], [], [], [], []
        for scene, truth_2d in scenes:
            if source.startswith("oracle"):
                detections = ws.oracle_detections(scene, oracle, truth_2d)
            else:
                from workbench.pipelines.detection import detect_scene, load_detector

                detections = detect_scene(scene, load_detector(detector))
            seen = truth_2d[truth_2d["n_pixels"] >= 50]
            gt2d.append(seen.assign(image_id=[f"{scene.name}/{f}" for f in seen["frame_id"]]))
            det2d.append(detections.assign(image_id=[f"{scene.name}/{f}" for f in detections["frame_id"]]))  # fmt: skip
            gt3d.append(ws.truth_boxes_per_frame(scene, ws.measurable(truth_2d, scene, ws.WorksiteConfig())))  # fmt: skip
            truths.append(ws.seen_truth(scene, truth_2d, ws.WorksiteConfig()))
            ignored.append(ws.ignored_truth(scene, truth_2d, ws.WorksiteConfig()))
            for lifting in liftings:
                for name, tracking, merging, fuse in ABLATIONS:
                    if not fuse and lifting != "geometric":
                        continue
                    scored = lifting == "geometric, learned score"
                    if not fuse and scored:
                        continue
                    config = ws.WorksiteConfig(lifting="geometric" if scored else lifting, tracking=tracking, merging=merging, fuse_points=fuse)  # fmt: skip
                    result = ws.run_worksite(scene, detections, config, refiner, truth_2d, priors=priors, box_quality=quality if scored else None)  # fmt: skip
                    runs.setdefault((lifting, name), []).append(result.model)
                    if name == "full system":
                        det3d.append(ws.lifted_as_detections(scene, result.lifted).assign(lifting=lifting))  # fmt: skip
                        if lifting == "learned" and "score_3d" in result.lifted.columns:
                            # The same boxes ranked by the 2D score, none refused for their
                            # score (a refused box keeps its box; only its reason is set).
                            unscored = result.lifted.drop(columns="score_3d")
                            by_score = unscored["reason"].str.startswith(ws.LOW_QUALITY_REASON)
                            unscored.loc[by_score, "reason"] = ""
                            det3d.append(ws.lifted_as_detections(scene, unscored).assign(lifting="learned, 2D score"))  # fmt: skip
                        if lifting == "anchor":
                            true, matched = with_true_boxes(det3d[-1], detections, gt3d[-1])
                            det3d.append(true.assign(lifting="true boxes"))
                            best = true[matched].sort_values(
                                "score", ascending=False, kind="stable"
                            )
                            best = best[~best.duplicated(["scene", "truth_object"])]
                            det3d.append(best.assign(lifting="upper bound"))
        print(f"\n### {source}, scenes: {', '.join(s.name for s, _ in scenes)}\n")
        voc = evaluate_voc(pd.concat(gt2d), pd.concat(det2d), 0.5, "voc07").per_class
        table2 = voc[["class", "ap", "n_gt"]].rename(columns={"ap": "2D AP", "n_gt": "truth boxes"})
        print("Table 2 (2D AP, 11-point, IoU 0.5):\n")
        print(markdown(pd.concat([table2, pd.DataFrame([{"class": "mAP", "2D AP": table2["2D AP"].mean(), "truth boxes": int(table2["truth boxes"].sum())}])])))  # fmt: skip
        gt = pd.concat(gt3d, ignore_index=True)
        det = pd.concat(det3d, ignore_index=True)
        columns = {}
        scored = ["learned, 2D score"] if (det["lifting"] == "learned, 2D score").any() else []
        for lifting in [*liftings, *scored, "true boxes", "upper bound"]:
            e = evaluate_3d(gt, det[det["lifting"] == lifting], (0.5,), "voc07").per_class
            e = e[e["n_gt"] > 0].set_index("class")["ap"]
            columns[lifting] = e
        table3 = pd.DataFrame(columns)
        table3.loc["mAP"] = table3.mean()
        table3["paper: Object R-CNN"] = [PAPER_TABLE3.get(c, float("nan")) for c in table3.index]
        print("\nTable 3 (3D AP, 11-point, IoU_vol 0.5, measurable objects):\n")
        print(markdown(table3.reset_index().rename(columns={"index": "class"})))
        rows, per_class = [], []
        truth = pd.concat(truths, ignore_index=True)
        ignore = pd.concat(ignored, ignore_index=True)
        for (lifting, name), models in runs.items():
            if lifting == "anchor":
                continue
            pr = scene_precision_recall(truth, pd.concat(models, ignore_index=True), 0.5, ignore)
            total = pr[pr["class"] == "all"].iloc[0]
            rows.append({"lifting": lifting, "system": name, "precision": float(total["precision"]),
                         "recall": float(total["recall"]), "F1": float(total["f1"]),
                         "objects": int(total["tp"] + total["fp"]), "truth": int(total["tp"] + total["fn"]),
                         "ignored": int(total["ignored"])})  # fmt: skip
            if name == "full system":
                per_class.append(pr.assign(lifting=lifting))
        print("\nTable 4 (building model vs truth, IoU_vol 0.5, moving objects ignored):\n")
        print(markdown(pd.DataFrame(rows)))
        print("\nTable 4 per class (full system):\n")
        table = pd.concat(per_class, ignore_index=True)
        print(
            markdown(
                table[
                    ["lifting", "class", "tp", "fp", "fn", "precision", "recall", "f1", "ignored"]
                ]
            )
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenes", nargs="+", type=Path, help="worksite_rgbd scene folders")
    parser.add_argument("--refine", type=Path, default=None, help="trained refine3d model")
    parser.add_argument("--detector", type=Path, default=None, help="trained 2D detector")
    parser.add_argument("--oracle", default="default", help="noisy-oracle preset")
    parser.add_argument("--priors", type=Path, default=None, help="size priors (workbench priors)")
    parser.add_argument("--box-quality", type=Path, default=None, help="learned box quality (workbench box-quality)")  # fmt: skip
    args = parser.parse_args()
    main(args.scenes, args.refine, args.detector, args.oracle, args.priors, args.box_quality)
