"""Monocular translation and fusion speed: the workbench's batched correspondence-constraint
solver (``lift.monocular``: one pseudo-inverse per object, all 256 configurations in one
product) against the Deep3DBox implementations' way (a Python loop over the objects and
their configurations, ``np.linalg.lstsq`` per configuration, the lowest reprojection error
kept), and the batched thesis filter (``fuse.camera_lidar``) against one filterpy filter per
track; both in this process on the same inputs. The fusion is timed on arrays
(``FusionFilter.step_arrays``) and through the table interface (``step``: pandas in and
out, about a millisecond a frame).

    python benchmarks/bench_mono3d.py [--objects 10 100 1000] [--tracks 10 100 1000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd

from workbench.fuse import camera_lidar as cl
from workbench.lift import monocular as mono

K = np.array([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]])
P = np.hstack([K, np.zeros((3, 1))])


def objects(n: int, rng):
    hwl = np.c_[rng.uniform(1.4, 1.8, n), rng.uniform(1.5, 1.9, n), rng.uniform(3.5, 4.8, n)]
    loc = np.c_[rng.uniform(-8, 8, n), rng.uniform(1.4, 1.8, n), rng.uniform(8, 40, n)]
    ry = rng.uniform(-np.pi, np.pi, n)
    corners = mono.box_corners(hwl, ry) + loc[:, None]
    h = corners @ P[:, :3].T
    uv = h[..., :2] / h[..., 2:]
    boxes = np.concatenate([uv.min(1), uv.max(1)], axis=1) + rng.normal(0, 1.0, (n, 4))
    return boxes, hwl, ry


def per_object_loop(boxes, hwl, ry, table):
    """Deep3DBox's way: every object, every configuration, lstsq, reproject, keep the best."""
    out = np.zeros((len(boxes), 3))
    corners_all = mono.box_corners(hwl, ry)
    for n in range(len(boxes)):
        best, best_err = None, np.inf
        corners = corners_all[n]
        for configuration in table:
            A, b = [], []
            for r, (corner, side) in enumerate(zip(configuration, boxes[n], strict=True)):
                i = mono.SIDE_ROW[r]
                X = corners[corner]
                A.append(P[i, :3] - side * P[2, :3])
                b.append(side * (P[2, :3] @ X + P[2, 3]) - (P[i, :3] @ X + P[i, 3]))
            T = np.linalg.lstsq(np.array(A), np.array(b), rcond=None)[0]
            h = (corners + T) @ P[:, :3].T + P[:, 3]
            if h[:, 2].min() <= 0.5:
                continue
            uv = h[:, :2] / h[:, 2:]
            err = np.sum((np.r_[uv.min(0), uv.max(0)] - boxes[n]) ** 2)
            if err < best_err:
                best, best_err = T, err
        out[n] = best
    return out


def time_best(fn, repeat: int = 3) -> float:
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def bench_translation(sizes):
    rng = np.random.default_rng(0)
    table = mono.configuration_table(256)
    rows = []
    for n in sizes:
        boxes, hwl, ry = objects(n, rng)
        batched = time_best(lambda: mono.kitti_translation(boxes, hwl, ry, P))  # noqa: B023
        m = min(n, 20)  # the loop is slow: timed on a subset, scaled per object
        loop = time_best(lambda: per_object_loop(boxes[:m], hwl[:m], ry[:m], table), 1) * n / m  # noqa: B023
        same = np.allclose(mono.kitti_translation(boxes[:m], hwl[:m], ry[:m], P), per_object_loop(boxes[:m], hwl[:m], ry[:m], table), atol=1e-6)  # fmt: skip
        rows.append({"objects": n, "batched objects/s": n / batched, "loop objects/s": n / loop,
                     "speed-up": loop / batched, "same answer": same})  # fmt: skip
    return pd.DataFrame(rows)


def bench_fusion(sizes, steps: int = 30):
    from filterpy.kalman import KalmanFilter

    config = cl.FusionConfig()
    rows = []
    for n in sizes:
        rng = np.random.default_rng(1)
        frames = [
            pd.DataFrame({"track_id": np.arange(n), "class": "Car",
                          **{f"{s}_{m}": rng.normal(0, 1, n) for s in cl.SENSORS for m in cl.MEASURED}})
            for _ in range(steps)
        ]  # fmt: skip

        arrays = [cl.measurement_arrays(f) for f in frames]

        def batched():
            fusion = cl.FusionFilter(config)
            for a in arrays:  # noqa: B023
                fusion.step_arrays(*a)

        def batched_tables():
            fusion = cl.FusionFilter(config)
            for f in frames:  # noqa: B023
                fusion.step(f)

        def per_track():
            filters = {}
            F = cl.kalman.constant_velocity_transition(config.dt, 3)
            Q = cl.process_noise(config.dt, config.acceleration_std)
            H = cl.observation(2)
            R = np.diag(np.r_[config.noise["default"].camera, config.noise["default"].lidar])
            for f in frames:  # noqa: B023
                z_all = f[[f"{s}_{m}" for s in cl.SENSORS for m in cl.MEASURED]].to_numpy()
                for k, track_id in enumerate(f["track_id"].to_numpy()):
                    kf = filters.get(track_id)
                    if kf is None:
                        kf = filters[track_id] = KalmanFilter(dim_x=6, dim_z=6)
                        kf.F, kf.Q, kf.H, kf.R = F, Q, H, R
                        kf.x = np.r_[z_all[k, 3:], 0, 0, 0][:, None]
                        kf.P = np.diag(config.initial_variance).astype(float)
                        continue
                    kf.predict()
                    kf.update(z_all[k][:, None])

        tb, tt, tl = time_best(batched, 2), time_best(batched_tables, 2), time_best(per_track, 1)
        rows.append({"tracks": n, "batched steps/s": steps / tb, "with tables steps/s": steps / tt,
                     "per-track steps/s": steps / tl, "speed-up": tl / tb})  # fmt: skip
    return pd.DataFrame(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="+", type=int, default=[10, 100, 1000])
    parser.add_argument("--tracks", nargs="+", type=int, default=[10, 100, 1000])
    args = parser.parse_args()
    pd.set_option("display.width", 160)
    print("Translation from a 2D box, 256 configurations per object (KITTI-like cars):")
    print(bench_translation(args.objects).round(2).to_string(index=False))
    print("\nCamera + lidar fusion, one frame step for all tracks (both sensors each frame):")
    print(bench_fusion(args.tracks).round(2).to_string(index=False))


if __name__ == "__main__":
    main()
