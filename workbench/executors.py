"""Where pipeline tasks run: anything with ``map(fn, items) -> iterator`` of results in item
order, and ``outcomes(fn, items)`` that reports each task's result or failure instead of
stopping at the first. ``SerialExecutor`` runs them in this process, ``ProcessExecutor``
(the ``local`` executor) in worker processes, ``RayExecutor`` (``ray``) on a Ray cluster:
a local one started for the run and stopped after it, or the one at ``address``.

A task must write its own output atomically (``dataio.atomic``) and return a small summary;
the driver only collects those. Then a task that fails leaves nothing half-written, a task
retried after its worker died writes the same bytes, and a rerun skips what finished.

Ray is optional (``pip install -e '.[ray]'``) and imported only by ``RayExecutor``. Its task
retries cover workers that die (``max_retries``); an exception raised by the task itself is
not retried, it is reported with the task's input.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Protocol

EXECUTORS = ("local", "ray")
WORKER_NICENESS = "RAY_worker_niceness"


@dataclass(frozen=True)
class Outcome:
    """One task's end: its index among the items, its input, and its result or the error
    (``error`` is "" when it succeeded)."""

    index: int
    item: Any
    result: Any = None
    error: str = ""

    @property
    def ok(self) -> bool:
        return self.error == ""


class TaskError(RuntimeError):
    """A task failed; the message names its input and its error."""


class Executor(Protocol):
    def map(self, fn: Callable, items: Iterable) -> Iterator: ...

    def outcomes(self, fn: Callable, items: Iterable) -> Iterator[Outcome]: ...


def _describe(error: BaseException) -> str:
    return f"{type(error).__name__}: {error}"


def _results(outcomes: Iterator[Outcome]) -> Iterator:
    for outcome in outcomes:
        if not outcome.ok:
            raise TaskError(f"task {outcome.index} ({outcome.item!r}) failed: {outcome.error}")
        yield outcome.result


class SerialExecutor:
    """Each task in turn, in this process (tests, notebooks, debugging)."""

    def outcomes(self, fn, items):
        """Each task's Outcome, in item order; a task that raises does not stop the rest."""
        for index, item in enumerate(items):
            try:
                yield Outcome(index, item, fn(item))
            except Exception as error:  # noqa: BLE001 - reported with its input, not hidden
                yield Outcome(index, item, error=_describe(error))

    def map(self, fn, items):
        """Results in item order; the first failure raises TaskError."""
        return _results(self.outcomes(fn, items))


@dataclass
class ProcessExecutor:
    """Tasks in ``workers`` processes (the ``local`` executor); one task, or one worker,
    runs in this process."""

    workers: int = 2

    def outcomes(self, fn, items):
        """Each task's Outcome, in item order; a task that raises does not stop the rest
        (a worker that dies breaks the pool: its task and those after it are reported)."""
        items = list(items)
        if self.workers <= 1 or len(items) <= 1:
            yield from SerialExecutor().outcomes(fn, items)
            return
        with ProcessPoolExecutor(max_workers=self.workers) as pool:
            futures = [pool.submit(fn, item) for item in items]
            for index, (item, future) in enumerate(zip(items, futures, strict=True)):
                try:
                    yield Outcome(index, item, future.result())
                except BrokenProcessPool as error:
                    yield Outcome(index, item, error=f"worker process died: {error}")
                except Exception as error:  # noqa: BLE001 - reported with its input
                    yield Outcome(index, item, error=_describe(error))

    def map(self, fn, items):
        """Results in item order; the first failure raises TaskError."""
        return _results(self.outcomes(fn, items))


