"""Training and inference of the crop stage of the 9-keypoint localisation
(``models.keypoint_crops``) on in-memory samples: full-resolution frames with the 9 control
points of every labelled object (``KeypointSamples`` at input scale 1).

``train_crop_keypoints`` is the shared loop (``models.optimisation``). One sample is one
labelled object: each epoch cuts its window from the labels' points with a random shift and
scale and the photometric jitter of the first stage (``models.augment.photometric``).
Validation cuts every validation object's window with a fixed draw of the same jitter
(seeded, so every epoch sees the same windows), refines it ``iterations`` times and
reports the 9-point error in frame pixels as the first stage's validation does
(``acc5_points``, ``mean_px``, ``p90_px``), with ``start_mean_px``: the error of the
jittered windows' own points, the labels moved with the window, which the network must
undo. With ``first_stage`` set, the samples carry that model's predictions on the
validation frames and the validation is the two stages' together
(``two_stage_validation``): per class the first stage's error and the refined one, the
classes the crop stage improves (``refine_classes``, the only ones the localisation then
refines), and the error of the two together, from which the localisation's gate comes.
``refine_keypoints`` runs on a first stage's predictions.

Shapes: points (N, 9, 2) frame pixels, pixel centres at integers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from workbench.models.augment import AugmentConfig, photometric
from workbench.models.keypoint_crops import (
    CropConfig,
    CropKeypointNet,
    align_to,
    averaged_window_offsets,
    crop_batch,
    crop_point_loss,
    crop_window,
    cut_crop,
    mirror_crop_points,
)
from workbench.models.keypoint_train import (
    KeypointSamples,
    match_objects,
    point_error_summary,
    symmetric_point_distances,
    symmetric_point_error,
)
from workbench.models.optimisation import (
    EpochReport,
    Optimisation,
    configure_torch,
    load_optimizer_tensors,
    make_optimizer,
    run_epochs,
)


@dataclass(frozen=True)
class CropTrainConfig(Optimisation):
    """Everything a crop-stage training run depends on (saved in the model's manifest): the
    network and its windows, the photometric jitter (``augment``: only its brightness,
    contrast, saturation and hue are used) and the shared optimisation (60 epochs, batch
    32: a sample is one object's 128-pixel crop, an eighth of a frame's cost).
    ``first_stage``: a trained keypoint model's folder to validate after (None: the crop
    stage alone, from jittered windows); its predictions match a label within ``match_px``
    of its centre (frame pixels). ``init_backbone``: a trained keypoint model's folder
    whose backbone (the same ``BackboneConfig``) starts the crop network's, the rest
    seeded as usual (None: all from ``seed``). ``mirror``: the chance that a training
    sample of ``crops.flip_classes`` is read mirrored left to right, its points renamed by
    the reflection (``mirror_crop_points``), as the last pass reads those classes' windows
    at test time: the network then learns the mirrored objects it is shown there."""

    epochs: int = 60
    batch_size: int = 32
    crops: CropConfig = field(default_factory=CropConfig)
    augment: AugmentConfig = field(default_factory=lambda: AugmentConfig(flip=0.0))
    first_stage: str | None = None
    match_px: float = 64.0
    init_backbone: str | None = None
    mirror: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 <= self.mirror <= 1:
            raise ValueError(f"mirror must be a probability in [0, 1], got {self.mirror}")
        if self.augment.flip != 0:
            raise ValueError("augment.flip must be 0 for keypoints (a flip mirrors the corners)")
        if not self.match_px > 0:
            raise ValueError(f"match_px must be > 0, got {self.match_px}")


def object_index(samples: KeypointSamples) -> list[tuple[int, int]]:
    """(frame, object) of every labelled object of the samples, in order."""
    return [(i, k) for i, points in enumerate(samples.points) for k in range(len(points))]


def build_crop_model(
    config: CropTrainConfig, class_names, state: dict | None = None, backbone: dict | None = None
) -> CropKeypointNet:
    """The crop network for ``class_names``, weights seeded from ``config.seed`` (or
    ``state``); ``backbone``: a backbone's state (its keys without the ``backbone.``
    prefix) that replaces the seeded backbone."""
    torch.manual_seed(config.seed)
    crops = replace(config.crops, classes=tuple(class_names))
    flip_class_indices(crops)
    model = CropKeypointNet(crops)
    if state is not None:
        model.load_state_dict(state)
    elif backbone is not None:
        model.backbone.load_state_dict(backbone)
    return model


def flip_class_indices(crops: CropConfig) -> set[int]:
    """The indices in ``crops.classes`` of its ``flip_classes``; refused when one is not a
    class of the network."""
    unknown = sorted(set(crops.flip_classes) - set(crops.classes))
    if unknown:
        raise ValueError(f"crops.flip_classes names {unknown}, which are not among the network's "
                         f"classes {list(crops.classes)}")  # fmt: skip
    return {crops.classes.index(name) for name in crops.flip_classes}


def jittered_windows(samples: KeypointSamples, objects, crops: CropConfig, generator: torch.Generator):  # fmt: skip
    """One window per (frame, object): around the object's labelled points, shifted by up
    to ``jitter_shift`` of its extent and scaled log-uniformly by 1 +- ``jitter_scale``."""
    u = torch.rand(len(objects), 3, generator=generator, dtype=torch.float64).numpy()
    shift = (u[:, :2] * 2 - 1) * crops.jitter_shift
    lo, hi = np.log(1 - crops.jitter_scale), np.log(1 + crops.jitter_scale)
    scale = np.exp(lo + (hi - lo) * u[:, 2])
    return [
        crop_window(samples.points[i][k], crops, shift[j], scale[j])
        for j, (i, k) in enumerate(objects)
    ]


def _cut(samples: KeypointSamples, objects, windows) -> torch.Tensor:
    return crop_batch([cut_crop(samples.images[i], w) for (i, _), w in zip(objects, windows, strict=True)])  # fmt: skip


def train_crop_keypoints(
    config: CropTrainConfig,
    train: KeypointSamples,
    validation: KeypointSamples | None = None,
    resume: dict | None = None,
    on_epoch: Callable[[EpochReport, torch.nn.Module, torch.optim.Optimizer], None] | None = None,
    progress: bool = True,
    backbone: dict | None = None,
) -> CropKeypointNet:
    """Train the crop network on every labelled object of ``train`` (full-resolution
    samples); validate on ``validation`` after every ``validate_every`` epochs. ``resume``:
    {"model", "optimizer", "epoch"} to go on from; ``backbone``: the state the backbone
    starts from when not resuming (``build_crop_model``). Returns the model in eval mode."""
    objects = object_index(train)
    if not objects:
        raise ValueError("no labelled object to train on")
    device = configure_torch(config.threads, config.device)
    state = resume["model"] if resume else None
    model = build_crop_model(config, train.class_names, state, backbone)
    model = model.to(device)
    optimizer = make_optimizer(model, config)
    if resume and resume.get("optimizer"):
        load_optimizer_tensors(optimizer, resume["optimizer"])
    start = int(resume["epoch"]) if resume else 0
    flip = flip_class_indices(model.config)

    def batch_loss(idx: list[int], generator: torch.Generator) -> dict:
        chosen = [objects[j] for j in idx]
        windows = jittered_windows(train, chosen, config.crops, generator)
        crops = _cut(train, chosen, windows)
        if config.augment.enabled:
            crops = photometric(crops, config.augment, generator)
        target = torch.from_numpy(np.stack([
            w.to_crop(train.points[i][k]) for (i, k), w in zip(chosen, windows, strict=True)
        ])).float()  # fmt: skip
        classes = torch.as_tensor([int(train.classes[i][k]) for i, k in chosen])
        if config.mirror > 0:
            crops, target = mirrored_samples(crops, target, classes, flip, config.mirror, generator)
        logits = model.heatmap_logits(crops.to(device), classes)
        symmetry = [train.symmetry[i][k] for i, k in chosen]
        return crop_point_loss(logits, target.to(device), symmetry, model.config)

    def validate(report: EpochReport) -> None:
        report.validation = crop_validation(model, validation, config)

    run_epochs(
        config, model, optimizer, len(objects), batch_loss, start,
        validate if validation is not None and object_index(validation) else None,
        on_epoch, _describe if progress else None,
    )  # fmt: skip
    return model.eval()


def mirrored_samples(
    crops: torch.Tensor,
    target: torch.Tensor,
    classes: torch.Tensor,
    flip: set[int],
    chance: float,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 3, S, S) crops and (B, 9, 2) crop-pixel targets with each sample of a class in
    ``flip`` mirrored left to right with probability ``chance``: the crop flipped and its
    points mirrored and renamed (``mirror_crop_points``, its own inverse)."""
    draw = torch.rand(len(crops), generator=generator, dtype=torch.float64)
    chosen = (draw < chance) & torch.as_tensor([int(c) in flip for c in classes], dtype=torch.bool)
    if not chosen.any():
        return crops, target
    crops, target = crops.clone(), target.clone()
    crops[chosen] = crops[chosen].flip(-1)
    mirrored = mirror_crop_points(target[chosen].numpy(), crops.shape[-1])
    target[chosen] = torch.from_numpy(mirrored).to(target.dtype)
    return crops, target


