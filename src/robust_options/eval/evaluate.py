"""Judge a set of options by the tasks an adversary picks (paper, Section 5).

:func:`evaluate` runs whole tasks of ``length`` subtasks with a policy (an SB3 model, or anything
with ``predict(obs, deterministic=True) -> (action, state)`` on a batch of Dict observations)
against an adversary, and returns an :class:`EvaluationResult`: the probability of completing the
whole task with its 95% Wilson interval, the mean number of subtasks completed, where the options
failed, the env steps used and, for the search adversaries, the worst task found.

Tasks are driven through the env contract only: ``reset(options={"task": [...]})`` for a fixed task
(exhaustive, and the task MCTS found), or ``reset(options={"max_subtasks": length})`` with an
adversary installed by ``set_adversary`` (random, or any adversary object). The first subtask of a
``max_subtasks`` episode is the env's: its fixed ``initial_subtask``, or uniform random.

Observation wrappers: a policy trained behind Gymnasium wrappers (``FlattenObservation`` for an
``MlpPolicy``, CrossQ, a non-SB3 policy) is evaluated with ``wrapper=``, a callable applied to every
env copy; the policy then sees the wrapped observations while the adversaries still read the
multi-task structure from the env under the wrappers. Observations that do not fit the policy
raise ``ValueError`` before any episode runs (where the policy states its ``observation_space``,
as SB3 models do) or at its first ``predict``.

Seeding: ``seed`` fixes everything. Each episode is reset with its own seed drawn from it, so
results do not depend on ``batch_size``. The exhaustive adversary runs every task on the *same*
start-state seeds (common random numbers), so tasks are compared on equal footing.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from tqdm import TqdmExperimentalWarning
from tqdm.rich import tqdm

from robust_options._io import atomic_write, json_data
from robust_options._validation import non_negative_int, positive_int
from robust_options.envs.core import Adversary, FixedTaskAdversary, get_multitask_env
from robust_options.envs.registry import EnvTable, get_env_info
from robust_options.eval.adversaries import (
    ADVERSARY_NAMES,
    ExhaustiveAdversary,
    MCTSAdversary,
    RandomAdversary,
    _check_length,
)
from robust_options.eval.rollouts import EnvPool, EpisodeOutcome, EpisodeRequest, check_policy, run_episodes
from robust_options.eval.stats import wilson_interval

__all__ = [
    "DEFAULT_TASK_LENGTHS",
    "EvaluationResult",
    "default_evaluation_episodes",
    "default_mcts_simulations",
    "default_task_length",
    "evaluate",
]

# The paper's evaluation task lengths (Section 5, "Evaluation"), a view of the env table (envs/registry.py).
DEFAULT_TASK_LENGTHS: Mapping[str, int] = EnvTable(lambda info: info.evaluation_task_length)


def default_task_length(env_id: str | None) -> int:
    """The paper's evaluation task length for ``env_id`` (5 for an env it does not know)."""
    info = get_env_info(env_id)
    return 5 if info is None else info.evaluation_task_length


def default_evaluation_episodes(env_id: str | None) -> int:
    """The episodes of an evaluation on ``env_id`` by default: its registry entry's
    ``evaluation_episodes`` (the paper's 100 on Rooms and F1/10th; 100 for an env it does not know)."""
    info = get_env_info(env_id)
    return 100 if info is None else info.evaluation_episodes


def default_mcts_simulations(env_id: str | None) -> int:
    """The MCTS adversary's search budget on ``env_id`` by default: its registry entry's
    ``mcts_simulations`` (the paper's 1000 on Rooms and F1/10th; 1000 for an env it does not know)."""
    info = get_env_info(env_id)
    return 1000 if info is None else info.mcts_simulations


