"""The worksite tracker on a real sequence: KITTI tracking 0001's labelled 3D boxes fed as
detections, noise-free and with seeded noise at three levels, scored by motmetrics (CLEAR
MOT and IDF1 on 3D IoU >= 0.25, as AB3DMOT's KITTI evaluation).

Cost: about 12 s on one test worker."""

import math

import numpy as np
import pytest

from workbench.boxes import iou_3d_matrix
from workbench.dataio.kitti import boxes_from_labels, read_tracking_labels, upright_tracking_table
from workbench.evaluate.mot import NOISE_LEVELS, iou_distance_frames, noisy_detections
from workbench.fuse.tracker import PRESETS
from workbench.pipelines.tracking import track_boxes
from workbench.structs import Box3D

mm = pytest.importorskip("motmetrics")


@pytest.fixture(scope="module")
def truth(shared_data):
    labels = read_tracking_labels(shared_data / "kitti_tracking" / "label_02" / "0001.txt")
    return labels, upright_tracking_table(labels)


def test_upright_boxes_are_the_camera_boxes_turned_to_z_up(truth):
    labels, table = truth
    camera_boxes = boxes_from_labels(labels)
    up_from_cam = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1.0]])
    for k in range(0, len(table), 97):
        turned = camera_boxes[k].transformed(up_from_cam)
        r = table.iloc[k]
        c, s = math.cos(r.yaw), math.sin(r.yaw)
        up = Box3D([r.cx, r.cy, r.cz], [r.sx, r.sy, r.sz], [[c, -s, 0], [s, c, 0], [0, 0, 1]])
        assert iou_3d_matrix([turned], [up])[0, 0] == pytest.approx(1.0, abs=1e-9)


def _score(table, result, name):
    acc = mm.MOTAccumulator(auto_id=True)
    for _, gt_ids, hyp_ids, distances in iou_distance_frames(table, result.output):
        acc.update(gt_ids.tolist(), hyp_ids.tolist(), distances)
    metrics = ["mota", "motp", "idf1", "num_switches", "num_false_positives", "num_misses"]
    return mm.metrics.create().compute(acc, metrics=metrics, name=name).iloc[0], acc


def test_tracker_on_kitti_0001_with_noise_levels(truth):
    _, table = truth
    frames = list(range(int(table["frame_id"].max()) + 1))
    scores = {}
    for level, noise in NOISE_LEVELS.items():
        detections = noisy_detections(table, noise, seed=0)
        result = track_boxes(detections, PRESETS["kitti"], fps=10.0, frames=frames)
        scores[level], acc = _score(table, result, level)
        if level == "none":
            clean_events = acc.mot_events.reset_index()
    clean = scores["none"]
    # Labels as detections: no identity is lost and nothing is invented (a false positive
    # is the box of a track that matches its object elsewhere, reported beside it as it
    # turns hard: the car crossing the view at 2.5 m a frame).
    assert clean["num_switches"] == 0
    matched = set(clean_events.loc[clean_events["Type"] == "MATCH", "HId"])
    assert set(clean_events.loc[clean_events["Type"] == "FP", "HId"]) <= matched
    # A track is reported once 3 detections confirm it, so each truth track's first two
    # frames are misses: exactly one miss per track at its first and at its second frame.
    # The pedestrians have no other (their boxes, seen from the moving car, rarely overlap
    # from one frame to the next: GIoU association and the young tracks' gate keep them).
    rank = table.assign(rank=table.groupby("track_id").cumcount())
    misses = clean_events[clean_events["Type"] == "MISS"].merge(
        rank, left_on=["FrameId", "OId"], right_on=["frame_id", "track_id"]
    )
    n_tracks = table["track_id"].nunique()
    assert (misses["rank"] == 0).sum() == n_tracks and (misses["rank"] == 1).sum() == n_tracks
    # Every other miss is such a lagging box's object, in the frame of its false positive.
    n_misses = (clean_events["Type"] == "MISS").sum()
    assert n_misses == 2 * n_tracks + clean["num_false_positives"]
    pedestrians = table.loc[table["class"] == "Pedestrian", "track_id"].unique()
    assert len(pedestrians) and (misses["track_id"].isin(pedestrians)).sum() == 2 * len(pedestrians)
    for metric in ("mota", "idf1"):
        values = [scores[k][metric] for k in ("none", "low", "medium", "high")]
        assert values == sorted(values, reverse=True)  # more noise, worse tracking
    assert scores["high"]["num_switches"] > scores["low"]["num_switches"]


def test_coasting_inside_the_cameras_view(truth, shared_data):
    """One coasting frame reported everywhere fills dropouts and adds a false positive past
    each track's end; reported only inside camera 2's view, it keeps the fills (the same
    misses) and drops the ends that left the image."""
    from dataclasses import replace

    import cv2

    from workbench.dataio.kitti import RECT_FROM_UPRIGHT, camera_from_projection, read_calib
    from workbench.pipelines.tracking import camera_view

    _, table = truth
    folder = shared_data / "kitti_tracking"
    height, width = cv2.imread(str(folder / "image_02" / "0001" / "000010.png")).shape[:2]
    camera = camera_from_projection(read_calib(folder / "calib" / "0001.txt")["P2"], width, height)
    view = camera_view(camera, RECT_FROM_UPRIGHT)
    assert view(table).mean() > 0.99  # the labelled boxes are in the image
    cars = table[table["class"] == "Car"]
    frames = list(range(int(table["frame_id"].max()) + 1))
    config = replace(PRESETS["kitti"], coasting_frames=1)
    for level in ("low", "medium"):
        detections = noisy_detections(cars, NOISE_LEVELS[level], seed=0)
        everywhere, _ = _score(
            cars, track_boxes(detections, config, fps=10.0, frames=frames), level
        )
        in_view, _ = _score(cars, track_boxes(detections, config, fps=10.0, frames=frames, coasting_view=view), level)  # fmt: skip
        assert in_view["num_misses"] == everywhere["num_misses"]
        assert in_view["num_false_positives"] < 0.7 * everywhere["num_false_positives"]
        assert in_view["mota"] > everywhere["mota"]
