"""Recording detector training and detector runs.

Training (timeline ``epoch``): /train/loss/<term> and /validation/<metric> scalars, and for a
few validation frames the image with the truth boxes (blue) and the epoch's predictions
(orange) under /validation/samples/<k>.

A detector run on a scene (timeline ``frame``): the camera image with detections coloured by
outcome at IoU 0.5 (true positive bluish green, false positive vermillion) and missed truth
boxes (reddish purple), next to the per-class AP table logged as text (Okabe-Ito colours,
``viz.common``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.viz.common import (
    DROPPED,
    KEPT,
    MISSED,
    PREDICTED,
    TRUTH,
    _rr,
    describe_frames,
    frame_time_panel,
    legend,
    log_about,
    log_images,
    new_recording,
)

TRUE_POSITIVE, FALSE_POSITIVE = KEPT, DROPPED


def _boxes(rec, entity: str, boxes, labels, color) -> None:
    rr = _rr()
    rec.log(
        entity,
        rr.Boxes2D(
            array=np.asarray(boxes, np.float64).reshape(-1, 4),
            array_format=rr.Box2DFormat.XYXY,
            labels=labels,
            colors=color,
        ),
    )


def training_blueprint(n_samples: int):
    """Loss and validation curves over the epochs beside the sample frames."""
    import rerun.blueprint as rrb  # heavy: loaded on first use, so importing this module stays cheap

    samples = [
        rrb.Spatial2DView(origin=f"/validation/samples/{k}", name=f"sample {k}")
        for k in range(n_samples)
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/train/loss", name="training loss"),
                rrb.TimeSeriesView(origin="/validation/AP", name="validation AP"),
            ),
            rrb.Grid(*samples) if samples else rrb.TextDocumentView(origin="/notes"),
            column_shares=[2, 3],
        ),
        collapse_panels=True,
    )


class TrainingRecorder:
    """Logs each epoch of a training run to an .rrd file.

    ``samples``: up to a few (image (H, W, 3) uint8, truth boxes (N, 4), truth labels) of
    validation frames, shown with each epoch's predictions; ``metrics``: the group the
    validation scalars are logged under (validation/AP/... for the detector).
    """

    def __init__(
        self,
        path: Path,
        samples: list[tuple[np.ndarray, np.ndarray, list[str]]],
        metrics: str = "AP",
    ):
        self.samples, self.metrics = samples, metrics
        self.rec = new_recording("workbench_training", path, training_blueprint(len(samples)))
        rr = _rr()
        for k, (image, truth, labels) in enumerate(samples):
            entity = f"validation/samples/{k}"
            self.rec.log(f"{entity}/image", rr.Image(image), static=True)
            _boxes(self.rec, f"{entity}/truth", truth, labels, TRUTH)

    def log_epoch(self, epoch: int, losses: dict, validation: dict, predictions=()) -> None:
        """Scalars of one epoch (a validation's per-class tables and class lists, as the
        crop stage's after its first stage, are the manifest's, not curves) and, per sample,
        (boxes (K, 4), labels) predicted."""
        rr = _rr()
        self.rec.set_time("epoch", sequence=epoch)
        for name, value in losses.items():
            self.rec.log(f"train/loss/{name}", rr.Scalars(float(value)))
        for name, value in validation.items():
            if isinstance(value, int | float):
                self.rec.log(f"validation/{self.metrics}/{name}", rr.Scalars(float(value)))
        for k, (boxes, labels) in enumerate(predictions):
            _boxes(self.rec, f"validation/samples/{k}/predicted", boxes, labels, PREDICTED)

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def markdown_table(table) -> str:
    """A DataFrame as a Markdown table (pandas' to_markdown needs tabulate)."""
    lines = ["| " + " | ".join(map(str, table.columns)) + " |", "|" + " --- |" * len(table.columns)]
    lines += ["| " + " | ".join(map(str, row)) + " |" for row in table.itertuples(index=False)]
    return "\n".join(lines)


def detections_blueprint():
    """A detector run: the camera with its boxes beside the AP table and the recording's note."""
    import rerun.blueprint as rrb  # heavy: loaded on first use, so importing this module stays cheap

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/camera", name="detections"),
            rrb.Vertical(
                rrb.TextDocumentView(origin="/ap", name="AP per class"),
                rrb.TextDocumentView(origin="/about", name="about"),
            ),
            column_shares=[3, 1],
        ),
        frame_time_panel(),
        collapse_panels=True,
    )


def log_detections(rec, scene, detections, truth, images=None, per_class=None) -> str:
    """Log a detector run on ``scene`` into ``rec``: per frame the image (``images(frame)``
    media), the detections coloured by outcome (``detections["outcome"]`` from
    ``evaluate.boxes2d.match_detections``; orange without) and missed truth boxes
    (``truth["found"] == False``); ``per_class`` (a DataFrame) as a text table; an "about"
    note. Returns which frames were recorded."""
    rr = _rr()
    rec.send_blueprint(detections_blueprint())
    # Invalid frames are skipped below, as in every stage's recording; "frames recorded"
    # counts the scene's frames, not the detections' (which would read "the first N").
    frames = scene.frames
    recorded = describe_frames(len(frames), len(scene.frames))
    log_about(rec, f"Detections on {scene.name}", [
        f"frames recorded: {recorded}", f"{len(detections)} detections",
        legend(("true positives", TRUE_POSITIVE), ("false positives", FALSE_POSITIVE),
               ("detections without a match", PREDICTED), ("missed truth", MISSED)),
    ])  # fmt: skip
    if per_class is not None:
        text = markdown_table(per_class.round(3))
        rec.log("ap", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
    dets_by_frame = dict(tuple(detections.groupby("frame_id")))
    truth_by_frame = dict(tuple(truth.groupby("frame_id"))) if truth is not None else {}
    for frame in frames:
        if not frame.valid:
            continue
        rec.set_time("frame", sequence=frame.frame_id)
        if images is not None:
            media = images(frame)
            log_images(rec, "camera", rgb_encoded=media.get("rgb_encoded"))
        dets = dets_by_frame.get(frame.frame_id)
        if dets is not None and len(dets):
            colors = (
                [TRUE_POSITIVE if o == "true_positive" else FALSE_POSITIVE for o in dets["outcome"]]
                if "outcome" in dets
                else PREDICTED
            )
            labels = [f"{c} {s:.2f}" for c, s in zip(dets["class"], dets["score"], strict=True)]
            _boxes(rec, "camera/detections", dets[["x1", "y1", "x2", "y2"]], labels, colors)
        else:
            rec.log("camera/detections", rr.Clear(recursive=False))
        gt = truth_by_frame.get(frame.frame_id)
        missed = gt[~gt["found"]] if gt is not None and "found" in gt else None
        if missed is not None and len(missed):
            _boxes(rec, "camera/missed", missed[["x1", "y1", "x2", "y2"]],
                   [f"missed {c}" for c in missed["class"]], MISSED)  # fmt: skip
        else:
            rec.log("camera/missed", rr.Clear(recursive=False))
    return recorded


def record_detections(scene, detections, truth, path, images=None, per_class=None) -> Path:
    """``log_detections`` into an .rrd file (complete once this returns)."""
    rec = new_recording("workbench_detections", path, detections_blueprint())
    try:
        log_detections(rec, scene, detections, truth, images, per_class)
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)
