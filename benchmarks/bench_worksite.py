"""RGB-D lifting speed per detection on a worksite sequence: frustum anchors, space carving
(all detections of a frame in one projection, against one carve call per detection in the
same run), the carved box, the learned refinement's forward pass, and the geometric lifting:
the frame's ground plane (against Open3D's segment_plane on the same points, 300
iterations each, in the same run) and each detection's object points and box.

    python benchmarks/bench_worksite.py [SCENE] [--refine models/worksite_refine3d] [--frames 100]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from workbench.dataio.frame_images import frame_image_path, read_frame_images
from workbench.dataio.images import read_color
from workbench.dataio.scene_folder import read_scene
from workbench.lift import rgbd
from workbench.lift.ground import depth_points, fit_ground_plane
from workbench.lift.object_points import object_points, upright_box
from workbench.pipelines import worksite as ws


def main(scene_dir: Path, refine: Path | None, n_frames: int) -> None:
    scene = read_scene(scene_dir, load_mesh=False)
    detections = ws.oracle_detections(scene, "default")
    config = rgbd.RgbdLiftConfig()
    frames = [f for f in scene.frames if f.valid][:n_frames]
    inputs = []
    for frame in frames:
        dets = detections[detections["frame_id"] == frame.frame_id]
        if len(dets):
            depth, _ = read_frame_images(scene, frame)
            color = read_color(frame_image_path(scene, frame, "color"))
            inputs.append((frame, dets[["x1", "y1", "x2", "y2"]].to_numpy(float), depth, color))
    refiner = None
    if refine is not None:
        from workbench.pipelines.refine3d import load_refiner

        refiner = load_refiner(refine)
    times = {"anchors": 0.0, "carving (batched)": 0.0, "carving (one call per detection)": 0.0,
             "carved box": 0.0, "learned box": 0.0, "object points + geometric box": 0.0}  # fmt: skip
    plane_times = {"ground plane (numpy RANSAC)": 0.0, "Open3D segment_plane": 0.0}
    n = 0
    for frame, boxes, depth, color in inputs:
        import open3d as o3d

        points, _ = depth_points(frame.camera, depth, config.ground_stride)
        t0 = time.perf_counter()
        ground = fit_ground_plane(points, config.ground_threshold, iterations=300)
        plane_times["ground plane (numpy RANSAC)"] += time.perf_counter() - t0
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        t0 = time.perf_counter()
        cloud.segment_plane(config.ground_threshold, 3, 300)
        plane_times["Open3D segment_plane"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        for box in boxes:
            found, noise, why = object_points(frame.camera, depth, box, ground, config.points)
            if not why:
                upright_box(found, frame.camera.T_world_from_cam[:3, 3][None], ground, None, config.points, noise)  # fmt: skip
        times["object points + geometric box"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        anchors = rgbd.frustum_anchors(boxes, depth, frame.camera, None, config.min_depth_pixels, config.border_px)  # fmt: skip
        cubes = [b for b in rgbd.anchor_boxes_world(anchors, frame.camera.T_world_from_cam) if b is not None]  # fmt: skip
        times["anchors"] += time.perf_counter() - t0
        if not cubes:
            continue
        ok = boxes[anchors.valid]
        n += len(cubes)
        t0 = time.perf_counter()
        carving = rgbd.carve(cubes, depth, frame.camera, color, ok, grid_size=config.grid_size)
        times["carving (batched)"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        for k, cube in enumerate(cubes):
            rgbd.carve(
                [cube], depth, frame.camera, color, ok[k : k + 1], grid_size=config.grid_size
            )
        times["carving (one call per detection)"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        rgbd.carved_boxes(cubes, carving, config.box_fit)
        times["carved box"] += time.perf_counter() - t0
        if refiner is not None:
            grid = rgbd.carve(cubes, depth, frame.camera, color, ok, grid_size=refiner.grid_size)
            t0 = time.perf_counter()
            refiner(grid, cubes, np.array(["bucket"] * len(cubes)))
            times["learned box"] += time.perf_counter() - t0
    print(f"{scene.name}: {len(inputs)} frames, {n} anchored detections, grid {config.grid_size}^3")
    print("| step | ms per detection |")
    print("| --- | --- |")
    for name, seconds in times.items():
        if seconds:
            print(f"| {name} | {1000 * seconds / max(n, 1):.2f} |")
    batched, single = times["carving (batched)"], times["carving (one call per detection)"]
    print(f"batched carving is {single / batched:.2f}x one call per detection")
    ours, open3d_time = (
        plane_times["ground plane (numpy RANSAC)"],
        plane_times["Open3D segment_plane"],
    )
    print(f"ground plane: {1000 * ours / len(inputs):.2f} ms per frame; Open3D's segment_plane on the same points: "
          f"{1000 * open3d_time / len(inputs):.2f} ms ({open3d_time / ours:.2f}x as long; it finds the dominant plane, often a wall)")  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scene", type=Path, nargs="?", default=Path("data/scenes/worksite_rgbd_s0"))
    parser.add_argument("--refine", type=Path, default=None)
    parser.add_argument("--frames", type=int, default=100)
    args = parser.parse_args()
    main(args.scene, args.refine, args.frames)