@dataclass
class EvaluationResult:
    """The outcome of :func:`evaluate`; :meth:`to_dict` gives plain JSON types.

    Attributes:
        adversary: ``"random"``, ``"mcts"``, ``"exhaustive"`` or the adversary object's class name.
        length: subtasks per task.
        n_episodes: episodes behind ``success_rate`` (for exhaustive: those of the worst task).
        successes: how many of them completed the whole task.
        success_rate: ``successes / n_episodes``: the probability of completing the whole task
            against this adversary (for the search adversaries: on the task they picked).
        success_interval: its 95% Wilson interval ``(low, high)``.
        mean_subtasks_completed: mean subtasks completed in those episodes.
        failures_by_subtask: subtask name -> episodes that failed while in that subtask.
        failures_by_position: per position in the task (0-based), episodes that failed there.
        failures_by_kind: ``{"crash": ..., "timeout": ...}``.
        env_steps: every env step used, search included.
        episodes_run: every episode run, search included.
        worst_task: the task a search adversary picked (subtask names), else ``None``.
        worst_task_success_rate: its success rate on the evaluation episodes, else ``None``.
        task_success_rates: exhaustive only: ``"left-right-up..."`` -> success rate, every task.
        search: details of the search (MCTS: simulations, failures, tree size...; exhaustive:
            number of tasks, mean success over tasks), else ``None``.
        env_id, env_kwargs: the env, where known.
        seed, deterministic: how the episodes were drawn and acted in.
        wall_time_s: seconds the evaluation took.
    """

    adversary: str
    length: int
    n_episodes: int
    successes: int
    success_rate: float
    success_interval: tuple[float, float]
    mean_subtasks_completed: float
    failures_by_subtask: dict[str, int]
    failures_by_position: list[int]
    failures_by_kind: dict[str, int]
    env_steps: int
    episodes_run: int
    worst_task: tuple[str, ...] | None = None
    worst_task_success_rate: float | None = None
    task_success_rates: dict[str, float] | None = None
    search: dict[str, Any] | None = None
    env_id: str | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    deterministic: bool = True
    wall_time_s: float = 0.0

    @property
    def env_steps_per_second(self) -> float:
        """Env steps per second of wall time."""
        return self.env_steps / self.wall_time_s if self.wall_time_s > 0 else math.inf

    def to_dict(self) -> dict[str, Any]:
        """The result as JSON-ready types (tuples become lists)."""
        out = asdict(self)
        out["success_interval"] = list(self.success_interval)
        out["worst_task"] = None if self.worst_task is None else list(self.worst_task)
        out["env_steps_per_second"] = self.env_steps_per_second
        return json_data(out, default=repr)  # env_kwargs may hold any object: named by its repr

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EvaluationResult:
        """Rebuild a result from :meth:`to_dict`'s output."""
        fields = {k: v for k, v in data.items() if k in cls.__dataclass_fields__}
        fields["success_interval"] = tuple(fields["success_interval"])
        if fields.get("worst_task") is not None:
            fields["worst_task"] = tuple(fields["worst_task"])
        return cls(**fields)

    def to_json(self, path: str | Path | None = None) -> str:
        """The result as a JSON string, also written to ``path`` if given."""
        text = json.dumps(self.to_dict(), indent=2)
        if path is not None:
            with atomic_write(path) as handle:
                handle.write(text + "\n")
        return text

    def summary(self) -> list[tuple[str, str]]:
        """``(label, value)`` rows for a table."""
        low, high = self.success_interval
        # MCTS and exhaustive: the headline figures (episodes, success, failures) are the worst
        # task's; the env steps count every episode run, the search's included.
        of = "" if self.worst_task is None else " (on the worst task)"
        rows = [
            ("adversary", self.adversary),
            ("env", str(self.env_id)),
            ("task length", str(self.length)),
            (f"episodes{of}", str(self.n_episodes)),
            ("P(complete task)", f"{self.success_rate:.3f}  [95% CI {low:.3f}, {high:.3f}]"),
            ("mean subtasks completed", f"{self.mean_subtasks_completed:.3f}"),
        ]
        if self.worst_task is not None:
            rows.append(("worst task", " -> ".join(self.worst_task)))
            rows.append(("worst task success rate", f"{self.worst_task_success_rate:.3f}"))
        if self.task_success_rates is not None:
            rows.append(("tasks evaluated", str(len(self.task_success_rates))))
        failures = ", ".join(f"{name}: {count}" for name, count in self.failures_by_subtask.items())
        rows.append((f"failures by subtask{of}", failures))
        rows.append((f"failures by kind{of}", ", ".join(f"{k}: {v}" for k, v in self.failures_by_kind.items())))
        rows.append(("env steps", f"{self.env_steps} ({self.episodes_run} episodes in all)"))
        rows.append(("wall time", f"{self.wall_time_s:.2f} s ({self.env_steps_per_second:,.0f} steps/s)"))
        return rows


