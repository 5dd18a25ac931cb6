"""Where a workflow's 2D detections come from, one definition for the back-projection, the
worksite and mono3d (``DetectionSource``), and the one function that turns a source into
the detections table of a scene (``detections_for``).

    source = DetectionSource(oracle="default")                   # from the scene's truth
    source = DetectionSource(results=Path("det.json"))           # a COCO results file
    source = DetectionSource(model=Path("models/reef"), threads=1)
    detections = detections_for(scene, source, truth_2d)         # DETECTION_COLUMNS
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from workbench.dataio.coco import detections_from_results, read_coco_results
from workbench.detect.oracle import NoisyOracle
from workbench.pipelines.detection import detect_in_batches, detect_scene, load_detector
from workbench.pipelines.progress import Progress, progress_or_quiet
from workbench.structs import Scene

ORACLE_PRESETS = ("perfect", "default", "hard")
DEVICES = ("cpu", "cuda")


@dataclass(frozen=True)
class DetectionSource:
    """Exactly one of: a noisy-oracle preset (``oracle``: detections made from the scene's
    truth boxes, ``detect.oracle``), a COCO results file (``results``, category ids 1..K =
    the scene's classes), or a trained detector's folder (``model``, run on ``device`` with
    ``threads`` CPU threads, keeping scores of at least ``score_threshold``; None: the
    model's own)."""

    oracle: str | None = None
    results: Path | None = None
    model: Path | None = None
    device: str = "cpu"
    threads: int = 2
    score_threshold: float | None = None

    def __post_init__(self) -> None:
        given = [name for name in ("oracle", "results", "model") if getattr(self, name)]
        if len(given) != 1:
            raise ValueError(
                f"a detection source is one of an oracle preset, a results file or a model, "
                f"got {given or 'none'}"
            )
        if self.oracle is not None and self.oracle not in ORACLE_PRESETS:
            raise ValueError(f"oracle preset must be one of {ORACLE_PRESETS}, got {self.oracle!r}")
        if self.device not in DEVICES:
            raise ValueError(f"device must be one of {DEVICES}, got {self.device!r}")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")

    @property
    def inputs(self) -> list[Path]:
        """The files the source reads (none for the oracle): inputs an output may not touch."""
        return [Path(p) for p in (self.results, self.model) if p]

    def describe(self) -> str:
        """ "oracle:PRESET", or the results file or model folder (summaries name it)."""
        return f"oracle:{self.oracle}" if self.oracle else str(self.results or self.model)


def detections_for(
    scene: Scene,
    source: DetectionSource,
    truth_2d: pd.DataFrame | None = None,
    *,
    executor=None,
    frames_per_task: int = 64,
    progress: Progress | None = None,
) -> pd.DataFrame:
    """The detections table (``detection_table.DETECTION_COLUMNS``) of ``scene`` from
    ``source``: the oracle's from ``truth_2d`` (frame_id, object_id, class, x1, y1, x2, y2;
    ValueError when None: the scene has no truth), the results file's, or the model's (in
    this process, or on ``executor`` in tasks of ``frames_per_task`` frames)."""
    progress = progress_or_quiet(progress)
    if source.oracle:
        if truth_2d is None:
            raise ValueError(f"{scene.root}: the oracle needs truth boxes and instance masks")
        return NoisyOracle(source.oracle)(scene, truth_2d)
    if source.results:
        results = read_coco_results(source.results)
        return detections_from_results(results, scene.classes, source.results)
    with progress.step(f"detecting with {source.model}"):
        # Loaded here also for the executor's tasks (each loads its own): a bad model folder
        # is refused before any task starts.
        detector = load_detector(source.model, source.device, source.threads, source.score_threshold)  # fmt: skip
        if executor is None:
            return detect_scene(scene, detector, progress=progress.bars)
        return detect_in_batches(
            scene, source.model, executor, frames_per_task, source.device, source.threads,
            source.score_threshold, progress=progress.bars,
        )  # fmt: skip
