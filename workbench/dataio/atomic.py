"""Owned, locked, atomic outputs: the workbench replaces only what it created.

Every folder a writer produces (scene folders, label datasets, back-projection outputs)
carries a marker file, ``.workbench-output.json``, naming its kind. A writer may replace an
existing folder only when it is empty or carries the marker of the same kind; a folder of the
user's, a folder of another kind, a symbolic link, or a folder that holds (or sits inside)
one of the run's inputs is refused with an ``OutputError`` before any work is done.

A commit is atomic: the new output is built in a temporary sibling
(``.NAME.tmp-PID-TOKEN``, marker written first), then swapped with the old one by Linux's
``renameat2(RENAME_EXCHANGE)``, so at every instant either the old or the new complete output
is at NAME. Where the kernel or file system cannot exchange, two renames are used and a run
killed between them is repaired by the next one (the old output is moved back). A lock file
(``.NAME.lock``, ``flock``) beside the output keeps a second writer out; the kernel releases
it when a process dies, so a killed run never leaves a stale lock. Temporaries of dead runs
are removed by the next run that writes the same output (only those carrying the marker).

Python's standard library has no directory exchange and no owned-output rule, hence this
module; ``flock`` and ``renameat2`` are the kernel's.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import functools
import json
import os
import re
import secrets
import shutil
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path

from workbench.dataio.errors import OutputError

MARKER = ".workbench-output.json"
MARKER_FORMAT = "workbench-output"
OUTPUT_KINDS = ("scene", "labels", "backprojection", "model", "localisation", "worksite", "mono3d")
KIND_NAMES = {
    "scene": "a scene folder",
    "labels": "a label dataset of one scene",
    "backprojection": "a back-projection output",
    "model": "a trained model",
    "localisation": "a localisation output",
    "worksite": "a worksite (tracking and model update) output",
    "mono3d": "a monocular 3D (and camera + lidar fusion) output",
}
# Recordings written by rerun start with these bytes (RRF2 since rerun 0.x).
RRD_MAGIC = (b"RRF2", b"RRF0", b"RRIS")
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


# --- ownership ------------------------------------------------------------------------------


def marker_text(kind: str) -> str:
    """The marker's content (no time or pid in it: same run, same bytes)."""
    if kind not in OUTPUT_KINDS:
        raise ValueError(f"unknown output kind {kind!r}; choose from {', '.join(OUTPUT_KINDS)}")
    return json.dumps({"format": MARKER_FORMAT, "kind": kind, "version": 1}) + "\n"


def write_marker(folder: str | Path, kind: str) -> None:
    """Write the ownership marker of ``kind`` into ``folder``."""
    (Path(folder) / MARKER).write_text(marker_text(kind))


def output_kind(folder: str | Path) -> str | None:
    """The kind recorded by the marker in ``folder``, or None when it is not a workbench output."""
    marker = Path(folder) / MARKER
    try:
        if marker.is_symlink() or not marker.is_file() or marker.stat().st_size > 4096:
            return None
        data = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(data, dict) or data.get("format") != MARKER_FORMAT:
        return None
    kind = data.get("kind")
    return kind if kind in OUTPUT_KINDS else None


def _overlap(a: Path, b: Path) -> bool:
    return a == b or a in b.parents or b in a.parents


def check_output_dir(
    path: str | Path, kind: str, inputs: Iterable[str | Path] = (), option: str = "--out"
) -> Path:
    """Refuse ``path`` as an output folder of ``kind`` unless it is absent, empty or a workbench
    output of that kind, and shares nothing with ``inputs``. Returns the absolute path."""
    path = Path(path)
    if kind not in OUTPUT_KINDS:
        raise ValueError(f"unknown output kind {kind!r}")
    if path.is_symlink():
        raise OutputError(path, f"{option} is a symbolic link; give the folder it points to")
    target = path.resolve()
    if target.name in ("", ".", ".."):
        raise OutputError(path, f"{option} must name a folder below its parent")
    for item in inputs:
        source = Path(item).resolve()
        if source == target:
            raise OutputError(path, f"{option} is an input of this run ({item})")
        if target in source.parents:
            raise OutputError(
                path, f"{option} contains an input of this run ({item}); it would be replaced"
            )
        if source.is_dir() and source in target.parents:
            raise OutputError(
                path, f"{option} lies inside an input of this run ({item}); it would change it"
            )
    if not path.exists():
        tidy(path)
        return target
    if not path.is_dir():
        raise OutputError(
            path, f"{option} exists and is not a folder; the workbench will not replace it"
        )
    found = output_kind(path)
    if found == kind:
        tidy(path)
        return target
    if found is not None:
        raise OutputError(
            path, f"{option} is {KIND_NAMES[found]}, not {KIND_NAMES[kind]}; choose another folder"
        )
    if any(path.iterdir()):
        raise OutputError(
            path,
            f"{option} exists and was not written by the workbench (no {MARKER}); it is never "
            "replaced: choose a new or empty folder",
        )
    return target


