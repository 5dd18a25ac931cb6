"""Executors run tasks and give back their results in order."""

from workbench.executors import ProcessExecutor, SerialExecutor


def square(x: int) -> int:
    return x * x


def test_serial_and_process_executors_agree_in_order():
    items = list(range(7))
    expected = [x * x for x in items]
    assert list(SerialExecutor().map(square, items)) == expected
    assert list(ProcessExecutor(workers=2).map(square, items)) == expected
    assert list(ProcessExecutor(workers=1).map(square, items)) == expected