def _describe(report: EpochReport) -> str:
    v = report.validation
    val = f"  val err {v['mean_px']:.1f} px (from {v['start_mean_px']:.1f}) acc5 {v['acc5_points']:.3f}" if v else ""  # fmt: skip
    if "refine_classes" in v:
        val = (f"  val err {v['mean_px']:.1f} px after the first stage, refining "
               f"{', '.join(v['refine_classes']) or 'no class'} (windows {v['window_mean_px']:.1f} "
               f"px from {v['start_mean_px']:.1f})")  # fmt: skip
    return f"epoch {report.epoch}: points {report.losses['points']:.2f} px, heatmap {report.losses['heatmap']:.2f} {report.images_per_second:.0f} crops/s{val}"  # fmt: skip


@torch.no_grad()
def refine_points(
    model: CropKeypointNet,
    images: list[np.ndarray],
    points: list[np.ndarray],
    classes: list[int],
    iterations: int | None = None,
    batch_size: int = 64,
) -> list[np.ndarray]:
    """Each object's (9, 2) frame points refined in its crop: the window around its points,
    the network's points back in frame pixels, ``iterations`` times (None: the model's);
    the last pass averages the points of the model's ``test_windows`` windows
    (``keypoint_crops.averaged_window_offsets``), and for the classes of its
    ``flip_classes`` those of the same windows mirrored (``mirror_crop_points``), each
    aligned to the centred window's corner order. ``images[j]`` is object j's
    full-resolution frame (H, W, 3) uint8."""
    model.eval()
    config = model.config
    passes = config.iterations if iterations is None else iterations
    current = [np.asarray(p, np.float64) for p in points]
    flip = flip_class_indices(config)
    for k in range(passes):
        last = k == passes - 1
        offsets = averaged_window_offsets(config) if last else np.zeros((1, 2))
        per_window = [_refine_once(model, images, current, classes, shift, batch_size)
                      for shift in offsets]  # fmt: skip
        mirrored = [j for j in range(len(current)) if last and int(classes[j]) in flip]
        extra: dict[int, list[np.ndarray]] = {j: [] for j in mirrored}
        for shift in offsets if mirrored else ():
            found = _refine_once(model, [images[j] for j in mirrored], [current[j] for j in mirrored],
                                 [classes[j] for j in mirrored], shift, batch_size, mirror=True)  # fmt: skip
            for j, p in zip(mirrored, found, strict=True):
                extra[j].append(p)
        current = [
            np.mean([first] + [align_to(first, other) for other in
                               [w[j] for w in per_window[1:]] + extra.get(j, [])], axis=0)
            for j, first in enumerate(per_window[0])
        ]  # fmt: skip
    return current