def check_output_file(
    path: str | Path,
    inputs: Iterable[str | Path] = (),
    recognise=None,
    option: str = "--out",
    what: str = "file",
) -> Path:
    """Refuse ``path`` as an output file unless it is absent or ``recognise(path)`` says the
    workbench wrote it; it must not be one of ``inputs`` nor lie inside an input folder."""
    path = Path(path)
    if path.is_symlink():
        raise OutputError(path, f"{option} is a symbolic link; give the file it points to")
    target = path.resolve()
    for item in inputs:
        source = Path(item).resolve()
        if source == target or (source.is_dir() and source in target.parents):
            raise OutputError(path, f"{option} is or lies inside an input of this run ({item})")
    if path.exists():
        if path.is_dir():
            raise OutputError(path, f"{option} is a folder; expected a {what} path")
        if recognise is None or not recognise(path):
            raise OutputError(
                path,
                f"{option} exists and is not a {what} the workbench wrote; it is never "
                "replaced: choose another path or remove it yourself",
            )
    return target


def is_recording(path: str | Path) -> bool:
    """True when ``path`` starts like a rerun recording."""
    try:
        with open(path, "rb") as handle:
            return handle.read(4) in RRD_MAGIC
    except OSError:
        return False


def is_workbench_json(path: str | Path, key: str = "written_by") -> bool:
    """True when ``path`` is a JSON object whose ``key`` starts with "workbench"."""
    try:
        if Path(path).stat().st_size > 64 << 20:
            return False
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError, RecursionError):
        return False
    return isinstance(data, dict) and str(data.get(key, "")).startswith("workbench")


# --- locking --------------------------------------------------------------------------------


def lock_path(target: Path) -> Path:
    """The lock file of an output: ``.NAME.lock`` beside it."""
    return target.with_name(f".{target.name}.lock")


@contextlib.contextmanager
def output_lock(target: str | Path) -> Iterator[None]:
    """Hold an exclusive lock on ``target`` (``.NAME.lock`` beside it) or fail at once.

    The lock file is removed on release. A waiter that locked a file removed meanwhile sees
    another inode at the path and retries, so the lock stays exclusive."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    path = lock_path(target)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = ""
            with contextlib.suppress(OSError, ValueError):
                holder = f" (pid {int(os.pread(fd, 32, 0).decode().strip())})"
            os.close(fd)
            raise OutputError(
                target,
                f"another workbench run is writing this output{holder}; wait for it to finish "
                "(the lock is released when that process ends)",
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        os.close(fd)


def run_lock(target: str | Path):
    """The lock a whole run holds on its output (``.NAME.run.lock``), beside the lock each
    commit takes (``output_lock``): a second run on the same output stops at once, while
    the run's own commits still lock as every writer does."""
    target = Path(target)
    return output_lock(target.with_name(f"{target.name}.run"))


# --- commit ---------------------------------------------------------------------------------


