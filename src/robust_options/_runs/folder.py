"""A run folder on disk: its ``run.json``, its lock, its checkpoints (:class:`RunFolder`).

Light to import (no torch, no SB3): the CLI and the sweeps read statuses with it.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from robust_options._io import (
    LockHeldError,
    exclusive_lock,
    is_temporary,
    lock_is_held,
    remove_temporaries,
    write_json_atomic,
)
from robust_options._runs.errors import RunFolderError

__all__ = ["Checkpoint", "RunFolder", "latest_checkpoint", "run_status"]

LOCK_NAME = ".lock"
RUN_JSON = "run.json"
_CHECKPOINT = re.compile(r"^model_state_(\d+)_steps\.pkl$")
#: A checkpoint file's steps, in its name (``model_100_steps.zip``: 100).
STEPS_IN_NAME = re.compile(r"_(\d+)_steps\.(zip|pkl)$")

#: A complete checkpoint: ``(steps, {"model": zip, "state": pkl[, "replay_buffer": pkl]})``.
Checkpoint = tuple[int, dict[str, Path]]


def _status_of(run: dict[str, Any] | None, alive: Callable[[], bool]) -> str:
    """The status of ``run`` (``run.json``'s contents, ``None``: absent); ``alive`` says whether its lock is held."""
    if run is None:
        return "absent"
    status = str(run.get("status", "running"))
    if status == "running" and not alive():
        return "interrupted"
    return status if status in ("running", "interrupted", "finished") else "interrupted"


class RunFolder:
    """The folder of one training run (``RunConfig.out``; see :mod:`robust_options.runs` for its files).

    Reading (:meth:`status`, :meth:`latest_checkpoint`, :meth:`read_run`) changes nothing. Training
    holds :meth:`lock` first, checks the request with :meth:`prepare`, and only then changes the
    folder (:meth:`clear`, :meth:`remove_temporaries`, :meth:`write_run`, ...).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"

    @property
    def checkpoints(self) -> Path:
        """``DIR/checkpoints``."""
        return self.path / "checkpoints"

    # ------------------------------------------------------------------ reading
    def read_run(self) -> dict[str, Any] | None:
        """``run.json``'s contents (``None``: there is none); :class:`RunFolderError` if it is not JSON."""
        path = self.path / RUN_JSON
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError) as error:
            raise RunFolderError(f"{path} is not readable JSON ({error})", field="out") from error

    def is_locked(self) -> bool:
        """Whether a process holds the folder's lock (``DIR/.lock``): a training process is alive."""
        return lock_is_held(self.path / LOCK_NAME)

    def status(self) -> str:
        """``"absent"`` (no ``run.json``), ``"running"``, ``"interrupted"`` or ``"finished"``.

        A ``run.json`` saying ``running`` whose lock no process holds reads as ``"interrupted"``: the
        training process died (killed, out of memory, power loss) before it could say so.
        """
        return _status_of(self.read_run(), alive=self.is_locked)

    def latest_checkpoint(self) -> Checkpoint | None:
        """The complete checkpoint with the most steps: ``(steps, {"model", "state"[, "replay_buffer"]})``.

        A checkpoint is complete when its state file (written last) and its model are there.
        """
        folder = self.checkpoints
        found: list[Checkpoint] = []
        if folder.is_dir():
            for path in folder.iterdir():
                match = _CHECKPOINT.match(path.name)
                if not match:
                    continue
                steps = int(match.group(1))
                files = {"model": folder / f"model_{steps}_steps.zip", "state": path}
                buffer = folder / f"model_replay_buffer_{steps}_steps.pkl"
                if buffer.is_file():
                    files["replay_buffer"] = buffer
                if files["model"].is_file():
                    found.append((steps, files))
        return max(found, key=lambda item: item[0]) if found else None

    # ------------------------------------------------------------------ claiming
    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the folder's lock for the block, making the folder (and its parents) if need be.

        :class:`RunFolderError` (``field`` ``"out"``) if the path is a file, cannot be made, or
        another process holds the lock. The lock comes before anything in the folder is read: of
        two processes asked for one folder (two ``--overwrite`` at once), one trains and the other
        is refused; neither writes into the other's run.

        An exception from the block leaves things as they were found: the folders this call made
        are removed again (if they hold nothing but the lock), and so is a lock file it made in a
        folder of the user's that a refusal left without ``run.json`` (a run folder keeps its lock
        file: another process may be about to take it).
        """
        out = self.path
        if out.exists() and not out.is_dir():
            raise RunFolderError(f"{out} exists and is not a directory", field="out")
        made = _first_missing(out)
        try:
            out.mkdir(parents=True, exist_ok=True)  # the lock lives in the folder
        except OSError as error:
            raise RunFolderError(f"cannot create {out} ({error.strerror or error})", field="out") from None
        lock_made = not (out / LOCK_NAME).exists()
        with contextlib.ExitStack() as held:
            try:
                held.enter_context(exclusive_lock(out / LOCK_NAME))
            except LockHeldError:
                raise RunFolderError(f"another process is training in {out}", field="out") from None
            try:
                yield
            except BaseException as error:
                if made is not None:
                    _remove_made(out, made)
                elif lock_made and isinstance(error, RunFolderError) and not (out / RUN_JSON).exists():
                    (out / LOCK_NAME).unlink(missing_ok=True)
                raise

    def prepare(self, *, resume: bool, overwrite: bool) -> str:
        """Check the folder against the request, changing nothing; return its status (:meth:`status`).

        Called with the folder's lock held (:meth:`lock`): no other process trains there, so a
        ``run.json`` saying ``running`` is an interrupted run. The lock file and the temporary files of
        interrupted writes are the tool's own, and do not make a folder a user's. ``resume`` needs a
        run that is not finished, with a complete checkpoint; otherwise a folder with files must be
        a run folder (``run.json``), replaced only with ``overwrite``. :class:`RunFolderError`
        (``field`` ``"out"``) if the folder refuses.
        """
        out = self.path
        status = _status_of(self.read_run(), alive=lambda: False)
        if resume:
            if status == "absent":
                raise RunFolderError(f"{out} holds no run to resume (no run.json)", field="out")
            if status == "finished":
                raise RunFolderError(
                    f"the run in {out} is finished; nothing to resume (--overwrite starts it again)", field="out"
                )
            if self.latest_checkpoint() is None:
                raise RunFolderError(
                    f"the run in {out} has no complete checkpoint to resume from "
                    "(was it trained with --checkpoint-freq 0?); --overwrite starts it again",
                    field="out",
                )
            return status
        entries = sorted(p.name for p in out.iterdir() if p.name != LOCK_NAME and not is_temporary(p.name))
        shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
        if entries and status == "absent":
            raise RunFolderError(
                f"{out} holds files ({shown}) but no run.json, so it is not a run folder; --overwrite only "
                "clears run folders: choose another --out",
                field="out",
            )
        if entries and not overwrite:
            raise RunFolderError(
                f"{out} already holds a {status} run ({shown}); pass --overwrite to replace it"
                + (" or --resume to continue it" if status == "interrupted" else ""),
                field="out",
            )
        return status

    # ------------------------------------------------------------------ writing (with the lock held)
    def write_run(self, run: dict[str, Any]) -> None:
        """Write ``run.json``, atomically."""
        write_json_atomic(self.path / RUN_JSON, run)

    def clear(self) -> None:
        """Empty the folder but for its lock (held by this process), ``run.json`` last.

        Interrupted half way, the folder is still a run folder (its ``run.json`` says so), which
        ``--overwrite`` clears again.
        """
        paths = sorted(self.path.iterdir(), key=lambda path: path.name == RUN_JSON)
        for path in paths:
            if path.name == LOCK_NAME:
                continue
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()

    def remove_temporaries(self) -> None:
        """Remove the temporary files of writes killed half way (in the folder and its checkpoints)."""
        for folder in (self.path, self.checkpoints):
            remove_temporaries(folder)  # no process writes here but the lock's holder

    def drop_checkpoints_after(self, steps: int) -> None:
        """Remove checkpoints past ``steps`` (the one resumed from): the resumed run writes them again, identically."""
        if not self.checkpoints.is_dir():
            return
        for path in self.checkpoints.iterdir():
            match = STEPS_IN_NAME.search(path.name)
            if match and int(match.group(1)) > steps:
                path.unlink()


def _first_missing(out: Path) -> Path | None:
    """The outermost of ``out`` and its parents that does not exist (``None``: ``out`` exists)."""
    missing = None
    for path in (out, *out.parents):
        if path.exists():
            break
        missing = path
    return missing


def _remove_made(out: Path, made: Path) -> None:
    """Remove ``out`` and its parents up to ``made`` (made by :meth:`RunFolder.lock`) if they hold only the lock."""
    if any(path.name != LOCK_NAME for path in out.iterdir()):
        return
    (out / LOCK_NAME).unlink(missing_ok=True)
    for path in (out, *out.parents):
        with contextlib.suppress(OSError):  # not empty: something else was put there meanwhile
            path.rmdir()
        if path == made:
            break


def run_status(out: str | os.PathLike[str]) -> str:
    """``"absent"`` (no ``run.json``), ``"running"``, ``"interrupted"`` or ``"finished"`` (:meth:`RunFolder.status`).

    A ``run.json`` saying ``running`` whose lock (``DIR/.lock``) no process holds reads as
    ``"interrupted"``: the training process died (killed, out of memory, power loss) before it
    could say so.
    """
    return RunFolder(out).status()


def latest_checkpoint(out: str | os.PathLike[str]) -> Checkpoint | None:
    """The complete checkpoint with the most steps: ``(steps, {"model", "state"[, "replay_buffer"]})``."""
    return RunFolder(out).latest_checkpoint()
