"""Training runs in a folder: start, checkpoint, interrupt, resume; what ``robust-options train`` runs.

A run folder (``RunConfig.out``) holds:

* ``run.json``: the configuration, versions and ``status`` (``running``, ``interrupted``,
  ``finished``), rewritten atomically at each change;
* ``eval.csv``: one row per periodic robust evaluation (:class:`~robust_options.eval.RobustEvalCallback`);
* ``logs/``: SB3's logger output, ``progress.csv`` (a resumed run writes
  ``progress_from_<steps>.csv``) and tensorboard event files in ``logs/tensorboard/`` when
  tensorboard is installed;
* ``checkpoints/model_<steps>_steps.zip`` with, for resuming, ``model_replay_buffer_<steps>_steps.pkl``
  (off-policy algorithms) and ``model_state_<steps>_steps.pkl`` (random generator states, the
  training env's state, the evaluation schedule); the state file is written last, so a checkpoint
  without one is incomplete and never resumed from;
* ``model.zip``: the final model (or, for an interrupted run, the model when it stopped);
* ``best_model.zip`` and ``best_model.json``: the model of the evaluation with the best worst-case
  success rate (:func:`~robust_options.eval.callbacks.worst_case_score`; ties keep the earlier),
  and which evaluation that was (runs that evaluate only).

Every file is written atomically (:mod:`robust_options._io`).

**Checkpoints are taken where training can be resumed exactly.** For an SB3 off-policy algorithm
(SAC, ROSAC) a checkpoint is saved at the start of a rollout: the previous step's transition is
stored, its gradient steps are done and ``_last_obs`` is the observation the next action is chosen
from. The episode in progress is saved with it (the training env objects are pickled, with their
``np_random``, which the adversaries draw from), and so are the python, numpy and torch global
generator states and the action space's generator (SB3's warm-up actions). Resuming loads all of
it and calls ``learn(..., reset_num_timesteps=False)``, so a resumed run takes the same actions,
samples the same batches and writes the same evaluation rows and parameters as an uninterrupted
one, on CPU (``tests/test_runs.py`` checks equality). For AROSAC, DAGGER and NAIVE a checkpoint is
saved after a whole iteration (``model.at_resumable_point``), with every subtask SAC's replay
buffer, optimiser states and step counters, and resumes exactly too; so do MADDPG and PAIRED. A
model that does not say it saves all its training state (``saves_all_training_state``: an
AROSAC-family model saved before 2026-12-21, another package's algorithm) resumes with a warning
and ``"exact": false`` in ``resumed``.

**Ctrl-C** (SIGINT, when ``train_run`` runs in the main thread): the first one finishes the current
step, saves a checkpoint there (if checkpoints are on), ``model.zip``, sets ``status`` to
``interrupted`` and raises :class:`KeyboardInterrupt`; a second one stops at once (``model.zip`` is
then the model as it was; resuming goes back to the latest checkpoint).

**What ``--resume`` trusts.** A checkpoint is three files: the SB3 model zip, the replay buffer
and the state file (pickles, as SB3's own replay buffer file is). Resuming reads them without
running code from the folder (:mod:`robust_options._safe_pickle`: only classes and data of the
packages a run is built from, and of the run's own env, are read; a file naming anything else
is refused); the zip and the buffer must be the very files saved with the state file (the
SHA-256 it records), and the state file must be this run's (algorithm, env, seed and
hyperparameters as ``run.json`` says). A damaged or foreign file is refused with its name.

**Is a run alive?** ``train_run`` holds an exclusive lock on ``DIR/.lock`` (``filelock``: an
``flock`` on POSIX) while it runs; the operating system drops it when the process ends, however it
ends. :func:`run_status` reads a ``running`` run whose lock is free as ``interrupted`` (the process
died without saying so).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import os
import pickle
import platform
import random
import re
import shutil
import signal
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import filelock
import numpy as np

from robust_options._io import atomic_write, is_temporary, remove_temporaries, save_model_atomic, write_json_atomic
from robust_options.envs.registry import EnvTable

__all__ = [
    "RunConfig",
    "RunConfigError",
    "RunFolderError",
    "latest_checkpoint",
    "run_status",
    "train_run",
]

# Short name -> env id, a live view of the env table (robust_options.envs.registry).
SHORT_ENV_NAMES = EnvTable(lambda info: info.id, key=lambda info: info.short_name)
ADVERSARIES = ("random", "mcts", "exhaustive")
STATE_VERSION = 1
_LOCK_NAME = ".lock"
_CHECKPOINT = re.compile(r"^model_state_(\d+)_steps\.pkl$")


class RunConfigError(ValueError):
    """A run's configuration cannot be trained (unknown env, an algorithm that cannot be built on it)."""


class RunFolderError(ValueError):
    """The run folder refuses the request (it holds another run, nothing to resume, ...); nothing was changed.

    ``differences``: for a resume asked with another configuration, ``(key, run's, asked)`` for each
    differing setting, ``key`` dotted into nested records (``eval.adversary_kwargs.mcts.n_parallel``).
    """

    def __init__(self, message: str, differences: Sequence[tuple[str, Any, Any]] = ()) -> None:
        super().__init__(message)
        self.differences = list(differences)


def _differences(before: Any, after: Any, key: str) -> list[tuple[str, Any, Any]]:
    """The settings where two records differ, dotted down to the differing leaves."""
    if isinstance(before, dict) and isinstance(after, dict):
        keys = list(dict.fromkeys([*before, *after]))
        return [item for name in keys for item in _differences(before.get(name), after.get(name), f"{key}.{name}")]
    return [] if before == after else [(key, before, after)]