def _refine_once(
    model, images, current, classes, shift, batch_size: int, mirror: bool = False
) -> list[np.ndarray]:
    """One pass: each object's window around its points moved by ``shift`` (fractions of
    the extent), read mirrored left to right with ``mirror``, the network's points back in
    frame pixels."""
    device = next(model.parameters()).device
    refined = []
    for start in range(0, len(current), batch_size):
        chunk = range(start, min(start + batch_size, len(current)))
        windows = [crop_window(current[j], model.config, shift) for j in chunk]
        crops = crop_batch([cut_crop(images[j], w) for j, w in zip(chunk, windows, strict=True)])
        if mirror:
            crops = crops.flip(-1)
        cls = torch.as_tensor([int(classes[j]) for j in chunk])
        out = model(crops.to(device), cls).cpu().double().numpy()
        if mirror:
            out = mirror_crop_points(out, model.config.crop_size)
        refined += [w.to_frame(p) for w, p in zip(windows, out, strict=True)]
    return refined


def refine_keypoints(
    model: CropKeypointNet, images: list[np.ndarray], predictions: list[list[dict]],
    iterations: int | None = None, classes=None,
) -> list[list[dict]]:  # fmt: skip
    """A first stage's predictions per frame (dicts of class, score, points (9, 2) frame
    pixels) with their points refined in their crops, only those of ``classes`` (class
    indices; None: all); the first stage's points are kept as ``first_points``.
    ``images``: the full-resolution frames."""
    chosen = lambda d: classes is None or int(d["class"]) in classes  # noqa: E731
    flat = [(i, d) for i, found in enumerate(predictions) for d in found if chosen(d)]
    refined = iter(refine_points(
        model, [images[i] for i, _ in flat], [d["points"] for _, d in flat],
        [d["class"] for _, d in flat], iterations,
    ))  # fmt: skip
    return [
        [{**d, "points": next(refined) if chosen(d) else d["points"], "first_points": d["points"]}
         for d in found]
        for found in predictions
    ]  # fmt: skip