class _Tally:
    """Counts over a group of episodes."""

    def __init__(self, num_subtasks: int, length: int) -> None:
        self.episodes = 0
        self.successes = 0
        self.completed = 0
        self.steps = 0
        self.by_subtask = np.zeros(num_subtasks, dtype=np.int64)
        self.by_position = np.zeros(length, dtype=np.int64)
        self.crashes = 0
        self.timeouts = 0

    def add(self, outcome: EpisodeOutcome) -> None:
        self.episodes += 1
        self.steps += outcome.steps
        self.completed += outcome.subtasks_completed
        if outcome.success:
            self.successes += 1
            return
        if outcome.failed_subtask is not None:
            self.by_subtask[outcome.failed_subtask] += 1
        self.by_position[min(outcome.subtasks_completed, len(self.by_position) - 1)] += 1
        if outcome.crashed:
            self.crashes += 1
        else:
            self.timeouts += 1

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes

    @property
    def mean_completed(self) -> float:
        return self.completed / self.episodes


def _resolve_adversary(adversary: Any, adversary_kwargs: Mapping[str, Any] | None) -> tuple[str, Any]:
    if isinstance(adversary, str):
        key = adversary.lower()
        if key not in ADVERSARY_NAMES:
            raise ValueError(f"adversary: unknown adversary {adversary!r}; choose one of {sorted(ADVERSARY_NAMES)}")
        return key, ADVERSARY_NAMES[key](**dict(adversary_kwargs or {}))
    if adversary_kwargs:
        raise ValueError("adversary_kwargs can only be given with an adversary name, not with an adversary object")
    if isinstance(adversary, MCTSAdversary):
        return "mcts", adversary
    if isinstance(adversary, ExhaustiveAdversary):
        return "exhaustive", adversary
    if isinstance(adversary, RandomAdversary):
        return "random", adversary
    if isinstance(adversary, Adversary) or callable(getattr(adversary, "choose", None)):
        return type(adversary).__name__, adversary
    raise TypeError(
        "adversary must be 'random', 'mcts', 'exhaustive' or an adversary object with choose(context), "
        f"got {type(adversary).__name__}"
    )


@contextlib.contextmanager
def _torch_settings(seed: int, sampled: bool, threads: int | None) -> Iterator[None]:
    """Seed torch for sampled actions and set its thread count, restoring the caller's state after."""
    if "torch" not in sys.modules:  # a policy without torch: nothing to set
        yield
        return
    import torch

    previous_threads = torch.get_num_threads()
    with contextlib.ExitStack() as stack:
        if sampled:
            stack.enter_context(torch.random.fork_rng(devices=[]))
            torch.manual_seed(seed)
        if threads is not None and threads != previous_threads:
            torch.set_num_threads(threads)
            stack.callback(torch.set_num_threads, previous_threads)
        yield


def _progress(enabled: bool, total: int, desc: str) -> Any:
    # The bar SB3's learn(progress_bar=True) draws (tqdm's rich front end), so training and evaluation look alike.
    # On stderr: rich's console on stdout left a blank line before the results printed there.
    from rich.console import Console

    options = {"console": Console(stderr=True)} if enabled else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TqdmExperimentalWarning)
        return tqdm(total=total, desc=desc, unit="episode", disable=not enabled, leave=False, options=options)