@dataclass
class RunConfig:
    """Everything that defines a training run (what ``robust-options train`` takes).

    Attributes:
        env: ``rooms``, ``grid``, ``f110`` or a registered Gymnasium id.
        algo: a registered algorithm name (:mod:`robust_options.algos.registry`).
        steps: environment steps to train for (in all, across resumes).
        seed: random seed.
        env_kwargs: env constructor kwargs.
        hyperparameters: overrides of the registry's defaults for the env.
        eval_freq: evaluate every this many env steps (``None``: ``steps // 20``; 0: never).
        eval_episodes, eval_length, eval_adversaries, eval_seed: the periodic evaluation
            (``eval_length`` ``None``: the paper's for the env).
        mcts_simulations, mcts_parallel: the MCTS adversary's budget and batch (16 simulations at once by
            default: an evaluation of 100 Rooms tasks took 1.7 s against 8.6 s one at a time).
        checkpoint_freq: checkpoint every this many env steps (``None``: ``steps // 10``; 0: never).
        threads: torch threads (``None``: every CPU this process may use,
            :func:`robust_options.algos.default_threads`).
        progress: show SB3's progress bar.
        verbose: SB3 verbosity (0, 1, 2).
        tensorboard: tensorboard logs: ``None`` when tensorboard is installed, ``True`` required,
            ``False`` off.
        out: the run folder (``None``: ``runs/<env>_<algo>_s<seed>``).
        command: the command line recorded in ``run.json``.
    """

    env: str
    algo: str
    steps: int
    seed: int = 0
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    eval_freq: int | None = None
    eval_episodes: int = 100
    eval_length: int | None = None
    eval_adversaries: list[str] = field(default_factory=lambda: ["random", "mcts"])
    eval_seed: int = 0
    mcts_simulations: int = 1000
    mcts_parallel: int = 16
    checkpoint_freq: int | None = None
    threads: int | None = None
    progress: bool = True
    verbose: int = 0
    tensorboard: bool | None = None
    out: Path | None = None
    command: list[str] = field(default_factory=list)

    @property
    def run_dir(self) -> Path:
        """``out``, or the default ``runs/<env>_<algo>_s<seed>``."""
        if self.out is not None:
            return Path(self.out)
        return Path("runs") / f"{self.env.lower().replace('/', '_')}_{self.algo.lower()}_s{self.seed}"

    @property
    def resolved_eval_freq(self) -> int:
        """``eval_freq``, with ``None`` meaning ``steps // 20`` (at least 1)."""
        return max(self.steps // 20, 1) if self.eval_freq is None else self.eval_freq

    @property
    def resolved_checkpoint_freq(self) -> int:
        """``checkpoint_freq``, with ``None`` meaning ``steps // 10`` (at least 1)."""
        return max(self.steps // 10, 1) if self.checkpoint_freq is None else self.checkpoint_freq

    def check(self) -> None:
        """``ValueError`` naming the field for values no run can take."""
        from robust_options._validation import MAX_STEPS, integer, positive_int

        positive_int(self.steps, "steps", maximum=MAX_STEPS)
        positive_int(self.eval_episodes, "eval_episodes")
        positive_int(self.eval_length, "eval_length", allow_none=True)
        positive_int(self.mcts_simulations, "mcts_simulations")
        positive_int(self.mcts_parallel, "mcts_parallel")
        positive_int(self.threads, "threads", allow_none=True)
        for name in ("eval_freq", "checkpoint_freq"):
            positive_int(getattr(self, name), name, minimum=0, allow_none=True)
        integer(self.seed, "seed")
        if not self.eval_adversaries or any(a not in ADVERSARIES for a in self.eval_adversaries):
            raise ValueError(f"eval_adversaries must list some of {ADVERSARIES}, got {self.eval_adversaries!r}")
        if self.verbose not in (0, 1, 2):
            raise ValueError(f"verbose must be 0, 1 or 2, got {self.verbose!r}")
        if self.tensorboard not in (None, True, False):
            raise ValueError(f"tensorboard must be None, True or False, got {self.tensorboard!r}")


# ---------------------------------------------------------------------------------- run folder state
def run_status(out: str | os.PathLike[str]) -> str:
    """``"absent"`` (no ``run.json``), ``"running"``, ``"interrupted"`` or ``"finished"``.

    A ``run.json`` saying ``running`` whose lock (``DIR/.lock``) no process holds reads as
    ``"interrupted"``: the training process died (killed, out of memory, power loss) before it
    could say so.
    """
    out = Path(out)
    return _status_of(_read_run_json(out), alive=lambda: _lock_is_held(out))


def _status_of(run: dict[str, Any] | None, alive: Callable[[], bool]) -> str:
    """The status of ``run`` (``run.json``'s contents, ``None``: absent); ``alive`` says whether its lock is held."""
    if run is None:
        return "absent"
    status = str(run.get("status", "running"))
    if status == "running" and not alive():
        return "interrupted"
    return status if status in ("running", "interrupted", "finished") else "interrupted"


def latest_checkpoint(out: str | os.PathLike[str]) -> tuple[int, dict[str, Path]] | None:
    """The complete checkpoint with the most steps: ``(steps, {"model", "state"[, "replay_buffer"]})``."""
    folder = Path(out) / "checkpoints"
    found: list[tuple[int, dict[str, Path]]] = []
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


def _read_run_json(out: Path) -> dict[str, Any] | None:
    import json

    path = out / "run.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise RunFolderError(f"out: {path} is not readable JSON ({error})") from error


def _lock_is_held(out: Path) -> bool:
    path = out / _LOCK_NAME
    if not path.exists():
        return False
    lock = filelock.FileLock(path, timeout=0)
    try:
        lock.acquire()
    except filelock.Timeout:
        return True
    lock.release()
    return False


@contextlib.contextmanager
def _run_lock(out: Path) -> Iterator[None]:
    """Hold ``DIR/.lock`` exclusively for the block (see :func:`run_status`)."""
    lock = filelock.FileLock(out / _LOCK_NAME, timeout=0)
    try:
        lock.acquire()
    except filelock.Timeout:
        raise RunFolderError(f"out: another process is training in {out}") from None
    try:
        yield
    finally:
        lock.release()


def _prepare_folder(out: Path, *, resume: bool, overwrite: bool) -> str:
    """Check the folder against the request (changing nothing); return its status.

    Called with the folder's lock held (:func:`train_run`): no other process trains there, so a
    ``run.json`` saying ``running`` is an interrupted run. The lock file and the temporary files of
    interrupted writes are the tool's own, and do not make a folder a user's.
    """
    status = _status_of(_read_run_json(out), alive=lambda: False)
    if resume:
        if status == "absent":
            raise RunFolderError(f"out: {out} holds no run to resume (no run.json)")
        if status == "finished":
            raise RunFolderError(f"out: the run in {out} is finished; nothing to resume (--overwrite starts it again)")
        if latest_checkpoint(out) is None:
            raise RunFolderError(
                f"out: the run in {out} has no complete checkpoint to resume from "
                "(was it trained with --checkpoint-freq 0?); --overwrite starts it again"
            )
        return status
    entries = sorted(p.name for p in out.iterdir() if p.name != _LOCK_NAME and not is_temporary(p.name))
    shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
    if entries and status == "absent":
        raise RunFolderError(
            f"out: {out} holds files ({shown}) but no run.json, so it is not a run folder; --overwrite only "
            "clears run folders: choose another --out"
        )
    if entries and not overwrite:
        what = f"a {status} run"
        raise RunFolderError(
            f"out: {out} already holds {what} ({shown}); pass --overwrite to replace it"
            + (" or --resume to continue it" if status == "interrupted" else "")
        )
    return status


def _clear_folder(out: Path) -> None:
    """Empty a run folder but for its lock (held by this process), ``run.json`` last.

    Interrupted half way, the folder is still a run folder (its ``run.json`` says so), which
    ``--overwrite`` clears again.
    """
    paths = sorted(out.iterdir(), key=lambda path: path.name == "run.json")
    for path in paths:
        if path.name == _LOCK_NAME:
            continue
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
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
    """Remove ``out`` and its parents up to ``made`` (made by this call) if they hold nothing but the lock."""
    if any(path.name != _LOCK_NAME for path in out.iterdir()):
        return
    (out / _LOCK_NAME).unlink(missing_ok=True)
    for path in (out, *out.parents):
        with contextlib.suppress(OSError):  # not empty: something else was put there meanwhile
            path.rmdir()
        if path == made:
            break


# ---------------------------------------------------------------------------------- building
def resolve_env_id(name: str) -> str:
    """``rooms``/``grid``/``f110`` or a registered Gymnasium id -> the id; :class:`RunConfigError` otherwise."""
    import gymnasium as gym

    import robust_options  # noqa: F401  (registers the envs)

    env_id = SHORT_ENV_NAMES.get(str(name).lower(), str(name))
    if env_id not in gym.registry:
        raise RunConfigError(
            f"env: unknown environment {name!r}; use one of {', '.join(SHORT_ENV_NAMES)} or a registered id "
            f"such as {', '.join(SHORT_ENV_NAMES.values())}"
        )
    return env_id


def _make_env(env_id: str, env_kwargs: dict[str, Any]):
    import gymnasium as gym

    from robust_options.envs.core import get_multitask_env

    if "max_episode_steps" in env_kwargs and env_kwargs["max_episode_steps"] is None:
        # gymnasium.make reads None as "the registered cap"; -1 is its "no cap".
        raise RunConfigError(
            "env_kwargs: max_episode_steps=None keeps the registered cap; max_episode_steps=-1 lifts it"
        )
    try:
        env = gym.make(env_id, **env_kwargs)
    except (ImportError, TypeError, ValueError, gym.error.Error) as error:
        raise RunConfigError(f"env: could not make {env_id} with env_kwargs {env_kwargs}: {error}") from error
    try:
        get_multitask_env(env)
    except TypeError:
        env.close()
        raise RunConfigError(
            f"env: {env_id} is not a multi-task env (robust_options.envs.core.MultiTaskEnv); the algorithms "
            f"here train options on one, such as {', '.join(SHORT_ENV_NAMES.values())}"
        ) from None
    return env


def learning_rate_schedule(value: Any) -> Any:
    """A ``learning_rate`` as the algorithms take it: a number as it is, a schedule written as data
    (:func:`robust_options.algos.schedules.schedule_from_data`) as SB3's ``LinearSchedule``."""
    from robust_options.algos.schedules import schedule_from_data

    try:
        return schedule_from_data(value)
    except (TypeError, ValueError) as error:
        raise RunConfigError(f"--set: {error}") from None


def _build_model(spec: Any, env: Any, env_id: str, seed: int, verbose: int, hyperparameters: dict[str, Any]):
    import gymnasium as gym

    errors = (TypeError, ValueError, AssertionError, KeyError)
    # A copy: SB3 fills nested dicts (policy_kwargs) in place, which would change the registry's defaults.
    given = copy.deepcopy(hyperparameters)
    if "learning_rate" in given:
        given["learning_rate"] = learning_rate_schedule(given["learning_rate"])
    try:
        return spec.make(env, seed=seed, verbose=verbose, **given)
    except errors as error:
        failure = error
    try:  # is it the overrides, or does the algorithm not take this env at all?
        spec.make(env, seed=seed, verbose=0, **copy.deepcopy(spec.hyperparameters(env_id)))
    except errors as plain:
        hint = ""
        if isinstance(env.action_space, gym.spaces.Discrete):
            hint = (
                "; the registered algorithms all act in continuous (Box) action spaces: a finite env "
                "(robust_options.envs.finite, such as RobustGridRooms-v0) is solved by the solvers of "
                "robust_options.algos.tabular (value_iteration, robust_q_learning), not through this command"
            )
        raise RunConfigError(
            f"env: {spec.name} cannot train on {env_id} ({env.action_space} actions): {plain}{hint}"
        ) from plain
    raise RunConfigError(f"--set: could not build {spec.name} with hyperparameters {hyperparameters}: {failure}") from (
        failure
    )


def _check_learnable(model: Any, hyperparameters: dict[str, Any]) -> None:
    """Catch hyperparameter values SB3 only trips over inside ``learn`` (e.g. a string learning rate)."""
    schedule = getattr(model, "lr_schedule", None)
    if callable(schedule):
        try:
            value = float(schedule(1.0))
        except (TypeError, ValueError) as error:
            raise RunConfigError(f"--set: learning_rate must be a number or a schedule, got {error}") from error
        if not np.isfinite(value) or value <= 0:
            raise RunConfigError(f"--set: learning_rate must be positive and finite, got {value}")


def code_version() -> dict[str, Any]:
    """The git commit of the library's source tree and whether it differs from it (``None``: not a git checkout).

    An installed wheel has no repository beside it; an editable install of a clone does, and a run
    then records exactly which code trained it.
    """
    import subprocess

    source = Path(__file__).resolve().parent
    try:
        top, commit = subprocess.run(
            ["git", "-C", str(source), "rev-parse", "--show-toplevel", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.split()
        if Path(top).resolve() / "src" / "robust_options" != source:
            return {"commit": None, "dirty": None}  # an install inside some other repository
        status = subprocess.run(
            ["git", "-C", str(source), "status", "--porcelain", "--untracked-files=no", "--", "."],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError, ValueError):  # no git, not a repository, odd output
        return {"commit": None, "dirty": None}
    return {"commit": commit or None, "dirty": bool(status.strip())}


def _versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    from robust_options import __version__

    return {
        "robust_options": __version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
    }


def _machine() -> dict[str, Any]:
    """The machine a run trains on: results depend on it (``precision="auto"`` takes bfloat16 only
    where the CPU multiplies it natively), so a run's record says which it was."""
    import torch

    from robust_options.algos.policies import fast_bf16_available

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo") as file:
            cpu = next((line.split(":", 1)[1].strip() for line in file if line.startswith("model name")), cpu)
    return {
        "cpu": cpu,
        "cpus": os.cpu_count(),
        "fast_bf16": fast_bf16_available("cpu"),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }


def _tensorboard_available() -> bool:
    try:
        import tensorboard  # noqa: F401
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401
    except ImportError:
        return False
    return True


def _use_tensorboard(requested: bool | None) -> bool:
    available = _tensorboard_available()
    if requested and not available:
        raise RunConfigError("tensorboard: tensorboard is not installed (pip install tensorboard), drop --tensorboard")
    return available if requested is None else bool(requested)


def _configure_logger(model: Any, out: Path, tensorboard: bool, verbose: int, start: int) -> list[str]:
    """SB3's logger writing ``DIR/logs/progress.csv`` (``progress_from_<start>.csv`` when resumed) and tensorboard."""
    from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat, make_output_format

    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    name = "progress.csv" if start == 0 else f"progress_from_{start}.csv"
    formats = [make_output_format("stdout", str(logs))] if verbose >= 1 else []
    formats.append(CSVOutputFormat(str(logs / name)))
    if tensorboard:
        formats.append(TensorBoardOutputFormat(str(logs / "tensorboard")))
    model.set_logger(Logger(folder=str(logs), output_formats=formats))
    return ["csv", *(["tensorboard"] if tensorboard else [])]


# ---------------------------------------------------------------------------------- resumable state
def _training_envs(model: Any) -> list[Any] | None:
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = model.get_env() if hasattr(model, "get_env") else None
    return list(env.envs) if isinstance(env, DummyVecEnv) else None


def _pickle_envs(envs: list[Any]) -> bytes:
    """The training envs (wrappers included), with any adversary that cannot be pickled swapped out meanwhile.

    The adversary is the algorithm's (ROSAC re-installs its own at ``learn``); the env's ``np_random``,
    which every adversary draws from, is saved with the env.
    """
    from robust_options.envs.core import get_multitask_env

    saved = []
    for env in envs:
        multitask = get_multitask_env(env)
        saved.append((multitask, multitask.adversary))
        try:
            pickle.dumps(multitask.adversary)
        except (TypeError, AttributeError, pickle.PicklingError):
            multitask.set_adversary(None)
    try:
        return pickle.dumps(envs, protocol=pickle.HIGHEST_PROTOCOL)
    finally:
        for multitask, adversary in saved:
            multitask.set_adversary(adversary)


def _env_packages(env_id: str) -> tuple[str, ...]:
    """The modules of the run's env and of its registered wrappers: installed code, which a
    checkpoint's pickles may name besides robust-options' own (:mod:`robust_options._safe_pickle`)."""
    import gymnasium

    spec = gymnasium.spec(env_id)
    points = [spec.entry_point, *(wrapper.entry_point for wrapper in spec.additional_wrappers)]
    modules = [point.split(":")[0] if isinstance(point, str) else getattr(point, "__module__", "") for point in points]
    return tuple(module for module in modules if module)


def _sha256(path: Path) -> str:
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _load_checkpoint(
    spec: Any, env: Any, env_id: str, files: dict[str, Path], run: dict[str, Any], *, where: str
) -> tuple[Any, dict[str, Any]]:
    """The model of a checkpoint (its replay buffer and training envs restored) and its state file's contents.

    Nothing in the folder can run code (:mod:`robust_options._safe_pickle`); the model zip and the
    replay buffer must be the files saved with the state file (their SHA-256), and the state file
    that of this run. ``RunFolderError`` naming the file otherwise, a damaged one included.
    """
    import hashlib
    import io
    import zipfile

    from robust_options import _safe_pickle
    from robust_options.eval.rollouts import jsonable

    packages = _env_packages(env_id)
    refusal = "; --overwrite starts the run again (docs/cli.md, 'What --resume trusts')"
    try:
        state = _safe_pickle.load(files["state"], packages=packages)
        if not isinstance(state, dict) or "rng" not in state:
            raise RunFolderError(f"resume: {files['state']} is not a checkpoint's state file{refusal}")
        for key, value in (state.get("run") or {}).items():
            if jsonable(value) != run.get(key):
                raise RunFolderError(
                    f"resume: {files['state']} belongs to another run ({key}: {value!r}, run.json: "
                    f"{run.get(key)!r}){refusal}"
                )
        contents = {}
        for name in ("model", "replay_buffer"):
            if name not in files:
                continue
            contents[name] = files[name].read_bytes()
            saved = (state.get("sha256") or {}).get(name)
            if saved is not None and saved != hashlib.sha256(contents[name]).hexdigest():
                raise RunFolderError(
                    f"resume: {files[name]} is not the file saved with {files['state'].name} (its SHA-256 "
                    f"differs): it was replaced or damaged{refusal}"
                )
        _safe_pickle.check_model_zip(contents["model"], packages=packages, source=str(files["model"]))
        model = spec.load(io.BytesIO(contents["model"]), env=env, force_reset=False)
        if "replay_buffer" in contents:
            _safe_pickle.check_loads(contents["replay_buffer"], packages=packages, source=str(files["replay_buffer"]))
            model.load_replay_buffer(io.BytesIO(contents["replay_buffer"]))
        elif getattr(model, "replay_buffer", None) is not None:
            raise RunFolderError(f"resume: {where} lacks its replay buffer{refusal}")
        if state.get("envs") is not None:
            model.get_env().envs = _safe_pickle.loads(state["envs"], packages=packages, source=str(files["state"]))
        if state["rng"].get("action_noise") is not None:
            state["rng"]["action_noise"] = _safe_pickle.loads(
                state["rng"]["action_noise"], packages=packages, source=str(files["state"])
            )
    except RunFolderError:
        raise
    except _safe_pickle.UntrustedPickleError as error:
        raise RunFolderError(f"resume: {error}{refusal}") from None
    except (OSError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError, ValueError, KeyError, TypeError,
            AttributeError, IndexError, ImportError) as error:  # fmt: skip
        raise RunFolderError(f"resume: {where} cannot be read ({type(error).__name__}: {error}){refusal}") from None
    return model, state


def _rng_state(model: Any) -> dict[str, Any]:
    import torch

    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002 - SB3's buffers draw from the global generator
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
    }
    space_rng = getattr(getattr(model, "action_space", None), "_np_random", None)
    state["action_space"] = None if space_rng is None else space_rng.bit_generator.state
    noise = getattr(model, "action_noise", None)
    state["action_noise"] = None if noise is None else pickle.dumps(noise)
    return state


def _restore_rng_state(model: Any, state: dict[str, Any]) -> None:
    import torch

    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    torch.set_rng_state(state["torch"])
    if state.get("cuda") is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    if state.get("action_space") is not None:
        model.action_space.np_random.bit_generator.state = state["action_space"]
    if state.get("action_noise") is not None:
        model.action_noise = state["action_noise"]  # read by _load_checkpoint (safely)


class _StopRequest:
    """Set by the first Ctrl-C; the checkpoint callback stops training at the next resumable point."""

    def __init__(self) -> None:
        self.requested = False

    @contextlib.contextmanager
    def handling_sigint(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield  # signals reach the main thread only: a KeyboardInterrupt there is handled as a hard stop
            return
        previous = signal.getsignal(signal.SIGINT)

        def handler(signum: int, frame: Any) -> None:
            self.requested = True
            signal.signal(signal.SIGINT, signal.default_int_handler)  # a second Ctrl-C stops at once
            print("\ninterrupt: stopping after this step and saving (Ctrl-C again to stop now)", flush=True)

        signal.signal(signal.SIGINT, handler)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)


def _checkpoint_callback(**kwargs: Any):
    from stable_baselines3.common.callbacks import BaseCallback

    class ResumableCheckpoint(BaseCallback):
        """Save a resumable checkpoint every ``save_freq`` env steps, where resuming is exact (see the module)."""

        def __init__(
            self, save_freq: int, folder: Path, stop: _StopRequest, eval_callback: Any, run: dict[str, Any]
        ) -> None:
            super().__init__()
            # What the state file says it belongs to, checked against run.json at a resume.
            self.identity = {key: run[key] for key in ("env_id", "algo", "seed", "hyperparameters")}
            self.save_freq = save_freq
            self.folder = folder
            self.stop = stop
            self.eval_callback = eval_callback
            self.saved: list[int] = []
            self.elapsed_before = 0.0
            self._started = time.perf_counter()

        def _init_callback(self) -> None:
            from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

            self._off_policy = isinstance(self.model, OffPolicyAlgorithm)
            self._next = self._following(int(self.model.num_timesteps))
            self._started = time.perf_counter()

        def _following(self, steps: int) -> int:
            return (steps // self.save_freq + 1) * self.save_freq if self.save_freq > 0 else -1

        def _resumable_point(self) -> None:
            steps = int(self.model.num_timesteps)
            if self.save_freq > 0 and (steps >= self._next or self.stop.requested) and steps not in self.saved:
                self.save(steps)
                self._next = self._following(steps)
            if self.stop.requested:
                raise KeyboardInterrupt

        def _on_rollout_start(self) -> None:
            if self._off_policy:
                self._resumable_point()

        def _on_step(self) -> bool:
            # Off-policy SB3 models resume exactly at a rollout's start; MADDPG and PAIRED say when.
            if not self._off_policy and getattr(self.model, "at_resumable_point", True):
                self._resumable_point()
            return True

        def _on_training_end(self) -> None:
            steps = int(self.model.num_timesteps)
            if self.save_freq > 0 and steps >= self._next and steps not in self.saved:
                self.save(steps)

        def save(self, steps: int) -> None:
            """Write ``model_<steps>_steps.zip``, the replay buffer and, last, the state file."""
            self.folder.mkdir(parents=True, exist_ok=True)
            model: Any = self.model
            written = {"model": self.folder / f"model_{steps}_steps.zip"}
            save_model_atomic(model, written["model"])
            if getattr(model, "replay_buffer", None) is not None:
                written["replay_buffer"] = self.folder / f"model_replay_buffer_{steps}_steps.pkl"
                with atomic_write(written["replay_buffer"], "wb") as handle:
                    model.save_replay_buffer(handle)
            envs = _training_envs(self.model) if self._off_policy else None
            state = {
                "version": STATE_VERSION,
                "run": self.identity,
                "sha256": {name: _sha256(path) for name, path in written.items()},
                "num_timesteps": steps,
                "rng": _rng_state(self.model),
                "envs": None if envs is None else _pickle_envs(envs),
                "eval_rows": None if self.eval_callback is None else len(self.eval_callback.rows),
                "wall_time_s": self.elapsed_before + time.perf_counter() - self._started,
            }
            with atomic_write(self.folder / f"model_state_{steps}_steps.pkl", "wb") as handle:
                pickle.dump(state, handle, protocol=pickle.HIGHEST_PROTOCOL)
            self.saved.append(steps)
            # Only the latest complete checkpoint needs its replay buffer (the largest file by far);
            # the older ones stay as models to evaluate.
            for path in self.folder.glob("model_replay_buffer_*_steps.pkl"):
                match = re.search(r"_(\d+)_steps\.pkl$", path.name)
                if match and int(match.group(1)) < steps:
                    path.unlink()

    return ResumableCheckpoint(**kwargs)


# ---------------------------------------------------------------------------------- training
_RESUME_KEYS = ("env_id", "env_kwargs", "algo", "seed", "hyperparameters", "eval", "checkpoint_freq")


def _record(config: RunConfig, env_id: str, spec_name: str, hyperparameters: dict[str, Any]) -> dict[str, Any]:
    from robust_options import __version__
    from robust_options.eval.evaluate import default_task_length
    from robust_options.eval.rollouts import jsonable

    adversary_kwargs = {}
    if "mcts" in config.eval_adversaries:
        adversary_kwargs["mcts"] = {"n_simulations": config.mcts_simulations, "n_parallel": config.mcts_parallel}
    return {
        "env": config.env,
        "env_id": env_id,
        "env_kwargs": jsonable(config.env_kwargs),
        "algo": spec_name,
        "seed": int(config.seed),
        "steps": int(config.steps),
        "hyperparameters": jsonable(hyperparameters),
        "version": __version__,
        "versions": _versions(),
        "code": code_version(),
        "machine": _machine(),
        "eval": {
            "freq": config.resolved_eval_freq,
            "episodes": config.eval_episodes,
            "length": config.eval_length or default_task_length(env_id),
            "adversaries": list(config.eval_adversaries),
            "seed": config.eval_seed,
            "adversary_kwargs": adversary_kwargs,
        },
        "checkpoint_freq": config.resolved_checkpoint_freq,
        "torch_threads": config.threads,  # None: every core the process may use (default_threads)
        "command": list(config.command),
    }


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def train_run(
    config: RunConfig,
    *,
    resume: bool = False,
    overwrite: bool = False,
    callbacks: Sequence[Any] = (),
    log: Callable[[str], None] | None = print,
) -> dict[str, Any]:
    """Train ``config`` in its run folder; return the final ``run.json`` contents.

    Args:
        config: the run.
        resume: continue the interrupted run in ``config.run_dir`` from its latest checkpoint to
            ``config.steps`` (its configuration must match, ``steps`` aside).
        overwrite: clear the run folder first (only a run folder: one with ``run.json``).
        callbacks: more SB3 callbacks, called after the evaluation and checkpoint ones.
        log: where progress lines go (``None``: nowhere).

    Raises:
        RunFolderError: the folder refuses the request; nothing was changed.
        RunConfigError: the env or algorithm cannot be built as configured.
        KeyboardInterrupt: after saving, on Ctrl-C (``run.json`` then says ``interrupted``).
    """
    try:
        config.check()
    except ValueError as error:
        raise RunConfigError(str(error)) from error
    if resume and overwrite:
        raise RunFolderError("resume: resume and overwrite exclude each other (one continues a run, one discards it)")
    out = config.run_dir
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"out: {out} exists and is not a directory")
    made = _first_missing(out)
    try:
        out.mkdir(parents=True, exist_ok=True)  # the lock lives in the folder
    except OSError as error:
        raise RunFolderError(f"out: cannot create {out} ({error.strerror or error})") from None
    # The lock comes before anything in the folder is read: of two processes asked for one folder
    # (two --overwrite at once), one trains and the other is refused; neither writes into the other's run.
    lock_made = not (out / _LOCK_NAME).exists()
    with _run_lock(out):
        try:
            return _train_locked(config, out, resume=resume, overwrite=overwrite, callbacks=callbacks, log=log)
        except BaseException as error:
            if made is not None:
                _remove_made(out, made)
            elif lock_made and isinstance(error, RunFolderError) and not (out / "run.json").exists():
                # A refused request leaves a folder of the user's as it was. A run folder keeps its
                # lock file: another process may be about to take it.
                (out / _LOCK_NAME).unlink(missing_ok=True)
            raise


def _train_locked(
    config: RunConfig,
    out: Path,
    *,
    resume: bool,
    overwrite: bool,
    callbacks: Sequence[Any],
    log: Callable[[str], None] | None,
) -> dict[str, Any]:
    """:func:`train_run`'s work, with the folder's lock held."""
    from stable_baselines3.common.callbacks import CallbackList

    from robust_options.algos.registry import get_algorithm
    from robust_options.eval.callbacks import BEST_MODEL, RobustEvalCallback
    from robust_options.eval.rollouts import jsonable

    say = log or (lambda _: None)
    env_id = resolve_env_id(config.env)
    try:
        spec = get_algorithm(config.algo)
    except ValueError as error:
        raise RunConfigError(str(error)) from error
    hyperparameters = spec.hyperparameters(env_id, **config.hyperparameters)
    tensorboard = _use_tensorboard(config.tensorboard)
    previous_status = _prepare_folder(out, resume=resume, overwrite=overwrite)
    previous = (_read_run_json(out) or {}) if resume else {}
    if resume:
        # The default frequencies follow --steps: a resume that raises --steps keeps the run's own.
        config = dataclasses.replace(
            config,
            eval_freq=previous.get("eval", {}).get("freq") if config.eval_freq is None else config.eval_freq,
            checkpoint_freq=previous.get("checkpoint_freq")
            if config.checkpoint_freq is None
            else config.checkpoint_freq,
        )
    run = _record(config, env_id, spec.name, hyperparameters)
    checkpoint = None
    if resume:
        differences = [
            item for key in _RESUME_KEYS for item in _differences(jsonable(previous.get(key)), run[key], key)
        ]
        if differences:
            details = "; ".join(f"{key}: run {before!r}, asked {after!r}" for key, before, after in differences)
            raise RunFolderError(f"resume: the run in {out} was configured differently ({details})", differences)
        checkpoint = latest_checkpoint(out)
        assert checkpoint is not None  # _prepare_folder checked
        # An iteration-based algorithm (AROSAC, PAIRED) stopped in its last iteration checkpoints at
        # that iteration's end, past the run's own --steps: resumed with its own command, it finishes.
        if config.steps < checkpoint[0] and config.steps != previous.get("steps"):
            raise RunFolderError(
                f"steps: {config.steps} is below the {checkpoint[0]} steps the run has trained already"
            )
        run["started"] = previous.get("started", _now())
        run["code_at_start"] = previous.get("code_at_start", previous.get("code"))
        run["machine_at_start"] = previous.get("machine_at_start", previous.get("machine"))
        resumed = {
            "from_steps": checkpoint[0],
            "at": _now(),
            "exact": True,
            "code": run["code"],
            "machine": run["machine"],
        }
        run["resumed"] = [*previous.get("resumed", []), resumed]

    import torch

    from robust_options.algos.policies import default_threads

    # Every core this process may use, unless told otherwise (torch's own default ignores affinity
    # and CPU quotas).
    torch.set_num_threads(config.threads or default_threads())
    env = _make_env(env_id, dict(config.env_kwargs))
    try:
        if checkpoint is None:
            model = _build_model(spec, env, env_id, config.seed, config.verbose, hyperparameters)
            state = None
        else:
            steps, files = checkpoint
            where = f"the checkpoint at {steps} steps in {out}"
            model, state = _load_checkpoint(spec, env, env_id, files, run, where=where)
            if state.get("envs") is None and not getattr(model, "saves_all_training_state", False):
                message = (
                    f"resume: {spec.name} continues from the checkpoint at {steps} steps, but maybe not exactly "
                    "as an uninterrupted run would: the model does not say that its checkpoint holds all its "
                    "training state (saves_all_training_state)"
                )
                warnings.warn(message, RuntimeWarning, stacklevel=2)
                run["resumed"][-1]["exact"] = False
                run.setdefault("warnings", []).append(message)
        _check_learnable(model, hyperparameters)
    except BaseException:
        env.close()
        raise

    # From here on the folder is changed.
    if previous_status != "absent" and not resume:
        _clear_folder(out)
    for folder in (out, out / "checkpoints"):
        remove_temporaries(folder)  # of writes killed half way: no process writes here but this one
    start = int(model.num_timesteps)
    run.update(status="running", num_timesteps=start)
    run.setdefault("started", _now())
    # At once: from here a kill leaves a run folder that --overwrite clears (or --resume continues).
    write_json_atomic(out / "run.json", run)
    stop = _StopRequest()
    run["logs"] = _configure_logger(model, out, tensorboard, config.verbose, start)
    warnings_: list[str] = []
    learning_starts = getattr(model, "learning_starts", None)
    if isinstance(learning_starts, (int, np.integer)) and learning_starts >= config.steps:
        message = (
            f"learning_starts={learning_starts} >= steps={config.steps}: the run collects experience but makes "
            "no gradient update (lower learning_starts with --set, or train for more steps)"
        )
        warnings.warn(message, RuntimeWarning, stacklevel=2)
        warnings_.append(message)
    if warnings_:
        run["warnings"] = [*run.get("warnings", []), *warnings_]

    eval_callback = None
    if run["eval"]["freq"] > 0:
        eval_callback = RobustEvalCallback(
            env_id,
            env_kwargs=config.env_kwargs,
            eval_freq=run["eval"]["freq"],
            length=run["eval"]["length"],
            adversaries=list(config.eval_adversaries),
            n_episodes=config.eval_episodes,
            seed=config.eval_seed,
            csv_path=out / "eval.csv",
            adversary_kwargs=run["eval"]["adversary_kwargs"],
            append=resume,
            best_model_save_path=out,
            verbose=1 if log is not None else 0,
        )
        if resume:
            eval_callback.keep_rows_until(start)
    saver = _checkpoint_callback(
        save_freq=run["checkpoint_freq"], folder=out / "checkpoints", stop=stop, eval_callback=eval_callback, run=run
    )
    if state is not None:
        saver.elapsed_before = float(state.get("wall_time_s", 0.0))
        saver.saved.append(start)
        if eval_callback is not None:
            eval_callback.wall_time_offset = saver.elapsed_before
    if resume:
        _drop_checkpoints_after(out / "checkpoints", start)
    chain = [c for c in (eval_callback, saver) if c is not None] + list(callbacks)

    run.update(status="running", num_timesteps=start)
    run.setdefault("started", _now())
    write_json_atomic(out / "run.json", run)
    started = time.perf_counter()
    if state is not None:
        _restore_rng_state(model, state["rng"])  # last: loading and building drew from the generators
    try:
        with stop.handling_sigint():
            if config.steps > start:
                model.learn(
                    total_timesteps=config.steps - start,
                    callback=CallbackList(chain),
                    progress_bar=config.progress,
                    reset_num_timesteps=checkpoint is None,
                )
    except KeyboardInterrupt:
        save_model_atomic(model, out / "model.zip")
        run.update(
            status="interrupted",
            num_timesteps=int(model.num_timesteps),
            interrupted=_now(),
            wall_time_s=round(saver.elapsed_before + time.perf_counter() - started, 3),
            latest_checkpoint=None if latest_checkpoint(out) is None else latest_checkpoint(out)[0],  # type: ignore[index]
        )
        write_json_atomic(out / "run.json", run)
        say(f"interrupted at {model.num_timesteps} steps; model saved to {out / 'model.zip'}")
        say(f"continue with: robust-options train --out {out} --resume")
        raise
    finally:
        env.close()
        if model.get_env() is not None:
            model.get_env().close()
    # Training is over: a Ctrl-C from here waits for the run to be recorded finished (exit 0), so
    # it never leaves a finished training saying "running" (which a resume would train again).
    stop.requested = False
    with stop.handling_sigint():
        save_model_atomic(model, out / "model.zip")
        run.update(
            status="finished",
            num_timesteps=int(model.num_timesteps),
            wall_time_s=round(saver.elapsed_before + time.perf_counter() - started, 3),
            finished=_now(),
        )
        if eval_callback is not None and eval_callback.rows:
            run["final_evaluation"] = jsonable(eval_callback.rows[-1])
        best = None if eval_callback is None else eval_callback.best
        if best is not None:
            run["best_model"] = {key: best[key] for key in ("timesteps", "score", "adversary", "selection_seed")}
        write_json_atomic(out / "run.json", run)
    if stop.requested:
        say("Ctrl-C came after training had ended: the run is finished and saved")
    if model.num_timesteps > config.steps:
        # AROSAC and its baselines, PAIRED: a learn call ends at an iteration's end, not mid-iteration.
        say(
            f"{spec.name} trained {model.num_timesteps} env steps, {model.num_timesteps - config.steps} past "
            f"--steps {config.steps}: it stops at the end of an iteration"
        )
    say(f"trained {spec.name} on {env_id} for {model.num_timesteps} steps in {run['wall_time_s']:.1f} s")
    if best is not None:
        assert eval_callback is not None
        say(
            f"kept {out / BEST_MODEL}: the model at {best['timesteps']} steps, whose worst case "
            f"({best['score']:.3f} success against {best['adversary']}) is the best of the run's "
            f"{len(eval_callback.rows)} evaluations (evaluation seed {best['selection_seed']}); certify it on "
            f"other seeds with: robust-options evaluate {out} --best"
        )
    say(f"run directory: {out}")
    return run


def _drop_checkpoints_after(folder: Path, steps: int) -> None:
    """Remove checkpoints past the one resumed from: the resumed run writes them again, identically."""
    if not folder.is_dir():
        return
    for path in folder.iterdir():
        match = re.search(r"_(\d+)_steps\.(zip|pkl)$", path.name)
        if match and int(match.group(1)) > steps:
            path.unlink()