def two_stage_validation(
    model: CropKeypointNet, samples: KeypointSamples, config: CropTrainConfig
) -> dict:
    """The first stage's predictions on the validation frames (``samples.first_stage``) as
    they are and refined in their crops, matched to the labels (centres within
    ``config.match_px``): ``per_class`` {name: first_stage_px, refined_px (mean 9-point
    errors), first_stage_point_px, refined_point_px (each point's mean error, 9 values,
    from which the box fit's weights come), n_objects matched}, ``refine_classes`` (the
    names whose mean error the crop stage lowers) and ``point_error_summary`` of the two
    stages together, each class taking its better stage (what the localisation then
    does)."""
    refined = refine_keypoints(model, samples.images, samples.first_stage)
    first: dict[int, list] = {}
    second: dict[int, list] = {}
    n_objects = 0
    for i, (found, better) in enumerate(zip(samples.first_stage, refined, strict=True)):
        truth, classes = samples.points[i], samples.classes[i]
        n_objects += len(truth)
        for t, f in match_objects(found, truth, classes, config.match_px):
            c, symmetry = int(classes[t]), samples.symmetry[i][t]
            first.setdefault(c, []).append(symmetric_point_distances(found[f]["points"], truth[t], symmetry))  # fmt: skip
            second.setdefault(c, []).append(symmetric_point_distances(better[f]["points"], truth[t], symmetry))  # fmt: skip
    first_mean = {c: float(np.mean(first[c])) for c in first}
    refined_mean = {c: float(np.mean(second[c])) for c in second}
    chosen = sorted(c for c in first if refined_mean[c] < first_mean[c])
    errors = np.asarray([np.mean(e) for c in first for e in (second[c] if c in chosen else first[c])])  # fmt: skip
    per_class = {
        samples.class_names[c]: {
            "first_stage_px": first_mean[c], "refined_px": refined_mean[c], "n_objects": len(first[c]),
            "first_stage_point_px": np.mean(first[c], axis=0).tolist(),
            "refined_point_px": np.mean(second[c], axis=0).tolist(),
        }
        for c in sorted(first)
    }  # fmt: skip
    return {**point_error_summary(errors, n_objects), "per_class": per_class,
            "refine_classes": [samples.class_names[c] for c in chosen]}  # fmt: skip


def crop_validation(
    model: CropKeypointNet, samples: KeypointSamples, config: CropTrainConfig
) -> dict[str, float]:
    """The crop stage on every validation object from a fixed jittered window (seeded by
    ``config.seed``): acc5_points, mean_px and p90_px of the refined 9 points (frame
    pixels, closest equivalent corner order), start_mean_px of the window's own points,
    found (1: every object is refined) and n_objects."""
    objects = object_index(samples)
    generator = torch.Generator().manual_seed(config.seed + 7919)
    windows = jittered_windows(samples, objects, config.crops, generator)
    # The jittered window's own points: the labels moved as the window moved, so the
    # start's error is what a first stage that misplaced the window by as much would make.
    starts = []
    for (i, k), w in zip(objects, windows, strict=True):
        centred = crop_window(samples.points[i][k], config.crops)
        starts.append(w.to_frame(centred.to_crop(samples.points[i][k])))
    refined = refine_points(
        model, [samples.images[i] for i, _ in objects], starts,
        [int(samples.classes[i][k]) for i, k in objects],
    )  # fmt: skip
    errors, start_errors = [], []
    for (i, k), p, s in zip(objects, refined, starts, strict=True):
        truth, symmetry = samples.points[i][k], samples.symmetry[i][k]
        errors.append(symmetric_point_error(p, truth, symmetry))
        start_errors.append(symmetric_point_error(s, truth, symmetry))
    summary = point_error_summary(np.asarray(errors), len(errors))
    summary["start_mean_px"] = float(np.mean(start_errors)) if len(errors) else float("nan")
    if samples.first_stage is None:
        return summary
    windows = {f"window_{k}": summary[k] for k in ("acc5_points", "mean_px", "p90_px")}
    return {**two_stage_validation(model, samples, config), **windows,
            "start_mean_px": summary["start_mean_px"]}  # fmt: skip