@functools.cache
def _renameat2():
    """libc's renameat2 (glibc >= 2.28), or None."""
    try:
        return ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (renameat2 RENAME_EXCHANGE); False where unsupported."""
    renameat2 = _renameat2()
    if renameat2 is None:
        return False
    result = renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if result == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(b))


def _temp_name(target: Path, tag: str) -> Path:
    return target.with_name(f".{target.name}.{tag}-{os.getpid()}-{secrets.token_hex(4)}")


def _remove_owned(folder: Path) -> None:
    """Remove a temporary folder of ours (marker inside, or empty)."""
    if folder.is_symlink() or not folder.is_dir():
        return
    if output_kind(folder) is None and any(folder.iterdir()):
        return
    shutil.rmtree(folder, ignore_errors=True)


def recover(target: str | Path) -> list[str]:
    """Repair what killed runs left beside ``target`` (call with the lock held): move an old
    output back when the target is missing, remove temporaries. Returns what was done."""
    target = Path(target)
    done = []
    if not target.parent.is_dir():
        return done
    pattern = re.compile(rf"\.{re.escape(target.name)}\.(tmp|old)-(\d+)-[0-9a-f]{{8}}")
    stale = sorted(p for p in target.parent.iterdir() if pattern.fullmatch(p.name))
    olds = [p for p in stale if pattern.fullmatch(p.name)[1] == "old" and output_kind(p)]
    if not target.exists() and not target.is_symlink() and olds:
        os.rename(olds[-1], target)
        done.append(f"restored {target.name} from {olds[-1].name} (a run was killed mid-commit)")
        stale.remove(olds[-1])
    for p in stale:
        if p.is_dir() and not p.is_symlink():
            _remove_owned(p)
            if not p.exists():
                done.append(f"removed {p.name} (left by a killed run)")
        elif p.is_file() and _dead_writer(p):
            p.unlink(missing_ok=True)
            done.append(f"removed {p.name} (left by a killed run)")
    return done


def tidy(target: str | Path) -> list[str]:
    """``recover`` what killed runs left beside ``target`` (temporaries, an old output, the
    lock file) when no live run holds it; nothing when one does. Each run that checks its
    output calls this, so leftovers last only until the next run of any kind on it."""
    target = Path(target)
    if not target.parent.is_dir():
        return []
    leftovers = re.compile(rf"\.{re.escape(target.name)}\.((tmp|old)-\d+-[0-9a-f]{{8}}|lock|run\.lock)")  # fmt: skip
    if not any(leftovers.fullmatch(p.name) for p in target.parent.iterdir()):
        return []
    try:
        with output_lock(target):
            done = recover(target)
    except OutputError:
        return []  # a live run writes it: its leftovers are its own
    if lock_path(target.with_name(f"{target.name}.run")).exists():
        with contextlib.suppress(OutputError):
            with run_lock(target):  # a killed run's lock file goes; a live run's stays
                done.append(f"removed .{target.name}.run.lock (left by a killed run)")
    for line in done:
        warnings.warn(f"{target}: {line}", stacklevel=3)
    return done


def _dead_writer(path: Path) -> bool:
    """A temporary file ``.NAME.tmp-PID-TOKEN`` whose writer process no longer runs."""
    try:
        pid = int(path.name.rsplit(".tmp-", 1)[1].split("-")[0])
    except (IndexError, ValueError):
        return False
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def commit_directory(tmp: Path, target: Path) -> None:
    """Put the complete folder ``tmp`` at ``target`` (held lock assumed): exchange, then remove
    the old output, so the target is never missing."""
    if not target.exists():
        os.rename(tmp, target)
    elif _exchange(tmp, target):
        shutil.rmtree(tmp, ignore_errors=True)  # tmp now holds the old output
    else:
        old = _temp_name(target, "old")
        os.rename(target, old)
        os.rename(tmp, target)
        shutil.rmtree(old, ignore_errors=True)


def default_mode(directory: bool) -> int:
    """The mode the process umask gives a new folder or file."""
    # Temporaries are created private (0700); give outputs the usual permissions under the
    # process umask.
    umask = os.umask(0)
    os.umask(umask)
    return (0o777 if directory else 0o666) & ~umask


@contextlib.contextmanager
def atomic_directory(
    path: str | Path, kind: str, inputs: Iterable[str | Path] = (), option: str = "--out"
) -> Iterator[Path]:
    """Yield an empty temporary folder (holding the marker of ``kind``); on success it
    replaces ``path``. Refused (``OutputError``) when ``path`` is not ours to replace."""
    path = Path(path)
    inputs = list(inputs)
    check_output_dir(path, kind, inputs, option)
    with output_lock(path):
        for line in recover(path):
            warnings.warn(f"{path}: {line}", stacklevel=3)
        check_output_dir(path, kind, inputs, option)  # again, now that no one else writes
        tmp = _temp_name(path, "tmp")
        tmp.mkdir(mode=0o700)
        try:
            write_marker(tmp, kind)
            yield tmp
            os.chmod(tmp, default_mode(True))
            commit_directory(tmp, path)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = _temp_name(path, "tmp")
    try:
        yield tmp_path
        if tmp_path.exists():
            os.chmod(tmp_path, default_mode(False))
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def owned_file(
    path: str | Path,
    inputs: Iterable[str | Path] = (),
    recognise=None,
    option: str = "--out",
    what: str = "file",
) -> Iterator[Path]:
    """``atomic_file`` for a file the user names: refused unless absent or recognised as the
    workbench's; locked while written; temporaries of dead runs removed."""
    path = Path(path)
    inputs = list(inputs)
    check_output_file(path, inputs, recognise, option, what)
    with output_lock(path):
        recover(path)
        check_output_file(path, inputs, recognise, option, what)
        with atomic_file(path) as tmp:
            yield tmp


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (a temporary beside it, then a rename)."""
    with atomic_file(path) as tmp:
        tmp.write_text(text)
    return Path(path)
