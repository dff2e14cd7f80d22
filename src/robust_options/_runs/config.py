"""What defines a run (:class:`RunConfig`), checked field by field; the names it is given in (env, learning rate).

Light to import (no torch, no SB3): the CLI imports it when it starts.
"""

from __future__ import annotations

import contextlib
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import robust_options
from robust_options._runs.errors import RunConfigError
from robust_options._validation import MAX_STEPS, integer, positive_int
from robust_options.algos.common.schedules import schedule_from_data
from robust_options.envs import registry as env_registry
from robust_options.envs.registry import SHORT_ENV_NAMES

__all__ = ["ADVERSARIES", "SHORT_ENV_NAMES", "RunConfig", "code_version", "learning_rate_schedule", "resolve_env_id"]

ADVERSARIES = ("random", "mcts", "exhaustive")


# The RunConfig fields that are counts, in the order they are checked, with their limits.
_COUNTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("steps", {"maximum": MAX_STEPS}),
    ("eval_episodes", {"allow_none": True}),
    ("eval_length", {"allow_none": True}),
    ("mcts_simulations", {"allow_none": True}),
    ("mcts_parallel", {}),
    ("threads", {"allow_none": True}),
    ("eval_freq", {"minimum": 0, "allow_none": True}),
    ("checkpoint_freq", {"minimum": 0, "allow_none": True}),
)


@contextlib.contextmanager
def _about(name: str) -> Iterator[None]:
    """A ``ValueError`` of the block as a :class:`RunConfigError` about field ``name`` (its message names it)."""
    try:
        yield
    except ValueError as error:
        raise RunConfigError(str(error), field=name, named=True) from error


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
            (``eval_episodes`` ``None``: the env's, 100 on Rooms; ``eval_length`` ``None``: the
            paper's for the env). ``run.json`` records the numbers they resolved to.
        mcts_simulations, mcts_parallel: the MCTS adversary's budget (``None``: the env's, 1000 on
            Rooms) and batch (16 simulations at once by default: an evaluation of 100 Rooms tasks
            took 1.7 s against 8.6 s one at a time). The env's budgets are its registry entry's
            (:class:`~robust_options.envs.EnvInfo`); a resume that leaves them ``None`` keeps the run's.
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
    eval_episodes: int | None = None
    eval_length: int | None = None
    eval_adversaries: list[str] = field(default_factory=lambda: ["random", "mcts"])
    eval_seed: int = 0
    mcts_simulations: int | None = None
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
        """:class:`RunConfigError` (a ``ValueError``) for a value no run can take, naming the field in
        its message and in ``field``."""
        for name, limits in _COUNTS:
            with _about(name):
                positive_int(getattr(self, name), name, **limits)
        with _about("seed"):
            integer(self.seed, "seed")
        if not self.eval_adversaries or any(a not in ADVERSARIES for a in self.eval_adversaries):
            raise RunConfigError(
                f"eval_adversaries must list some of {ADVERSARIES}, got {self.eval_adversaries!r}",
                field="eval_adversaries",
                named=True,
            )
        if self.verbose not in (0, 1, 2):
            raise RunConfigError(f"verbose must be 0, 1 or 2, got {self.verbose!r}", field="verbose", named=True)
        if self.tensorboard not in (None, True, False):
            raise RunConfigError(
                f"tensorboard must be None, True or False, got {self.tensorboard!r}", field="tensorboard", named=True
            )


def resolve_env_id(name: str) -> str:
    """:func:`robust_options.envs.registry.resolve_env_id`, refusing with a :class:`RunConfigError` on ``env``."""
    try:
        return env_registry.resolve_env_id(name)
    except ValueError as error:
        raise RunConfigError(str(error), field="env") from None


def learning_rate_schedule(value: Any) -> Any:
    """A ``learning_rate`` as the algorithms take it: a number as it is, a schedule written as data
    (:func:`robust_options.algos.common.schedules.schedule_from_data`) as the schedule it names."""
    try:
        return schedule_from_data(value)
    except (TypeError, ValueError) as error:
        raise RunConfigError(str(error), field="hyperparameters.learning_rate") from None


def code_version() -> dict[str, Any]:
    """The git commit of the library's source tree and whether it differs from it (``None``: not a git checkout).

    An installed wheel has no repository beside it; an editable install of a clone does, and a run
    then records exactly which code trained it.
    """
    source = Path(robust_options.__file__).resolve().parent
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