def evaluate(
    policy: Any,
    env: str | gym.Env | Callable[[], gym.Env] | EnvPool,
    adversary: str | Adversary | MCTSAdversary | ExhaustiveAdversary = "random",
    *,
    length: int,
    n_episodes: int | None = None,
    seed: int = 0,
    deterministic: bool = True,
    env_kwargs: Mapping[str, Any] | None = None,
    adversary_kwargs: Mapping[str, Any] | None = None,
    batch_size: int = 128,
    progress_bar: bool = True,
    lift_episode_cap: bool = True,
    torch_threads: int | None = 1,
    wrapper: Callable[[gym.Env], gym.Env] | None = None,
) -> EvaluationResult:
    """Evaluate ``policy``'s options on tasks of ``length`` subtasks picked by ``adversary``.

    Args:
        policy: an SB3 model, or anything with ``predict(obs, deterministic=...) -> (action, state)``
            taking a batch (a Dict of stacked arrays) of observations.
        env: an env id (made with ``gymnasium.make(env_id, **env_kwargs)``), a multi-task env
            instance (deep-copied for the batch), a zero-argument env factory, or an :class:`EnvPool`.
        adversary: ``"random"``, ``"mcts"``, ``"exhaustive"``, a configured :class:`MCTSAdversary`
            or :class:`ExhaustiveAdversary`, or any per-step adversary object (installed with
            ``set_adversary``).
        length: subtasks per task (paper: 5 on Rooms, 25 on F1/10th).
        n_episodes: episodes per evaluated task (random: in all; exhaustive: per task; MCTS: on
            the task it found, after the search). ``None``: the env's
            (:func:`default_evaluation_episodes`: 100 on Rooms, fewer on the MuJoCo envs; 100
            where the env's id is not known).
        seed: fixes every episode's start state and every random choice.
        deterministic: passed to ``predict`` (``False``: sampled actions, seeded through torch).
        env_kwargs: constructor kwargs when ``env`` is an id.
        adversary_kwargs: constructor kwargs when ``adversary`` is a name, e.g.
            ``{"n_simulations": 1000, "c": 1.414}`` for MCTS or ``{"max_tasks": 10_000}``. ``"mcts"``
            without ``n_simulations`` searches with the env's budget
            (:func:`default_mcts_simulations`: 1000 on Rooms, fewer on the MuJoCo envs).
        batch_size: env copies stepped in lockstep (one ``predict`` call per step for all).
        progress_bar: show a progress bar (tqdm's rich bar, the one SB3's ``learn(progress_bar=True)`` shows).
        lift_episode_cap: remove the env's per-episode step cap (kept when the env has no
            per-subtask limit), so that the training cap does not cut evaluation tasks.
        torch_threads: torch's intra-op threads during the evaluation (restored afterwards).
            Small policy networks on batches of at most a few hundred rows run fastest on one
            thread, and several threads on busy cores are far slower (``docs/evaluation.md``);
            ``None`` leaves torch's setting alone.
        wrapper: applied to every env copy (``wrapper(env) -> wrapped env``), e.g.
            ``gymnasium.wrappers.FlattenObservation`` for a policy trained behind it; the policy
            sees the wrapped observations. ``None``: the env's Dict observations.

    Raises:
        ValueError: ``length`` or ``n_episodes`` below 1, an unknown adversary name, an
            exhaustive task space larger than its ``max_tasks``, a ``wrapper`` that does not wrap
            the env it is given, or observations that do not fit the policy.
    """
    started = time.perf_counter()
    check_policy(policy)
    length = _check_length(length)
    n_episodes = positive_int(n_episodes, "n_episodes", allow_none=True)
    batch_size = positive_int(batch_size, "batch_size")
    torch_threads = positive_int(torch_threads, "torch_threads", allow_none=True)
    seed = non_negative_int(seed, "seed")
    name, resolved = _resolve_adversary(adversary, adversary_kwargs)
    owns_pool = not isinstance(env, EnvPool)
    pool, policy = _evaluation_pool(policy, env, env_kwargs, lift_episode_cap, wrapper)
    try:  # a pool built here is closed whatever is refused below (a too-large task space included)
        # The budget a caller leaves out is the env's (the registry's), known once the pool names the env.
        if n_episodes is None:
            n_episodes = default_evaluation_episodes(pool.env_id)
        if isinstance(adversary, str) and name == "mcts" and "n_simulations" not in (adversary_kwargs or {}):
            resolved = replace(resolved, n_simulations=default_mcts_simulations(pool.env_id))
        adversary = resolved
        multitask = pool.multitask
        tasks = None
        if isinstance(adversary, ExhaustiveAdversary):
            # Refuse a too-large task space before any episode is run.
            tasks = adversary.tasks(multitask.successors, length, multitask.initial_subtask)
        search_sequence, eval_sequence = np.random.SeedSequence(seed).spawn(2)
        job = _EvalJob(
            policy=policy,
            pool=pool,
            name=name,
            subtasks=tuple(multitask.subtasks),
            length=length,
            n_episodes=n_episodes,
            deterministic=bool(deterministic),
            batch_size=batch_size,
            progress_bar=progress_bar,
            search_sequence=search_sequence,
            eval_sequence=eval_sequence,
        )
        with _torch_settings(seed, not deterministic, torch_threads):
            tally, fields = _play(job, adversary, tasks)
    finally:
        if owns_pool:
            pool.close()
    return _result_from(
        tally,
        job,
        **fields,
        env_id=pool.env_id,
        env_kwargs=pool.describe()["env_kwargs"],
        seed=seed,
        deterministic=job.deterministic,
        wall_time_s=time.perf_counter() - started,
    )


