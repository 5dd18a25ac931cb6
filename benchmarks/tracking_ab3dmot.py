"""The workbench tracker side by side with the real AB3DMOT (Weng et al. 2020) on identical
detections: KITTI tracking 0001's labelled 3D boxes per class, noise-free and with the
seeded noise levels of ``evaluate.mot`` (jitter, dropouts, false positives), both trackers
in this process, scored alike by motmetrics (CLEAR MOT and IDF1 at 3D IoU >= 0.25, as
AB3DMOT's KITTI evaluation), with frames/s of each tracker alone.

    python benchmarks/tracking_ab3dmot.py --kitti DIR --ab3dmot CLONE

DIR holds ``label_02/0001.txt``; CLONE is a checkout of github.com/xinshuoweng/AB3DMOT
(its KITTI parameters: per class GIoU thresholds, min hits and max age, for PointRCNN
detections). AB3DMOT imports three modules of its author's general toolbox (logging, file
reading and colours for its pictures), which are not on PyPI; they are given here as
stand-ins (logging silent, colours black, the rest raising if ever called), since tracking with pictures
off uses none of them; and its small numba-jitted rotation helpers, which today's numba no
longer compiles, run as the Python functions they wrap. Without CLONE the benchmark
says so and exits 0.

The workbench rows: the ``kitti`` preset (GIoU association, matched tracks reported) and the
same with one coasting frame reported (``coasting_frames=1``), since AB3DMOT reports a
track's predicted box until it drops it; and the preset with one-frame gaps filled
(``track_boxes(..., fill_gaps=1)``), a tracker that reports one frame late, which AB3DMOT
does not; and one coasting frame reported only while the predicted box is inside camera 2's
view (``track_boxes(..., coasting_view=camera_view(camera))``, from ``calib/0001.txt`` and
the image size of ``image_02/0001``), which drops the coasting boxes of tracks that left
the image (they will not be matched again) and keeps those of dropouts. The workbench's frames/s are those of its compiled whole-sequence loop
(``fuse.sequence``, what ``track_boxes`` runs) and, for the ``kitti`` row, also of the
stepwise ``Tracker.step`` (the online interface): the same tracks either way. "whole call" is
``track_boxes`` from the box table to the reported tracks (the table read, the loop, the
output table and its rules); AB3DMOT's frames/s, like the loop's, leave its inputs out.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import types
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.dataio.kitti import (
    RECT_FROM_UPRIGHT,
    camera_from_projection,
    read_calib,
    read_tracking_labels,
    upright_tracking_table,
)
from workbench.evaluate.mot import NOISE_LEVELS, iou_distance_frames, noisy_detections
from workbench.fuse.tracker import PRESETS
from workbench.pipelines.tracking import camera_view, track_boxes

METRICS = ["mota", "idf1", "num_switches", "num_false_positives", "num_misses"]


def load_ab3dmot(clone: Path):
    """AB3DMOT's tracker class from a checkout, with no-op stand-ins for its toolbox."""

    def unused(*args, **kwargs):
        raise RuntimeError("a stand-in of AB3DMOT's toolbox was called: it is not for tracking")

    stand_ins = {
        "xinshuo_miscellaneous": {"print_log": lambda *args, **kwargs: None, "merge_listoflist": unused},
        "xinshuo_io": {name: unused for name in ("mkdir_if_missing", "fileparts", "load_txt_file", "save_txt_file", "is_path_exists", "load_list_from_folder")},
        "xinshuo_visualization": {"random_colors": lambda n, *args, **kwargs: [(0.0, 0.0, 0.0)] * n},
    }  # fmt: skip
    for name, functions in stand_ins.items():
        if name not in sys.modules:
            module = types.ModuleType(name)
            module.__dict__.update(functions)
            sys.modules[name] = module
    sys.path.insert(0, str(clone))
    import AB3DMOT_libs.box
    import AB3DMOT_libs.kitti_oxts
    from AB3DMOT_libs.model import AB3DMOT

    # Its rotation helpers are numba-jitted on lists that mix ints and floats, which numba
    # >= 0.5x no longer compiles; they run as the plain Python functions they wrap.
    for module in (AB3DMOT_libs.kitti_oxts, AB3DMOT_libs.box):
        for name, value in list(vars(module).items()):
            if hasattr(value, "py_func"):
                setattr(module, name, value.py_func)
    return AB3DMOT


def to_kitti_camera(table: pd.DataFrame) -> np.ndarray:
    """Upright z-up boxes (``upright_tracking_table``'s frame) as AB3DMOT's detections:
    (N, 7) [h, w, l, x, y, z, rotation_y] in KITTI's camera frame, y the bottom centre."""
    return np.column_stack([
        table["sz"], table["sy"], table["sx"],
        table["cx"], -table["cz"] + table["sz"] / 2, table["cy"], -table["yaw"],
    ]).astype(float)  # fmt: skip


def from_kitti_camera(frame_id: int, boxes: np.ndarray, name: str) -> pd.DataFrame:
    """AB3DMOT's output rows (h, w, l, x, y, z, theta, id, ...) as an upright box table."""
    return pd.DataFrame({
        "frame_id": np.full(len(boxes), frame_id, np.int64),
        "track_id": boxes[:, 7].astype(np.int64),
        "class": np.full(len(boxes), name, dtype=object),
        "cx": boxes[:, 3], "cy": boxes[:, 5], "cz": -(boxes[:, 4] - boxes[:, 0] / 2),
        "sx": boxes[:, 2], "sy": boxes[:, 1], "sz": boxes[:, 0], "yaw": -boxes[:, 6],
    })  # fmt: skip


