"""How the drivers report progress, the one way for every workflow: ``Progress`` (step lines
``what ...`` / ``what: N.N s`` and tqdm bars over frames and tasks, all on stderr), passed
as ``progress=`` to each driver's ``main``; None (or ``QUIET``) reports nothing. Results
are the caller's to print."""

from __future__ import annotations

import contextlib
import sys
import time
from dataclasses import dataclass

from tqdm import tqdm


@dataclass(frozen=True)
class Progress:
    """Step lines on stderr (``messages``) and progress bars (``bars``)."""

    bars: bool = True
    messages: bool = True

    def say(self, message: str) -> None:
        """A status line on stderr (nothing without ``messages``)."""
        if self.messages:
            print(message, file=sys.stderr, flush=True)

    @contextlib.contextmanager
    def step(self, what: str):
        """``what ...`` when a step starts and ``what: N.N s`` when it ends, so that a run
        that takes a while is never silent."""
        self.say(f"{what} ...")
        start = time.perf_counter()
        yield
        self.say(f"{what}: {time.perf_counter() - start:.1f} s")


QUIET = Progress(bars=False, messages=False)


def progress_or_quiet(progress: Progress | None) -> Progress:
    """``progress``, or ``QUIET`` for None."""
    return QUIET if progress is None else progress


def frames_progress(read, total: int, what: str, enabled: bool = True):
    """``read(frame)`` that also advances a tqdm bar of ``total`` frames (closed at the last);
    ``read`` itself when not ``enabled``."""
    if not enabled:
        return read

    bar = tqdm(total=total, desc=what, unit="frame", leave=False)

    def counted(frame):
        try:
            return read(frame)
        finally:
            bar.update()
            if bar.n >= total:
                bar.close()

    return counted


def tasks_progress(outcomes, total: int, what: str, frames_of, enabled: bool = True):
    """The executor's ``outcomes`` iterator, advancing a tqdm bar of ``total`` tasks that
    shows frames per second (``frames_of(outcome)`` frames per finished task); ``outcomes``
    itself when not ``enabled``."""
    if not enabled:
        yield from outcomes
        return
    started, frames = time.perf_counter(), 0
    with tqdm(total=total, desc=what, unit="task", leave=False) as bar:
        for outcome in outcomes:
            frames += frames_of(outcome)
            bar.update()
            bar.set_postfix(frames_per_s=f"{frames / (time.perf_counter() - started):.1f}")
            yield outcome