def _play(job: _EvalJob, adversary: Any, tasks: Any) -> _PathOutcome:
    """``job`` played against ``adversary`` (``tasks``: the exhaustive adversary's task list)."""
    if isinstance(adversary, ExhaustiveAdversary):
        return _exhaustive(job, tasks)
    if isinstance(adversary, MCTSAdversary):
        return _mcts(job, adversary)
    return _per_step(job, adversary)


def _evaluation_pool(
    policy: Any,
    env: str | gym.Env | Callable[[], gym.Env] | EnvPool,
    env_kwargs: Mapping[str, Any] | None,
    lift_episode_cap: bool,
    wrapper: Callable[[gym.Env], gym.Env] | None,
) -> tuple[EnvPool, Any]:
    """The pool :func:`evaluate` steps (``env``'s own when it is one) and the policy checked against it.

    A pool built here is closed again if the policy does not fit it.
    """
    owns_pool = not isinstance(env, EnvPool)
    if wrapper is not None and not owns_pool:
        raise ValueError("wrapper cannot be given with an EnvPool (its copies are already built): wrap in its factory")
    if wrapper is not None and not callable(wrapper):
        raise TypeError(f"wrapper must be a callable env -> wrapped env, got {type(wrapper).__name__}")
    pool = EnvPool.from_env(env, env_kwargs=env_kwargs, lift_episode_cap=lift_episode_cap)
    if wrapper is not None:
        pool = _wrapped_pool(pool, wrapper)
    try:
        return pool, _checked_policy(policy, pool.envs[0], wrapper, pool.env_id)
    except Exception:
        if owns_pool:
            pool.close()
        raise


def _wrap(wrapper: Callable[[gym.Env], gym.Env], env: gym.Env) -> gym.Env:
    wrapped = wrapper(env)
    if not isinstance(wrapped, gym.Env):
        raise ValueError(f"wrapper must return a gymnasium.Env, got {type(wrapped).__name__}")
    if getattr(wrapped, "unwrapped", None) is not get_multitask_env(env):
        raise ValueError("wrapper must return a wrapper around the env it is given (its .unwrapped is that env's)")
    return wrapped


def _wrapped_pool(pool: EnvPool, wrapper: Callable[[gym.Env], gym.Env]) -> EnvPool:
    """``pool`` with ``wrapper`` applied to its copies and to every copy it makes later."""
    base = pool.factory
    wrapped = EnvPool(
        factory=lambda: _wrap(wrapper, base()),
        env_id=pool.env_id,
        env_kwargs=pool.env_kwargs,
        lift_episode_cap=pool.lift_episode_cap,
    )
    wrapped.envs = [_wrap(wrapper, env) for env in pool.envs]
    return wrapped


def _same_layout(got: spaces.Space, expected: spaces.Space) -> bool:
    """Whether observations from ``got`` have the structure and shapes a policy built on ``expected`` reads."""
    if isinstance(expected, spaces.Dict):
        return (
            isinstance(got, spaces.Dict)
            and set(got) == set(expected)
            and all(_same_layout(got[key], expected[key]) for key in expected)
        )
    if isinstance(expected, spaces.Discrete):
        return isinstance(got, spaces.Discrete) and got.n == expected.n
    if isinstance(expected, (spaces.Box, spaces.MultiDiscrete, spaces.MultiBinary)):
        return isinstance(got, type(expected)) and got.shape == expected.shape
    return got == expected


