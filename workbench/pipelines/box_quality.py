"""Fitting the learned box quality (``lift.box_quality``) on generated worksite sequences:
each training scene's noisy-oracle detections lifted by the geometric lifting with the size
priors, each lifted box labelled by whether it reaches IoU_vol ``iou`` with its object's
true box in that frame (the objects the sensor can measure, ``measurable``; a detection of
any other gets 0), the logistic regression fitted for each candidate regularisation, and
the one whose scores give the validation scenes the best per-frame 3D mAP kept.

    quality = main([Path("scenes/worksite_rgbd_s1")], [Path("scenes/worksite_rgbd_s4")],
                   Path("priors.json"), Path("box_quality.json"))
    run_worksite(scene, detections, config, priors=priors, box_quality=quality)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from workbench.boxes import iou_3d
from workbench.dataio.box_quality_file import write_box_quality
from workbench.dataio.scene_folder import read_scene
from workbench.dataio.size_priors_file import read_size_priors
from workbench.evaluate.metrics3d import evaluate_3d
from workbench.lift.box_quality import fit_box_quality, predict_quality, quality_features
from workbench.pipelines.worksite import (
    WorksiteConfig,
    lifted_as_detections,
    measurable,
    measurable_truth_2d,
    oracle_detections,
    run_worksite,
    truth_boxes_per_frame,
)
from workbench.structs import Box3D, BoxQuality, Scene, SizePriors


@dataclass(frozen=True)
class BoxQualityConfig:
    """The IoU_vol a box must reach to count as a hit, the candidate regularisations
    (scikit-learn's C) the validation chooses from, and the noisy-oracle preset whose
    detections are lifted."""

    iou: float = 0.5
    regularisation: tuple[float, ...] = (0.03, 0.1, 0.3, 1.0, 3.0, 10.0)
    oracle: str = "default"

    def __post_init__(self) -> None:
        if not 0 < self.iou < 1:
            raise ValueError(f"BoxQualityConfig.iou must lie in (0, 1), got {self.iou}")
        if not self.regularisation or not all(c > 0 for c in self.regularisation):
            raise ValueError(f"BoxQualityConfig.regularisation needs positive values, got {self.regularisation}")  # fmt: skip


@dataclass(frozen=True)
class QualitySamples:
    """One scene's lifted boxes (``lifted``: rows with a box, ``true_iou`` added) and the
    measurable objects' true boxes per frame (``truth``, Table 3's ground truth)."""

    scene: Scene
    lifted: pd.DataFrame
    truth: pd.DataFrame


def quality_samples(scene_dir: Path, priors: SizePriors, oracle: str = "default") -> QualitySamples:  # fmt: skip
    """The geometric lifting's boxes of a generated scene, each with its IoU_vol against its
    object's true box in that frame (0 for a detection of no measurable object)."""
    scene = read_scene(scene_dir, load_mesh=False)
    if scene.truth is None:
        raise ValueError(f"{scene_dir}: no truth/objects.parquet; the box quality trains on generated scenes")  # fmt: skip
    truth_2d = measurable_truth_2d(scene)
    detections = oracle_detections(scene, oracle, truth_2d)
    lifting = WorksiteConfig(lifting="geometric", tracking=False, merging=False, fuse_points=False)
    lifted = run_worksite(scene, detections, lifting, priors=priors).lifted
    lifted = lifted[lifted["reason"] == ""].reset_index(drop=True)
    truth = truth_boxes_per_frame(scene, measurable(truth_2d, scene, WorksiteConfig()))
    truth_of = dict(zip(detections["det_id"], detections["truth_object_id"], strict=True))
    true_box = {(s, o): Box3D([r.cx, r.cy, r.cz], [r.sx, r.sy, r.sz], np.asarray(r.R).reshape(3, 3))
                for s, o, r in zip(truth["scene"], truth["object_id"], truth.itertuples(index=False), strict=True)}  # fmt: skip
    ious = []
    for row in lifted.itertuples(index=False):
        box = true_box.get((f"{scene.name}/{row.frame_id}", truth_of.get(row.det_id, -1)))
        ious.append(0.0 if box is None else iou_3d(Box3D.from_upright([row.cx, row.cy, row.cz], [row.sx, row.sy, row.sz], row.yaw), box))  # fmt: skip
    return QualitySamples(scene, lifted.assign(true_iou=ious), truth)


