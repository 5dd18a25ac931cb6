"""The Ray executor on a two-node Ray cluster on this machine (a head and a worker node,
separate raylet processes on 127.0.0.1, Ray's own ``cluster_utils``): the labels it writes
are byte-identical to the local executor's with one and with two nodes, a worker killed in
the middle of writing is retried and leaves the same bytes and no partial output, and a
task that raises is reported with its input while the others finish.

Cost: about 30 s on one test worker."""

import functools
import os
import sys
from pathlib import Path

import pytest

import data_recipes
from workbench.executors import WORKER_NICENESS, ProcessExecutor, RayExecutor
from workbench.labels.pipeline import LabelConfig
from workbench.pipelines import labels

ray = pytest.importorskip("ray", reason="Ray is optional: pip install -e '.[ray]'")


@pytest.fixture(scope="module")
def cluster():
    from ray.cluster_utils import Cluster

    # Functions of this module go to the workers by value (tests/ is not installed there).
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    # Workers at normal priority, as RayExecutor starts them (Ray nices them by default).
    before = os.environ.get(WORKER_NICENESS)
    os.environ[WORKER_NICENESS] = "0"
    head = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    ray.init(address=head.address, log_to_driver=False)
    yield head
    ray.shutdown()
    head.shutdown()
    if before is None:
        os.environ.pop(WORKER_NICENESS, None)
    else:
        os.environ[WORKER_NICENESS] = before


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("scenes")
    return [data_recipes.run("indoor_rooms", root / f"s{s}", preset="tiny", seed=s) for s in (0, 1)]


def tree_bytes(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_same_bytes_as_local_on_one_and_two_nodes(cluster, scenes, tmp_path):
    labels.main(None, scenes, tmp_path / "local", ProcessExecutor(2))
    expected = tree_bytes(tmp_path / "local")
    one = labels.main(None, scenes, tmp_path / "ray", RayExecutor())
    assert list(one.summary["status"]) == ["labelled", "labelled"]
    assert tree_bytes(tmp_path / "ray") == expected
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    assert sum(node["Alive"] for node in ray.nodes()) == 2
    two = labels.main(None, scenes, tmp_path / "ray", RayExecutor(), force=True)
    assert list(two.summary["status"]) == ["labelled", "labelled"]
    assert tree_bytes(tmp_path / "ray") == expected
    again = labels.main(None, scenes, tmp_path / "ray", RayExecutor())
    assert list(again.summary["status"]) == ["skipped (unchanged)"] * 2


def die_while_writing(marker_dir: str, job):
    """The first attempt at each scene kills its worker in the middle of writing the labels
    (some files in the temporary folder, nothing committed); later attempts label."""
    marker = Path(marker_dir) / Path(job.out_dir).name
    if not marker.exists():
        marker.touch()
        from workbench.dataio.atomic import atomic_directory

        def dying(target, *args, **kwargs):
            with atomic_directory(target, "labels") as tmp:
                (tmp / "objects.parquet").write_bytes(b"half")
                os._exit(1)

        labels.write_label_dataset = dying
    return labels.label_one(job)


class DyingFirst(RayExecutor):
    def __init__(self, marker_dir):
        super().__init__(max_retries=2)
        self.marker_dir = str(marker_dir)

    def outcomes(self, fn, items):
        assert fn is labels.label_one
        return super().outcomes(functools.partial(die_while_writing, self.marker_dir), items)


def test_a_killed_worker_is_retried_and_leaves_the_same_bytes(cluster, scenes, tmp_path):
    labels.main(None, scenes, tmp_path / "local", ProcessExecutor(1))
    (tmp_path / "markers").mkdir()
    result = labels.main(LabelConfig(), scenes, tmp_path / "ray", DyingFirst(tmp_path / "markers"))
    assert list(result.summary["status"]) == ["labelled", "labelled"]
    assert len(list((tmp_path / "markers").iterdir())) == 2  # each first attempt died
    assert tree_bytes(tmp_path / "ray") == tree_bytes(tmp_path / "local")
    assert sorted(p.name for p in (tmp_path / "ray").iterdir()) == sorted(
        p.name for p in (tmp_path / "local").iterdir()
    )  # no temporary folder left beside the outputs


def fails_on_two(x: int) -> int:
    if x == 2:
        raise ValueError("two is not allowed")
    return 10 * x


def test_a_failing_task_is_reported_and_the_others_finish(cluster):
    outcomes = list(RayExecutor().outcomes(fails_on_two, [1, 2, 3]))
    assert [o.result for o in outcomes] == [10, None, 30]
    assert outcomes[1].item == 2 and outcomes[1].error == "ValueError: two is not allowed"
    with pytest.raises(RuntimeError, match=r"task 1 \(2\) failed: ValueError"):
        list(RayExecutor().map(fails_on_two, [1, 2, 3]))


def test_backprojection_batches_on_ray_give_the_same_bytes(cluster, tmp_path):
    from workbench.cli import main

    reef = data_recipes.run("reef_survey", tmp_path / "reef", preset="tiny")
    base = ["backproject", str(reef), "--oracle", "default", "--method", "faces_cc", "--quiet"]
    assert main(base + ["--out", str(tmp_path / "one")]) == 0
    ray_args = ["--executor", "ray", "--workers", "2", "--frames-per-task", "3"]
    assert main(base + ["--out", str(tmp_path / "ray")] + ray_args) == 0
    assert tree_bytes(tmp_path / "ray") == tree_bytes(tmp_path / "one")


def test_quiet_means_quiet_and_the_local_instance_writes_nothing_outside(scenes, tmp_path):
    """The command's own local Ray instance (no cluster fixture: a subprocess of its own)
    prints nothing under --quiet, leaves no token in the user's home and no session files in
    /tmp/ray."""
    import subprocess
    import tempfile

    home = tmp_path / "home"
    home.mkdir()
    ray_root = Path("/tmp/ray")
    sessions = set(ray_root.iterdir()) if ray_root.is_dir() else set()
    ours = set(Path(tempfile.gettempdir()).glob("workbench-ray-*"))
    env = {**os.environ, "HOME": str(home)}
    env.pop("RAY_AUTH_MODE", None)
    env.pop("RAY_ADDRESS", None)  # the cluster fixture of this module sets it
    result = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "labels", str(scenes[0]), "--out", str(tmp_path / "labels"),
         "--executor", "ray", "--workers", "1", "--quiet"],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stderr == ""
    assert not (home / ".ray").exists()
    # Its session files went to a folder of the run's own, removed after it.
    assert (set(ray_root.iterdir()) if ray_root.is_dir() else set()) == sessions
    assert set(Path(tempfile.gettempdir()).glob("workbench-ray-*")) == ours
