"""What MADDPG and PAIRED share: SB3's outward API without SB3's single-agent training loop.

:class:`GameAlgorithm` holds the seed, the step counter, the SB3 logger and callbacks, and writes
models as SB3 zip archives (``data`` as JSON, one ``.pth`` per state dict), atomically. A subclass
says what to save (:meth:`_save_data`, :meth:`_modules`) and how to rebuild itself from the saved
data without an env (:meth:`_from_saved`).
"""

from __future__ import annotations

import abc
import io
import pathlib
from typing import Any, TypeVar, cast

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback, ProgressBarCallback
from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file
from stable_baselines3.common.utils import configure_logger, set_random_seed

from robust_options._io import atomic_write
from robust_options._validation import positive_int
from robust_options._validation import seed as seed_check

__all__ = ["GameAlgorithm", "check_seed"]

SelfGameAlgorithm = TypeVar("SelfGameAlgorithm", bound="GameAlgorithm")


def check_seed(seed: Any) -> int:
    """``seed`` as an int in ``[0, 2**32)``; ``None`` draws one at random (then fixed and saved)."""
    if seed is None:
        return int(np.random.SeedSequence().generate_state(1)[0])
    return int(seed_check(seed, "seed", allow_none=True))


class _OneEnv:
    """The training env with the one ``VecEnv`` attribute SB3's callbacks read (``num_envs``)."""

    num_envs = 1

    def __init__(self, env: Any) -> None:
        self.env = env

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)


class GameAlgorithm(abc.ABC):
    """Base of the game-solving baselines: seed, counters, logger, callbacks, save and load.

    Subclasses set :attr:`num_timesteps` as they train, call :meth:`_setup_learn` at the start of
    ``learn`` and ``callback.on_step()`` once per env step.
    """

    #: The saved zip (with MADDPG's replay buffer file) holds every piece of training state, and
    #: ``learn`` starts each env afresh from the saved generators: a run resumed from a checkpoint
    #: taken :attr:`at_resumable_point` goes on exactly as the uninterrupted one (the run layer asks).
    saves_all_training_state = True

    def __init__(self, *, seed: int | None, verbose: int, device: str | th.device) -> None:
        self.seed = check_seed(seed)
        self.verbose = positive_int(verbose, "verbose", minimum=0)
        self.device = th.device(device)
        if self.device.type != "cpu":
            raise ValueError(f"device: only 'cpu' is supported (deterministic, small networks), got {device!r}")
        self.num_timesteps = 0
        self._logger: Any = None
        set_random_seed(self.seed)  # network initialisation draws from torch's global generator
        self.generator = th.Generator().manual_seed(self.seed)
        self.np_random = np.random.default_rng(np.random.SeedSequence(self.seed))

    # ------------------------------------------------------------------ SB3 plumbing
    @property
    def logger(self) -> Any:
        """The SB3 logger (stdout when ``verbose`` > 0), made on first use."""
        if self._logger is None:
            self._logger = configure_logger(self.verbose, None, type(self).__name__, True)
        return self._logger

    def set_logger(self, logger: Any) -> None:
        """Record to ``logger`` (an SB3 ``Logger``) from now on, as SB3's ``set_logger``."""
        self._logger = logger

    def get_env(self) -> Any:
        """The training env as SB3 callbacks see it (``training_env``: one env, ``num_envs == 1``), or ``None``."""
        env = getattr(self, "env", None)
        return None if env is None else _OneEnv(env)

    def get_vec_normalize_env(self) -> None:
        """No normalisation wrapper (asked for by SB3's ``CheckpointCallback``)."""
        return None

    def _setup_learn(
        self, total_timesteps: Any, callback: Any, progress_bar: bool, reset_num_timesteps: bool
    ) -> tuple[int, BaseCallback]:
        """Check ``total_timesteps``, reset the counter if asked, and build the callback SB3's way."""
        total_timesteps = positive_int(total_timesteps, "total_timesteps")
        if self.get_env() is None:
            raise ValueError(f"env: this {type(self).__name__} has no env to train on; pass one to load()")
        if reset_num_timesteps:
            self.num_timesteps = 0
        else:
            total_timesteps += self.num_timesteps
        if callback is None:
            callback = CallbackList([])
        elif isinstance(callback, list):
            callback = CallbackList(callback)
        elif not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        if progress_bar:
            callback = CallbackList([callback, ProgressBarCallback()])
        callback.init_callback(self)
        return total_timesteps, callback

    # ------------------------------------------------------------------ saving
    @abc.abstractmethod
    def _save_data(self) -> dict[str, Any]:
        """The constructor arguments, spaces and counters needed to rebuild the model."""

    @abc.abstractmethod
    def _modules(self) -> dict[str, Any]:
        """Name -> object with ``state_dict``/``load_state_dict`` (networks and optimisers)."""

    @classmethod
    @abc.abstractmethod
    def _from_saved(cls, data: dict[str, Any], env: Any) -> GameAlgorithm:
        """A model built from :meth:`_save_data`'s output (weights not yet loaded)."""

    @property
    def at_resumable_point(self) -> bool:
        """Whether a checkpoint written now resumes exactly as an uninterrupted ``learn`` goes on.

        The run layer (:mod:`robust_options.runs`) checkpoints only at such points. True here; a
        subclass whose loop holds state that is not saved (an episode under way) says when it is.
        """
        return True

    def save(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Write the model to ``path``: a file path (``.zip`` appended if missing; written atomically) or,
        as SB3's ``save``, an open binary file."""
        data = {
            **self._save_data(),
            "seed": self.seed,
            "num_timesteps": self.num_timesteps,
            "np_random": self.np_random.bit_generator.state,
        }
        params: dict[str, Any] = {name: module.state_dict() for name, module in self._modules().items()}
        params["generator"] = {"state": self.generator.get_state()}
        if isinstance(path, io.IOBase):
            save_to_zip_file(path, data=data, params=params)
            return
        path = pathlib.Path(path)
        if path.suffix != ".zip":
            path = path.with_name(path.name + ".zip")
        with atomic_write(path, "wb") as file:
            save_to_zip_file(cast(io.BufferedIOBase, file), data=data, params=params)

    @classmethod
    def load(
        cls: type[SelfGameAlgorithm],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: Any = None,
        force_reset: bool = True,
    ) -> SelfGameAlgorithm:
        """The model saved at ``path`` (a file path or an open binary file); ``env`` (optional) is the env
        to go on training on.

        ``force_reset`` is SB3's argument, taken so that code loading any algorithm (the run layer's
        resume) can pass it; these algorithms start a new episode at every ``learn`` either way.
        """
        del force_reset
        if not isinstance(path, io.IOBase):
            path = pathlib.Path(path)
            if not path.exists() and path.with_name(path.name + ".zip").exists():
                path = path.with_name(path.name + ".zip")
        data, params, _ = load_from_zip_file(path, device="cpu")
        if data is None or data.get("algorithm") != cls.__name__:
            found = None if data is None else data.get("algorithm")
            raise ValueError(f"path: {path} holds a {found} model, not a {cls.__name__} one")
        model = cls._from_saved(data, env)
        for name, module in model._modules().items():
            module.load_state_dict(params[name])
        generator_state: Any = params["generator"]
        model.generator.set_state(generator_state["state"])
        model.np_random.bit_generator.state = data["np_random"]
        model.num_timesteps = int(data["num_timesteps"])
        return model  # type: ignore[return-value]
