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
