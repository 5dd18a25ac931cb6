"""Where pipeline tasks run: anything with ``map(fn, items) -> iterator`` of results in item
order. ``SerialExecutor`` runs them in this process, ``ProcessExecutor`` in worker processes
(the default for several scenes). A distributed engine takes the same place."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Protocol


class Executor(Protocol):
    def map(self, fn: Callable, items: Iterable) -> Iterator: ...


class SerialExecutor:
    """Each task in turn, in this process (tests, notebooks, debugging)."""

    def map(self, fn, items):
        return map(fn, items)


@dataclass
class ProcessExecutor:
    """Tasks in ``workers`` processes; one task, or one worker, runs in this process."""

    workers: int = 2

    def map(self, fn, items):
        items = list(items)
        if self.workers <= 1 or len(items) <= 1:
            yield from map(fn, items)
            return
        with ProcessPoolExecutor(max_workers=self.workers) as pool:
            yield from pool.map(fn, items)
