"""Executors run tasks and give back their results in order.

Cost: under 1 s on one test worker."""

import pytest

from workbench.executors import ProcessExecutor, SerialExecutor, TaskError, make_executor


def square(x: int) -> int:
    return x * x


def test_serial_and_process_executors_agree_in_order():
    items = list(range(7))
    expected = [x * x for x in items]
    assert list(SerialExecutor().map(square, items)) == expected
    assert list(ProcessExecutor(workers=2).map(square, items)) == expected
    assert list(ProcessExecutor(workers=1).map(square, items)) == expected


def odd_only(x: int) -> int:
    if x % 2 == 0:
        raise ValueError(f"{x} is even")
    return x


def exits_on_three(x: int) -> int:
    if x == 3:
        import os

        os._exit(1)
    return x


@pytest.mark.parametrize(
    "executor", [SerialExecutor(), ProcessExecutor(workers=2)], ids=["serial", "process"]
)
def test_a_failing_task_is_reported_with_its_input_and_the_others_run(executor):
    outcomes = list(executor.outcomes(odd_only, [1, 2, 3, 4, 5]))
    assert [o.index for o in outcomes] == [0, 1, 2, 3, 4]
    assert [o.result for o in outcomes if o.ok] == [1, 3, 5]
    assert [(o.item, o.error) for o in outcomes if not o.ok] == [
        (2, "ValueError: 2 is even"),
        (4, "ValueError: 4 is even"),
    ]
    with pytest.raises(TaskError, match=r"task 1 \(2\) failed: ValueError: 2 is even"):
        list(executor.map(odd_only, [1, 2, 3]))


def test_a_dead_worker_process_is_reported_not_raised():
    outcomes = list(ProcessExecutor(workers=2).outcomes(exits_on_three, [1, 3]))
    assert not outcomes[1].ok and "worker process died" in outcomes[1].error


def test_make_executor_names_what_it_needs():
    assert isinstance(make_executor("local", 3), ProcessExecutor)
    with pytest.raises(ValueError, match="one of"):
        make_executor("dask", 2)
    with pytest.raises(ValueError, match="--ray-address needs --executor ray"):
        make_executor("local", 2, "127.0.0.1:6379")


def _closed_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed again when the block ends: nothing listens


def test_an_unreachable_ray_address_is_named_at_once():
    import socket
    import time

    from workbench.executors import check_ray_address

    port = _closed_port()
    started = time.perf_counter()
    with pytest.raises(ValueError, match=rf"--ray-address 127.0.0.1:{port}: no Ray cluster answers there"):  # fmt: skip
        check_ray_address(f"127.0.0.1:{port}")
    assert time.perf_counter() - started < 60  # bounded (Ray itself retries for ever)
    with pytest.raises(ValueError, match="expected HOST:PORT"):
        check_ray_address("nowhere")
    with socket.socket() as server:  # something that listens passes
        server.bind(("127.0.0.1", 0))
        server.listen()
        check_ray_address(f"ray://127.0.0.1:{server.getsockname()[1]}")
    check_ray_address("auto")


def test_the_command_refuses_an_unreachable_ray_address(tmp_path):
    pytest.importorskip("ray")
    import data_recipes
    from workbench.cli import main

    scene = data_recipes.run("worksite_rgbd", tmp_path / "s", preset="tiny", seed=0, n_frames=1, progress=False)  # fmt: skip
    args = ["labels", str(scene), "--out", str(tmp_path / "labels"), "--executor", "ray",
            "--ray-address", f"127.0.0.1:{_closed_port()}", "--quiet"]  # fmt: skip
    assert main(args) == 2
    assert not (tmp_path / "labels").exists()


def test_a_ray_session_folder_is_new_and_short_enough_for_ray_sockets(tmp_path, monkeypatch):
    """Under TMPDIR when its path leaves room for Ray's socket names, else under /tmp."""
    import os
    import tempfile

    from workbench.executors import RAY_SOCKET_ROOM, ray_session_dir

    monkeypatch.setattr(tempfile, "tempdir", "/tmp")
    short = ray_session_dir()
    assert os.path.dirname(short) == "/tmp" and os.path.isdir(short) and not os.listdir(short)
    os.rmdir(short)
    deep = tmp_path / ("d" * 60)
    deep.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(deep))
    chosen = ray_session_dir()
    assert os.path.dirname(chosen) == "/tmp" and len(chosen) <= RAY_SOCKET_ROOM
    os.rmdir(chosen)
