"""Scaling the label stage: the same scenes through the ``local`` executor (processes) and
the ``ray`` executor (a local Ray) with 1 and 2 workers, on this machine, and a projection
to a cluster from the measured per-task costs.

    python benchmarks/bench_scaling.py [--scenes 4] [--presets tiny default dataset]

Per preset and executor: wall time, scenes (tasks) per second, the speed-up of 2 workers over
1, peak resident memory per worker, and every output's bytes against the local 1-worker
run. Ray's scheduling overhead per task is measured apart, with empty tasks through a
running Ray against the same through a process pool, and set against one default scene's
label time (target: under 5 %). The default scenes are read from data/scenes when
``make labels`` made them, else generated into a temporary folder; ``dataset`` is the default
dataset of ``make labels`` itself (three rooms, the reef and the worksite).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import resource
import shutil
import tempfile
import time
from functools import partial
from pathlib import Path

import data_recipes
from workbench.executors import WORKER_NICENESS, ProcessExecutor, RayExecutor
from workbench.pipelines import labels

REPO = Path(__file__).resolve().parents[1]


def measured(fn, item):
    """``fn(item)`` and the worker's peak resident memory (MiB) after it."""
    result = fn(item)
    return result, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


class Measuring:
    """An executor whose tasks also report their worker's peak memory."""

    def __init__(self, inner):
        self.inner, self.memory = inner, []

    def outcomes(self, fn, items):
        for outcome in self.inner.outcomes(partial(measured, fn), items):
            if outcome.ok:
                result, memory = outcome.result
                self.memory.append(memory)
                outcome = type(outcome)(outcome.index, outcome.item, result)
            yield outcome


def tree_hash(folder: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            digest.update(path.relative_to(folder).as_posix().encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


DEFAULT_DATASET = (
    "indoor_rooms_s0",
    "indoor_rooms_s1",
    "indoor_rooms_s2",
    "reef_survey_s0",
    "worksite_rgbd_s0",
)  # fmt: skip  (make labels' scenes)


def scenes_of(preset: str, n: int, root: Path) -> list[Path]:
    if preset == "dataset":
        found = [REPO / "data" / "scenes" / name for name in DEFAULT_DATASET]
        if not all((p / "scene.json").is_file() for p in found):
            raise SystemExit("--presets dataset needs make scenes (the default dataset)")
        return found
    if preset == "default":
        found = sorted((REPO / "data" / "scenes").glob("indoor_rooms_s*"))[:n]
        if len(found) == n:
            return found
    return [
        data_recipes.run(
            "indoor_rooms", root / f"{preset}_s{s}", preset=preset, seed=s, progress=False
        )
        for s in range(n)
    ]


def folder_mib(folder: Path) -> float:
    return sum(p.stat().st_size for p in Path(folder).rglob("*") if p.is_file()) / 2**20


def nothing(x):
    return x


def warm(x):
    """Import the label pipeline in a worker (Ray's workers start fresh; forked processes
    inherit the driver's imports)."""
    import workbench.pipelines.labels  # noqa: F401

    return x


def scheduling_overhead(n: int = 200) -> tuple[float, float]:
    """Seconds per empty task: through a process pool, and through a running Ray."""
    import ray

    start = time.perf_counter()
    list(ProcessExecutor(2).map(nothing, range(n)))
    process = (time.perf_counter() - start) / n
    list(RayExecutor().map(nothing, range(8)))  # the workers up
    start = time.perf_counter()
    list(RayExecutor().map(nothing, range(n)))
    assert ray.is_initialized()
    return process, (time.perf_counter() - start) / n


def main(n_scenes: int, presets: list[str]) -> None:
    import ray

    os.environ.setdefault(WORKER_NICENESS, "0")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print(
            "| preset | executor | workers | wall (s) | scenes/s | speed-up | peak MiB per worker | same bytes |"
        )
        print("|" + " --- |" * 8)
        per_task, moved = {}, {}
        for preset in presets:
            scenes = scenes_of(preset, n_scenes, tmp)
            reference, one = None, {}
            for name in ("local", "ray"):
                for workers in (1, 2):
                    out = tmp / f"labels_{preset}_{name}_{workers}"
                    shutil.rmtree(out, ignore_errors=True)
                    if name == "ray":
                        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
                        list(RayExecutor().map(warm, range(4 * workers)))  # start-up not timed
                        inner = RayExecutor()
                    else:
                        inner = ProcessExecutor(workers)
                    executor = Measuring(inner)
                    start = time.perf_counter()
                    labels.main(None, scenes, out, executor)
                    wall = time.perf_counter() - start
                    if name == "ray":
                        ray.shutdown()
                    digest = tree_hash(out)
                    reference = reference or digest
                    one.setdefault(name, wall)
                    if name == "local" and workers == 1:
                        per_task[preset] = wall / len(scenes)
                        moved[preset] = (
                            sum(folder_mib(s) for s in scenes) / len(scenes),
                            sum(folder_mib(p) for p in out.iterdir()) / len(scenes),
                        )
                    print(
                        f"| {preset} | {name} | {workers} | {wall:.1f} | {len(scenes) / wall:.2f} | "
                        f"{one[name] / wall:.2f}x | {max(executor.memory):.0f} | "
                        f"{'yes' if digest == reference else 'NO'} |",
                        flush=True,
                    )
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        process, ray_task = scheduling_overhead()
        ray.shutdown()
        print(
            f"\nper empty task: process pool {1000 * process:.2f} ms, Ray {1000 * ray_task:.2f} ms"
        )
        for preset, seconds in per_task.items():
            print(f"{preset}: one scene {seconds:.2f} s, reads {moved[preset][0]:.1f} MiB and "
                  f"writes {moved[preset][1]:.1f} MiB; Ray's overhead per task "
                  f"{100 * ray_task / seconds:.3f} % of it")  # fmt: skip
        if "default" in per_task:
            project(per_task["default"], ray_task, *moved["default"])


def project(seconds_per_scene: float, overhead: float, read_mib: float, written_mib: float) -> None:
    """ScanNet-scale labelling on a cluster from the measured costs (assumptions printed)."""
    frames_here, frames_scannet, scans = 150, 1650, 1513
    per_scan = seconds_per_scene * frames_scannet / frames_here
    scale = frames_scannet / frames_here
    total_gib = scans * (read_mib + written_mib) * scale / 1024
    print(f"\nbytes moved (through shared storage, none through the driver): "
          f"{total_gib:.0f} GiB for {scans} scans ({read_mib * scale:.0f} MiB read and "
          f"{written_mib * scale:.0f} MiB written per scan)")  # fmt: skip
    print(f"\nprojection (assumes the label time grows with frames: {frames_here} here, "
          f"{frames_scannet} per ScanNet scan on average; {scans} scans; scenes read from "
          "shared storage; the driver submits every task and collects one summary row each):")  # fmt: skip
    for nodes, cores in ((1, 2), (4, 16), (16, 16), (64, 16)):
        workers = nodes * cores
        wall = -(-scans // workers) * per_scan + scans * overhead
        rate = scans * (read_mib + written_mib) * scale / max(wall, 1e-9)
        print(f"  {nodes:3d} nodes x {cores} cores: {wall / 3600:7.2f} h, storage "
              f"{rate:.0f} MiB/s on average (driver scheduling {scans * overhead:.1f} s in all)")  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=4)
    parser.add_argument("--presets", nargs="+", default=["tiny", "default"])
    args = parser.parse_args()
    main(args.scenes, args.presets)
