"""Atomic file writes and lock files: what the package's folders (runs, sweeps) are written with.

Every file the package writes (run folders, checkpoints, evaluation results, CSV logs) goes through
:func:`atomic_write`: the content is written to a temporary file in the same folder, flushed to
disk, and renamed over the target with :func:`os.replace` (atomic on POSIX and Windows when both
paths are on one filesystem, which the same folder guarantees). A kill at any moment leaves the
previous version of a file, or the new one, readable.

A folder one process at a time may write into (a run folder, a sweep's folder) is claimed with
:func:`exclusive_lock` on a lock file in it (``filelock``: an ``flock`` on POSIX), which the
operating system drops when the process ends, however it ends: no stale lock is ever left to clear.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import re
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import filelock
import numpy as np

__all__ = [
    "LockHeldError",
    "atomic_path",
    "atomic_write",
    "exclusive_lock",
    "is_temporary",
    "json_data",
    "lock_is_held",
    "remove_temporaries",
    "save_model_atomic",
    "write_csv_atomic",
    "write_json_atomic",
]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# The names the temporary files get: ".<target>.<mkstemp's 8 characters>.tmp" (atomic_path: and
# the target's suffix).
_TEMPORARY = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp(\.[A-Za-z0-9]+)?$")

# mkstemp creates files readable by their owner only; a written file gets the usual permissions.
_FILE_MODE = 0o666 & ~_umask()


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", **open_kwargs: Any) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` for writing; on a clean exit, rename it over ``path``.

    ``mode`` is ``"w"`` (text) or ``"wb"`` (binary); ``open_kwargs`` go to :func:`open` (e.g.
    ``newline=""`` for CSV). If the block raises, the temporary file is removed and ``path`` is
    left as it was.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with open(descriptor, mode, **open_kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        _publish(temporary, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary file name beside ``path``, ending in its suffix, for writers that take a name
    (imageio, matplotlib); on a clean exit the file is renamed over ``path``, as :func:`atomic_write`."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    suffix = f".tmp{target.suffix}"
    descriptor, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix, dir=target.parent)
    os.close(descriptor)
    try:
        yield Path(temporary)
        _publish(temporary, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


def _publish(temporary: str, target: Path) -> None:
    """Give a written temporary file the usual permissions and rename it over ``target``."""
    os.chmod(temporary, _FILE_MODE)
    os.replace(temporary, target)


def json_data(value: Any, default: Callable[[Any], Any] | None = None) -> Any:
    """``value`` as plain JSON data: mappings (their keys as ``str``), lists and tuples as dicts and
    lists, numpy scalars and arrays as Python numbers and lists, non-finite floats as ``None`` (JSON
    has no NaN or infinity). Any other object goes through ``default`` (``None``: ``TypeError``)."""
    if isinstance(value, np.ndarray | np.generic):
        value = value.tolist()
    if isinstance(value, Mapping):
        return {str(key): json_data(item, default) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [json_data(item, default) for item in value]
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, bool | int | str):
        return value
    if default is None:
        raise TypeError(f"{type(value).__name__} is not JSON data: {value!r}")
    return json_data(default(value))


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` as indented JSON (with a final newline) to ``path``, atomically."""
    with atomic_write(path) as handle:
        handle.write(json.dumps(data, indent=2) + "\n")


def write_csv_atomic(path: str | os.PathLike[str], rows: Iterable[Sequence[Any]]) -> None:
    """Write ``rows`` (the header first) as CSV to ``path``, atomically (:mod:`csv`'s dialect, ``None`` as ``""``)."""
    with atomic_write(path, newline="") as handle:
        csv.writer(handle).writerows(rows)


def write_report(stem: str | os.PathLike[str], data: Any, markdown: str) -> tuple[Path, Path]:
    """Write ``data`` to ``STEM.json`` and ``markdown`` to ``STEM.md``, each atomically; return both paths.

    The suffixes are appended, never substituted: ``STEM`` may hold dots (``results/lr0.003``),
    which ``Path.with_suffix`` would cut (to ``lr0``, overwriting another run's files).
    """
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    json_path, md_path = stem.parent / f"{stem.name}.json", stem.parent / f"{stem.name}.md"
    write_json_atomic(json_path, data)
    with atomic_write(md_path) as handle:
        handle.write(markdown.rstrip("\n") + "\n")
    return json_path, md_path


def save_model_atomic(model: Any, path: str | os.PathLike[str]) -> None:
    """``model.save`` (an SB3 zip) to ``path``, atomically: SB3 writes into the open temporary file."""
    with atomic_write(path, "wb") as handle:
        model.save(handle)


def is_temporary(name: str) -> bool:
    """Whether ``name`` is that of one of :func:`atomic_write`'s temporary files."""
    return bool(_TEMPORARY.match(name))


def remove_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary files that writes killed half way left in ``folder``; return them.

    Only safe while no other process writes into ``folder`` (a run folder: with its lock held).
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = [path for path in folder.iterdir() if path.is_file() and is_temporary(path.name)]
    for path in removed:
        path.unlink(missing_ok=True)
    return removed


# ---------------------------------------------------------------------------------- lock files
class LockHeldError(RuntimeError):
    """Another process holds the lock file (:func:`exclusive_lock`); ``path``: the lock file."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        super().__init__(f"{path}: another process holds this lock")
        self.path = Path(path)


@contextlib.contextmanager
def exclusive_lock(path: str | os.PathLike[str]) -> Iterator[None]:
    """Hold the lock file ``path`` for the block, or raise :class:`LockHeldError` at once if another process does.

    ``filelock`` (an ``flock`` on POSIX): the operating system drops the lock when its process
    ends, however it ends, so a lock file left behind is free to take. The file is created if
    missing and stays after the block (another process may be about to take it).
    """
    lock = filelock.FileLock(path, timeout=0)
    try:
        lock.acquire()
    except filelock.Timeout:
        raise LockHeldError(path) from None
    try:
        yield
    finally:
        lock.release()


def lock_is_held(path: str | os.PathLike[str]) -> bool:
    """Whether a process holds the lock file ``path`` (:func:`exclusive_lock`); a missing file is no lock, and
    is not created."""
    if not Path(path).exists():
        return False
    try:
        with exclusive_lock(path):
            return False
    except LockHeldError:
        return True
