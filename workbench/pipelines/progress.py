"""Progress over frames for the pipeline drivers (tqdm on stderr; off under ``--quiet``)."""

from __future__ import annotations


def frames_progress(read, total: int, what: str, enabled: bool = True):
    """``read(frame)`` that also advances a tqdm bar of ``total`` frames (closed at the last);
    ``read`` itself when not ``enabled``."""
    if not enabled:
        return read
    from tqdm import tqdm  # heavy: loaded on first use, so importing this module stays cheap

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
    import time

    from tqdm import tqdm  # heavy: loaded on first use, so importing this module stays cheap

    started, frames = time.perf_counter(), 0
    with tqdm(total=total, desc=what, unit="task", leave=False) as bar:
        for outcome in outcomes:
            frames += frames_of(outcome)
            bar.update()
            bar.set_postfix(frames_per_s=f"{frames / (time.perf_counter() - started):.1f}")
            yield outcome