def frame_map(samples: list[QualitySamples], scores: list[np.ndarray] | None = None) -> float:
    """Per-frame 3D mAP (11-point, IoU_vol 0.5, over the classes with truth) of the
    samples' boxes, ranked by ``scores`` (one array per scene; default: the 2D scores)."""
    truth, detections = [], []
    for k, s in enumerate(samples):
        lifted = s.lifted if scores is None else s.lifted.assign(score_3d=scores[k])
        detections.append(lifted_as_detections(s.scene, lifted))
        truth.append(s.truth)
    result = evaluate_3d(pd.concat(truth, ignore_index=True), pd.concat(detections, ignore_index=True), (0.5,), "voc07")  # fmt: skip
    per_class = result.per_class
    return float(per_class.loc[per_class["n_gt"] > 0, "ap"].mean())


def fit_on_scenes(train: list[QualitySamples], val: list[QualitySamples], priors: SizePriors, config: BoxQualityConfig) -> BoxQuality:  # fmt: skip
    """The box quality fitted on ``train`` for each candidate regularisation; the one whose
    scores give ``val`` the best per-frame 3D mAP (the smaller on a tie), with its
    validation (every candidate's mAP, and the 2D scores' mAP) recorded."""
    classes = tuple(sorted(priors.classes))
    size_means = np.array([priors.classes[c].mean for c in classes])
    lifted = pd.concat([s.lifted for s in train], ignore_index=True)
    unsized = sorted(set(pd.concat([s.lifted["class"] for s in [*train, *val]]).astype(str)) - set(classes))  # fmt: skip
    if unsized:
        raise ValueError(f"the size priors have no class {unsized}: fit them on scenes that show every class (workbench priors)")  # fmt: skip
    features = quality_features(lifted, classes, size_means)
    hits = lifted["true_iou"].to_numpy() >= config.iou
    sources = tuple(s.scene.name for s in train)
    fitted = {c: fit_box_quality(features, hits, classes, size_means, c, config.iou, sources) for c in config.regularisation}  # fmt: skip
    scores = {c: frame_map(val, [predict_quality(q, s.lifted) for s in val]) for c, q in fitted.items()}  # fmt: skip
    best = max(sorted(scores), key=lambda c: scores[c])
    validation = {
        "scenes": [s.scene.name for s in val], "map_2d_score": frame_map(val), "map_quality": scores[best],
        "map_per_regularisation": {str(c): v for c, v in scores.items()},
        "train_boxes": int(len(lifted)), "train_hits": int(hits.sum()),
    }  # fmt: skip
    q = fitted[best]
    return BoxQuality(q.classes, q.features, q.mean, q.std, q.weights, q.bias, q.size_means, q.iou, q.regularisation, q.sources, validation)  # fmt: skip


def main(train_dirs: list[Path], val_dirs: list[Path], priors_path: Path, out: Path, config: BoxQualityConfig | None = None, progress: bool = False) -> BoxQuality:  # fmt: skip
    """Lift every scene, fit, choose on the validation scenes, write ``out``."""
    config = config or BoxQualityConfig()
    priors = read_size_priors(priors_path)
    dirs = [*train_dirs, *val_dirs]
    samples = [quality_samples(d, priors, config.oracle) for d in tqdm(dirs, desc="lifting scenes", unit="scene", disable=not progress)]  # fmt: skip
    quality = fit_on_scenes(samples[: len(train_dirs)], samples[len(train_dirs) :], priors, config)
    write_box_quality(out, quality, [*dirs, Path(priors_path)])
    return quality
