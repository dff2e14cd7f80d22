"""Resumable checkpoints: saving one where training can be resumed exactly, loading one safely, Ctrl-C.

See :mod:`robust_options.runs` for what a checkpoint holds and what ``--resume`` trusts.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import pickle
import random
import signal
import threading
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv

from robust_options import _safe_pickle
from robust_options._io import atomic_write, save_model_atomic
from robust_options._runs.errors import RunFolderError
from robust_options._runs.folder import STEPS_IN_NAME
from robust_options.envs.core import get_multitask_env
from robust_options.eval.rollouts import jsonable

__all__ = ["STATE_VERSION", "ResumableCheckpoint", "StopRequest", "load_checkpoint", "restore_rng_state"]

STATE_VERSION = 1
_REFUSAL = "; --overwrite starts the run again (docs/cli.md, 'What --resume trusts')"
# What a damaged file raises while it is read (a traceback once; a RunFolderError naming it now).
_UNREADABLE = (OSError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError, ValueError, KeyError, TypeError,
               AttributeError, IndexError, ImportError)  # fmt: skip


# ---------------------------------------------------------------------------------- Ctrl-C
class StopRequest:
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


# ---------------------------------------------------------------------------------- saving
class ResumableCheckpoint(BaseCallback):
    """Save a resumable checkpoint every ``save_freq`` env steps, where resuming is exact (see the module)."""

    def __init__(
        self, save_freq: int, folder: Path, stop: StopRequest, eval_callback: Any, run: dict[str, Any]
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
            match = STEPS_IN_NAME.search(path.name)
            if match and int(match.group(1)) < steps:
                path.unlink()


def _training_envs(model: Any) -> list[Any] | None:
    env = model.get_env() if hasattr(model, "get_env") else None
    return list(env.envs) if isinstance(env, DummyVecEnv) else None


def _pickle_envs(envs: list[Any]) -> bytes:
    """The training envs (wrappers included), with any adversary that cannot be pickled swapped out meanwhile.

    The adversary is the algorithm's (ROSAC re-installs its own at ``learn``); the env's ``np_random``,
    which every adversary draws from, is saved with the env.
    """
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


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _rng_state(model: Any) -> dict[str, Any]:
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


# ---------------------------------------------------------------------------------- loading
def restore_rng_state(model: Any, state: dict[str, Any]) -> None:
    """Set the generators a checkpoint's state file saved (python, numpy, torch, the action space's, the noise)."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    torch.set_rng_state(state["torch"])
    if state.get("cuda") is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    if state.get("action_space") is not None:
        model.action_space.np_random.bit_generator.state = state["action_space"]
    if state.get("action_noise") is not None:
        model.action_noise = state["action_noise"]  # read by load_checkpoint (safely)


def _env_packages(env_id: str) -> tuple[str, ...]:
    """The modules of the run's env and of its registered wrappers: installed code, which a
    checkpoint's pickles may name besides robust-options' own (:mod:`robust_options._safe_pickle`)."""
    spec = gymnasium.spec(env_id)
    points = [spec.entry_point, *(wrapper.entry_point for wrapper in spec.additional_wrappers)]
    modules = [point.split(":")[0] if isinstance(point, str) else getattr(point, "__module__", "") for point in points]
    return tuple(module for module in modules if module)


def load_checkpoint(
    spec: Any, env: Any, env_id: str, files: dict[str, Path], run: dict[str, Any], *, where: str
) -> tuple[Any, dict[str, Any]]:
    """The model of a checkpoint (its replay buffer and training envs restored) and its state file's contents.

    Nothing in the folder can run code (:mod:`robust_options._safe_pickle`); the model zip and the
    replay buffer must be the files saved with the state file (their SHA-256), and the state file
    that of this run. ``RunFolderError`` naming the file otherwise, a damaged one included.
    """
    packages = _env_packages(env_id)
    try:
        state = _read_state(files, run, packages)
        contents = _read_checked(files, state)
        _safe_pickle.check_model_zip(contents["model"], packages=packages, source=str(files["model"]))
        model = spec.load(io.BytesIO(contents["model"]), env=env, force_reset=False)
        if "replay_buffer" in contents:
            _safe_pickle.check_loads(contents["replay_buffer"], packages=packages, source=str(files["replay_buffer"]))
            model.load_replay_buffer(io.BytesIO(contents["replay_buffer"]))
        elif getattr(model, "replay_buffer", None) is not None:
            raise RunFolderError(f"{where} lacks its replay buffer{_REFUSAL}", field="resume")
        if state.get("envs") is not None:
            model.get_env().envs = _safe_pickle.loads(state["envs"], packages=packages, source=str(files["state"]))
        if state["rng"].get("action_noise") is not None:
            state["rng"]["action_noise"] = _safe_pickle.loads(
                state["rng"]["action_noise"], packages=packages, source=str(files["state"])
            )
    except RunFolderError:
        raise
    except _safe_pickle.UntrustedPickleError as error:
        raise RunFolderError(f"{error}{_REFUSAL}", field="resume") from None
    except _UNREADABLE as error:
        raise RunFolderError(
            f"{where} cannot be read ({type(error).__name__}: {error}){_REFUSAL}", field="resume"
        ) from None
    return model, state


def _read_state(files: dict[str, Path], run: dict[str, Any], packages: tuple[str, ...]) -> dict[str, Any]:
    """The state file's contents, if it is one, and this run's (what it records of the run matches ``run``)."""
    state = _safe_pickle.load(files["state"], packages=packages)
    if not isinstance(state, dict) or "rng" not in state:
        raise RunFolderError(f"{files['state']} is not a checkpoint's state file{_REFUSAL}", field="resume")
    for key, value in (state.get("run") or {}).items():
        if jsonable(value) != run.get(key):
            raise RunFolderError(
                f"{files['state']} belongs to another run ({key}: {value!r}, run.json: {run.get(key)!r}){_REFUSAL}",
                field="resume",
            )
    return state


def _read_checked(files: dict[str, Path], state: dict[str, Any]) -> dict[str, bytes]:
    """The model zip's and the replay buffer's bytes, each the file saved with the state file (its SHA-256)."""
    contents: dict[str, bytes] = {}
    for name in ("model", "replay_buffer"):
        if name not in files:
            continue
        contents[name] = files[name].read_bytes()
        saved = (state.get("sha256") or {}).get(name)
        if saved is not None and saved != hashlib.sha256(contents[name]).hexdigest():
            raise RunFolderError(
                f"{files[name]} is not the file saved with {files['state'].name} (its SHA-256 "
                f"differs): it was replaced or damaged{_REFUSAL}",
                field="resume",
            )
    return contents