def run_ab3dmot(AB3DMOT, detections: pd.DataFrame, name: str, frames: list[int]):
    """AB3DMOT over the frames; its output table and the seconds spent in ``track``."""
    config = types.SimpleNamespace(vis=False, ego_com=False, affi_pro=False, dataset="KITTI", det_name="pointrcnn")  # fmt: skip
    tracker = AB3DMOT(config, name)
    by_frame = dict(list(detections.groupby("frame_id")))
    inputs = {}
    for f in frames:
        rows = by_frame.get(f, detections.iloc[:0])
        inputs[f] = {"dets": to_kitti_camera(rows), "info": np.zeros((len(rows), 1))}
    out, seconds = [], 0.0
    for f in frames:
        started = time.perf_counter()
        results, _ = tracker.track(inputs[f], f, "0001")
        seconds += time.perf_counter() - started
        out.append(from_kitti_camera(f, results[0], name))
    return pd.concat(out, ignore_index=True), seconds


def kitti_camera_view(folder: Path):
    """The ``coasting_view`` of KITTI 0001's camera 2: its projection from the calibration,
    its image size from a frame, in the upright tables' frame."""
    import cv2

    height, width = cv2.imread(str(folder / "image_02" / "0001" / "000010.png")).shape[:2]
    camera = camera_from_projection(read_calib(folder / "calib" / "0001.txt")["P2"], width, height)
    return camera_view(camera, RECT_FROM_UPRIGHT)


def score(truth: pd.DataFrame, output: pd.DataFrame) -> pd.Series:
    import motmetrics as mm

    accumulator = mm.MOTAccumulator(auto_id=True)
    for _, g, h, d in iou_distance_frames(truth, output):
        accumulator.update(g.tolist(), h.tolist(), d)
    return mm.metrics.create().compute(accumulator, metrics=METRICS, name="x").iloc[0]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kitti", type=Path, required=True, help="KITTI tracking folder (label_02/0001.txt)")  # fmt: skip
    parser.add_argument("--ab3dmot", type=Path, default=os.environ.get("AB3DMOT_DIR"), help="a checkout of AB3DMOT (or $AB3DMOT_DIR)")  # fmt: skip
    parser.add_argument("--classes", nargs="+", default=["Car", "Pedestrian"])
    parser.add_argument("--repeat", type=int, default=3, help="runs per tracker for its speed (the fastest counts)")  # fmt: skip
    parser.add_argument("--noise", nargs="+", default=["none", "low", "medium"], choices=list(NOISE_LEVELS))  # fmt: skip
    args = parser.parse_args(argv)
    if args.ab3dmot is None or not (Path(args.ab3dmot) / "AB3DMOT_libs" / "model.py").is_file():
        print(f"skipped: no AB3DMOT checkout at {args.ab3dmot} (give --ab3dmot or AB3DMOT_DIR)")
        return 0
    AB3DMOT = load_ab3dmot(Path(args.ab3dmot))
    view = kitti_camera_view(args.kitti)
    table = upright_tracking_table(read_tracking_labels(args.kitti / "label_02" / "0001.txt"))
    frames = list(range(int(table["frame_id"].max()) + 1))
    ours = {"kitti": PRESETS["kitti"], "kitti, 1 coasting frame": replace(PRESETS["kitti"], coasting_frames=1)}  # fmt: skip
    print("| class, noise | tracker | MOTA | IDF1 | ID switches | false positives | misses | frames/s | x AB3DMOT | whole call frames/s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.classes:
        truth = table[table["class"] == name]
        for level in args.noise:
            detections = noisy_detections(truth, NOISE_LEVELS[level], seed=0)
            rows = []
            # Each tracker runs --repeat times on a machine whose speed varies: its fastest.
            runs = [run_ab3dmot(AB3DMOT, detections, name, frames) for _ in range(args.repeat)]
            rows.append(("AB3DMOT", score(truth, runs[0][0]), len(frames) / min(r[1] for r in runs), float("nan")))  # fmt: skip
            variants = [(f"`{label}`", config, 0) for label, config in ours.items()]
            variants.append(("`kitti`, gaps of 1 filled (1 frame of latency)", PRESETS["kitti"], 1))
            variants.append(("`kitti`, 1 coasting frame inside the camera's view", ours["kitti, 1 coasting frame"], 0, "auto", view))  # fmt: skip
            variants.append(
                ("`kitti`, stepwise (`Tracker.step`)", PRESETS["kitti"], 0, "stepwise", None)
            )
            for label, config, fill, *options in variants:
                engine, coasting_view = options or ("auto", None)
                results, whole = [], float("inf")
                for _ in range(args.repeat):
                    started = time.perf_counter()
                    results.append(track_boxes(detections, config, 10.0, frames, fill_gaps=fill, engine=engine, coasting_view=coasting_view))  # fmt: skip
                    whole = min(whole, time.perf_counter() - started)
                fps = max(r.frames_per_second for r in results)
                rows.append((f"workbench {label}", score(truth, results[0].output), fps, len(frames) / whole))  # fmt: skip
            for tracker, m, fps, whole_fps in rows:
                print(f"| {name}, {level} | {tracker} | {m.mota:.3f} | {m.idf1:.3f} | {int(m.num_switches)} | "
                      f"{int(m.num_false_positives)} | {int(m.num_misses)} | {fps:.0f} | {fps / rows[0][2]:.1f} | "
                      f"{whole_fps:.0f} |".replace("| nan |", "| - |"))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