@dataclass
class RayExecutor:
    """Tasks on Ray: a local Ray with ``workers`` CPUs started for the run and stopped after
    it, or the cluster at ``address`` (``ray start --head`` prints it; "auto" finds a local
    one). Each task takes one CPU; a task whose worker dies is retried up to
    ``max_retries`` times."""

    workers: int | None = None
    address: str | None = None
    max_retries: int = 3
    quiet: bool = False

    def outcomes(self, fn, items):
        """Each task's Outcome, in item order (all are submitted at once)."""
        import ray  # heavy: loaded on first use, so importing this module stays cheap

        items = list(items)
        started = not ray.is_initialized()
        session_dir = None
        if started:
            if self.address is None:
                # Ray starts its workers niced (RAY_worker_niceness); on a busy machine they
                # then starve behind everything else. Here they are the run's work.
                os.environ.setdefault(WORKER_NICENESS, "0")
                # The run's own local instance (no dashboard, stopped after the run) needs no
                # token; Ray would otherwise write one to ~/.ray, outside what the run owns.
                os.environ.setdefault("RAY_AUTH_MODE", "disabled")
            options = {"include_dashboard": False, "log_to_driver": False}
            if self.quiet:
                options["logging_level"] = logging.ERROR
            if self.address is None:
                options["num_cpus"] = self.workers
                # The local instance's session files (logs, sockets, spilled objects) go to a
                # folder of the run's own, removed after it, not /tmp/ray.
                session_dir = ray_session_dir()
                options["_temp_dir"] = session_dir
            else:
                check_ray_address(self.address)
            # "local": a new instance of the run's own, even where a cluster started with
            # `ray start` runs on this machine (Ray would join that one otherwise).
            ray.init(address=self.address or "local", **options)
        try:
            remote = ray.remote(num_cpus=1, max_retries=self.max_retries)(_call)
            refs = [remote.remote(fn, item) for item in items]
            for index, (item, ref) in enumerate(zip(items, refs, strict=True)):
                try:
                    yield Outcome(index, item, ray.get(ref))
                except ray.exceptions.RayTaskError as error:
                    cause = error.cause if error.cause is not None else error
                    yield Outcome(index, item, error=_describe(cause))
                except ray.exceptions.RayError as error:  # worker died past its retries
                    yield Outcome(index, item, error=_describe(error))
        finally:
            if started:
                ray.shutdown()
            if session_dir is not None:
                shutil.rmtree(session_dir, ignore_errors=True)

    def map(self, fn, items):
        """Results in item order; the first failure raises TaskError."""
        return _results(self.outcomes(fn, items))


RAY_CONNECT_SECONDS = 5.0
# Ray puts unix sockets at <temp dir>/session_<date>_<pid>/sockets/plasma_store (about 62
# characters below the folder), and a socket path may not exceed 107 bytes.
RAY_SOCKET_ROOM = 107 - 62


def ray_session_dir() -> str:
    """A new folder for a local Ray instance's session files, under the temporary folder
    (TMPDIR), or under /tmp where TMPDIR is too deep for Ray's socket paths."""
    base = tempfile.gettempdir()
    if len(os.path.join(base, "workbench-ray-12345678")) > RAY_SOCKET_ROOM and os.path.isdir(
        "/tmp"
    ):
        base = "/tmp"
    return tempfile.mkdtemp(prefix="workbench-ray-", dir=base)


def check_ray_address(address: str, timeout: float = RAY_CONNECT_SECONDS) -> None:
    """Refuse a ``HOST:PORT`` (or ``ray://HOST:PORT``) where nothing answers within
    ``timeout`` seconds: Ray itself retries such an address for ever. "auto" (a local
    cluster, which Ray looks up at once) is left to Ray.

    Raises:
        ValueError: naming the address and what the connection said.
    """
    import socket

    if address in ("auto", "local"):
        return
    where = address.removeprefix("ray://")
    host, _, port = where.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--ray-address {address!r}: expected HOST:PORT (ray start --head prints it) or 'auto'")  # fmt: skip
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as error:
        reason = f"no answer within {timeout:g} s" if isinstance(error, TimeoutError) else (error.strerror or str(error)).lower()  # fmt: skip
        raise ValueError(f"--ray-address {address}: no Ray cluster answers there ({reason}); "
                         "start one with 'ray start --head', or leave --ray-address out for a local one") from error  # fmt: skip


def _call(fn, item):
    """``fn(item)``: Ray's remote functions must be functions, and ``fn`` may be a partial."""
    return fn(item)


def make_executor(name: str, workers: int, address: str | None = None, quiet: bool = False) -> Executor:  # fmt: skip
    """The executor a command line names: "local" (processes) or "ray" (``quiet``: Ray's own
    status lines silenced, for --quiet)."""
    if name == "local":
        if address:
            raise ValueError("--ray-address needs --executor ray")
        return ProcessExecutor(workers)
    if name == "ray":
        try:
            import ray  # noqa: F401  heavy: loaded on first use, so importing this module stays cheap
        except ImportError as error:
            raise ValueError(
                "--executor ray needs Ray: pip install -e '.[ray]' (make setup installs it)"
            ) from error
        return RayExecutor(workers, address, quiet=quiet)
    raise ValueError(f"executor must be one of {EXECUTORS}, got {name!r}")
