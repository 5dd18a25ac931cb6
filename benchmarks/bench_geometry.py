"""Camera model and box IoU timings, as ratios against baselines run in the same process.

    python benchmarks/bench_geometry.py [--quick]

Baselines: OpenCV (projectPoints, undistortPoints run to convergence,
rotatedRectangleIntersection) and a bare numpy pinhole projection (the floor for the same
arithmetic without validation).
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from workbench.boxes import Box3D, iou_3d, iou_3d_upright
from workbench.camera import project, undistort_pixels
from workbench.structs import Camera, Distortion, Intrinsics


def best_of(fn, repeat=5):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def row(name, ours, base, base_name):
    print(
        f"{name:<44} ours {ours * 1e3:9.2f} ms   {base_name:<28} {base * 1e3:9.2f} ms   ratio {ours / base:6.2f}"
    )


def main(quick: bool = False) -> None:
    rng = np.random.default_rng(0)
    n = 200_000 if quick else 1_000_000
    camera = Camera(
        Intrinsics(700, 700, 319.5, 239.5, 640, 480), Distortion(-0.3, 0.1, 0.001, -0.001, 0.01)
    )
    points = np.column_stack([rng.uniform(-2, 2, (n, 2)), rng.uniform(2, 10, n)])
    K, dist = camera.intrinsics.K, camera.distortion.coeffs
    rvec, tvec = np.zeros(3), np.zeros(3)

    def bare_numpy():
        xy = points[:, :2] / points[:, 2:3]
        r2 = (xy * xy).sum(1)
        radial = 1 + r2 * (dist[0] + r2 * (dist[1] + r2 * dist[4]))
        return xy * radial[:, None] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]

    ours = best_of(lambda: project(camera, points))
    row(
        f"project {n} points",
        ours,
        best_of(lambda: cv2.projectPoints(points, rvec, tvec, K, dist)),
        "cv2.projectPoints",
    )
    row(f"project {n} points", ours, best_of(bare_numpy), "bare numpy (radial only)")

    m = n // 5
    uv = rng.uniform([0, 0], [639, 479], (m, 2))
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 1000, 1e-9)
    row(
        f"undistort {m} pixels to 1e-9 px",
        best_of(lambda: undistort_pixels(camera, uv), 3),
        best_of(lambda: cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist, criteria=criteria), 3),
        "cv2.undistortPoints (iter)",
    )

    p = 20_000 if quick else 100_000
    ca, cb = rng.uniform(-1, 1, (2, p, 3))
    sa, sb = rng.uniform(0.5, 2, (2, p, 3))
    ya, yb = rng.uniform(-math.pi, math.pi, (2, p))
    fast = best_of(lambda: iou_3d_upright(ca, sa, ya, cb, sb, yb), 3)
    k = 500
    rects = [
        (
            ((ca[i, 0], ca[i, 1]), (sa[i, 0], sa[i, 1]), math.degrees(ya[i])),
            ((cb[i, 0], cb[i, 1]), (sb[i, 0], sb[i, 1]), math.degrees(yb[i])),
        )
        for i in range(k)
    ]

    def opencv_loop():
        for r1, r2 in rects:
            cv2.rotatedRectangleIntersection(r1, r2)

    row(
        f"upright 3D IoU, {p} pairs",
        fast,
        best_of(opencv_loop, 3) * p / k,
        "cv2 rotatedRect loop (2D)",
    )
    boxes = [
        (Box3D.from_upright(ca[i], sa[i], ya[i]), Box3D.from_upright(cb[i], sb[i], yb[i]))
        for i in range(k)
    ]
    exact = best_of(lambda: [iou_3d(a, b) for a, b in boxes], 3) * p / k
    row(f"upright 3D IoU, {p} pairs", fast, exact, "general exact path (loop)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    main(parser.parse_args().quick)