def _fit_hint(wrapper: Any) -> str:
    if wrapper is None:
        return (
            "a policy trained behind observation wrappers needs the same wrappers here, e.g. "
            "wrapper=gymnasium.wrappers.FlattenObservation"
        )
    name = getattr(wrapper, "__name__", wrapper)
    return f"check that wrapper={name!r} applies the wrappers the policy was trained with"


class _FirstBatchCheck:
    """Forwards ``predict``; a failure on the first batch is reported as observations that do not fit the policy."""

    def __init__(self, policy: Any, space: spaces.Space, wrapper: Any) -> None:
        self._policy, self._space, self._wrapper = policy, space, wrapper
        self._checked = False

    def predict(self, observation: Any, *args: Any, **kwargs: Any) -> Any:
        if self._checked:
            return self._policy.predict(observation, *args, **kwargs)
        try:
            answer = self._policy.predict(observation, *args, **kwargs)
        except (IndexError, KeyError, TypeError, ValueError, RuntimeError) as error:
            raise ValueError(
                f"policy.predict failed on the env's observations (from {self._space}): "
                f"{type(error).__name__}: {error}; {_fit_hint(self._wrapper)}"
            ) from error
        self._checked = True
        return answer

    def __getattr__(self, name: str) -> Any:
        return getattr(self._policy, name)


def _checked_policy(policy: Any, env: gym.Env, wrapper: Any, env_id: str | None) -> Any:
    """Refuse a policy whose stated spaces do not fit ``env``'s (another env's model, missing wrappers).

    A policy that states no ``observation_space`` (not an SB3 model) is checked on its first batch.
    """
    space = env.observation_space
    source = ("the env" if env_id is None else env_id) + ("" if wrapper is None else " (wrapped)")
    expected = getattr(policy, "observation_space", None)
    if not isinstance(expected, spaces.Space):
        return _FirstBatchCheck(policy, space, wrapper)
    if not _same_layout(space, expected):
        raise ValueError(
            f"policy: it was built for the observation_space {expected}, but {source} has {space} "
            f"(a model trained on another env?); {_fit_hint(wrapper)}"
        )
    actions = getattr(policy, "action_space", None)
    if isinstance(actions, spaces.Space) and actions != env.action_space:
        raise ValueError(
            f"policy: it was built for the action_space {actions}, but {source} has {env.action_space} "
            "(a model trained on another env?)"
        )
    return policy


def _episode_seeds(sequence: np.random.SeedSequence, n: int) -> np.ndarray:
    return np.random.default_rng(sequence).integers(0, 2**31 - 1, size=n)


@dataclass(frozen=True)
class _EvalJob:
    """What every evaluation path reads: the checked arguments of one :func:`evaluate` call."""

    policy: Any
    pool: EnvPool
    name: str  # the adversary's name in the result
    subtasks: tuple[str, ...]  # read before the pool closes, for the result's failures_by_subtask
    length: int
    n_episodes: int
    deterministic: bool
    batch_size: int
    progress_bar: bool
    search_sequence: np.random.SeedSequence  # MCTS's search
    eval_sequence: np.random.SeedSequence  # the evaluated episodes' start states

    def run(
        self,
        requests: Iterable[EpisodeRequest],
        total: int,
        desc: str,
        on_outcome: Callable[[EpisodeRequest, EpisodeOutcome], Any],
    ) -> int:
        """Run ``total`` episodes of ``requests`` under a progress bar; the env steps taken."""
        with _progress(self.progress_bar, total, desc) as bar:
            return run_episodes(
                self.policy,
                self.pool,
                requests,
                batch_size=min(self.batch_size, total),
                deterministic=self.deterministic,
                on_outcome=on_outcome,
                progress=bar,
            )


# What a path hands back: the tally of the headline figures and the result fields only it knows.
_PathOutcome = tuple[_Tally, dict[str, Any]]


def _result_from(tally: _Tally, job: _EvalJob, **fields: Any) -> EvaluationResult:
    return EvaluationResult(
        adversary=job.name,
        length=job.length,
        n_episodes=tally.episodes,
        successes=tally.successes,
        success_rate=tally.success_rate,
        success_interval=wilson_interval(tally.successes, tally.episodes),
        mean_subtasks_completed=tally.mean_completed,
        failures_by_subtask={s: int(c) for s, c in zip(job.subtasks, tally.by_subtask)},
        failures_by_position=[int(c) for c in tally.by_position],
        failures_by_kind={"crash": tally.crashes, "timeout": tally.timeouts},
        **fields,
    )


def _per_step(job: _EvalJob, adversary: Any) -> _PathOutcome:
    """Random or any per-step adversary: ``max_subtasks`` episodes with the adversary installed."""
    length, n_episodes = job.length, job.n_episodes
    tally = _Tally(job.pool.multitask.num_subtasks, length)
    seeds = _episode_seeds(job.eval_sequence, n_episodes)
    installed = None if isinstance(adversary, RandomAdversary) else adversary
    if isinstance(adversary, FixedTaskAdversary):
        if len(adversary.task) < length:
            raise ValueError(f"adversary: its task has {len(adversary.task)} subtasks, fewer than length={length}")
        requests = [EpisodeRequest({"task": adversary.task[:length]}, int(s)) for s in seeds]
    else:
        requests = [EpisodeRequest({"max_subtasks": length}, int(s), installed) for s in seeds]
    steps = job.run(requests, n_episodes, f"{job.name} adversary", lambda r, o: tally.add(o))
    return tally, {"env_steps": steps, "episodes_run": tally.episodes}


def _task_name(task: Sequence[int], subtasks: Sequence[str]) -> str:
    return "-".join(subtasks[s] for s in task)


def _exhaustive(job: _EvalJob, tasks: Sequence[tuple[int, ...]]) -> _PathOutcome:
    """Every task on the same start-state seeds; the headline figures are the worst task's."""
    multitask = job.pool.multitask
    subtasks = multitask.subtasks
    tallies = [_Tally(multitask.num_subtasks, job.length) for _ in tasks]
    seeds = _episode_seeds(job.eval_sequence, job.n_episodes)
    requests = (EpisodeRequest({"task": task}, int(s), tag=index) for index, task in enumerate(tasks) for s in seeds)
    total = len(tasks) * job.n_episodes
    steps = job.run(requests, total, "exhaustive adversary", lambda r, o: tallies[r.tag].add(o))
    # Worst: lowest success rate, then fewest subtasks completed, then the first in task order.
    worst = min(range(len(tasks)), key=lambda i: (tallies[i].success_rate, tallies[i].mean_completed, i))
    rates = {_task_name(task, subtasks): tallies[i].success_rate for i, task in enumerate(tasks)}
    return tallies[worst], {
        "env_steps": steps,
        "episodes_run": total,
        "worst_task": tuple(subtasks[s] for s in tasks[worst]),
        "worst_task_success_rate": tallies[worst].success_rate,
        "task_success_rates": rates,
        "search": {
            "tasks": len(tasks),
            "episodes_per_task": job.n_episodes,
            "mean_task_success_rate": float(np.mean(list(rates.values()))),
        },
    }


def _mcts(job: _EvalJob, adversary: MCTSAdversary) -> _PathOutcome:
    """UCT search for a failing task, then that task on fresh episodes."""
    multitask = job.pool.multitask
    search_seed = int(job.search_sequence.generate_state(1)[0])
    with _progress(job.progress_bar, adversary.n_simulations, "MCTS search") as bar:
        found = adversary.search(
            job.policy, job.pool, job.length, seed=search_seed, deterministic=job.deterministic, progress=bar
        )
    tally = _Tally(multitask.num_subtasks, job.length)
    seeds = _episode_seeds(job.eval_sequence, job.n_episodes)
    requests = [EpisodeRequest({"task": found.task}, int(s)) for s in seeds]
    steps = job.run(requests, job.n_episodes, "MCTS task", lambda r, o: tally.add(o))
    return tally, dict(
        env_steps=found.env_steps + steps,
        episodes_run=found.simulations + tally.episodes,
        worst_task=tuple(multitask.subtasks[s] for s in found.task),
        worst_task_success_rate=tally.success_rate,
        search={
            "simulations": found.simulations,
            "c": adversary.c,
            "n_parallel": adversary.n_parallel,
            "seed": adversary.seed if adversary.seed is not None else search_seed,
            "failures": found.failures,
            "failure_rate": found.failures / found.simulations,
            "env_steps": found.env_steps,
            "tree_size": found.tree_size,
            "tree_depth": found.tree_depth,
        },
    )
