"""The multi-task environment contract.

A multi-task MDP (paper, Section 2) is ``(S, A, P, Sigma, R, F, T, gamma, eta, sigma_0)``: one set of
dynamics, and for every subtask ``sigma`` a reward ``R_sigma``, a set of final states ``F_sigma``
and a jump kernel ``T_sigma`` applied when ``F_sigma`` is reached. :class:`MultiTaskEnv` turns any
such MDP into a ``gymnasium.Env`` whose structure algorithms can read instead of guessing:

* ``subtasks`` (the names of Sigma in index order), ``num_subtasks``, ``initial_subtask``
  (an index, or ``None`` for a uniformly random one at every reset), ``successors`` (a ``(K, K)``
  boolean array: which subtasks may follow which), ``completion_bonus`` (B), ``gamma``, and
  optionally ``reward_bounds`` (``(low, high)``: the range of one step's reward without the
  bonus, crash penalty included; ``None`` where the env declares none), from which
  :func:`return_bounds` derives the range of any discounted return.
* Observations are ``Dict({"observation": <space>, "subtask": Discrete(K)})``.
* Reaching ``F_sigma`` is **not** a termination: an :class:`Adversary` picks the next subtask, the
  state jumps, and the episode goes on. Crashes terminate. The per-subtask time limit and the
  episode step cap truncate. A fixed task (``reset(options={"task": [...]})``) or a task length
  (``options={"max_subtasks": n}``) that is fully completed terminates with ``is_success=True``.
* Every step's ``info`` has ``subtasks_completed`` (the count so far in the episode),
  ``subtask_completed`` (bool) and ``crashed`` (bool); a step that the per-subtask time limit
  truncates also has ``subtask_timed_out=True`` (the subtask failed: evaluation counts it so).
  A completing step's ``info`` also has
  ``completed_subtask``, ``next_subtask`` (``None`` when the episode ended with the task),
  ``allowed_next_subtasks`` (``(K,)`` bool), ``candidate_observations`` (``(K, *obs_shape)``: the
  post-jump observation for every candidate next subtask) and ``completion_observation`` (the
  observation of the final state itself, before the jump, still in the completed subtask).

Subclasses implement the physics in a handful of hooks (``_sample_initial_state``,
``_check_initial_state``, ``_transition``, ``_is_complete``, ``_jump``, ``_observe``) and inherit
the bookkeeping. Where the dynamics do not depend on the subtask, an env also exposes
:attr:`MultiTaskEnv.subtask_functions`, batched per-subtask reward, completion and jump functions
on observations, so that one stored step can train every option (relabelling). An env may also
offer NAIVE's hand-chosen start distribution, the optional hook
:meth:`MultiTaskEnv.sample_naive_initial_state` (:attr:`MultiTaskEnv.supports_naive_start` says
whether it does).

Actions outside a ``Box`` action space are clipped to it (the Stable-Baselines3 convention);
non-finite or malformed actions raise ``ValueError``.
"""

from __future__ import annotations

import abc
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar, runtime_checkable

import gymnasium as gym
import numpy as np
from gymnasium import logger, spaces

from robust_options._validation import discount, finite_real, integer, positive_int, real_array, subtask_index
from robust_options.envs.rendering import HumanWindow

StateT = TypeVar("StateT")

__all__ = [
    "Adversary",
    "AdversaryContext",
    "ExternalAdversary",
    "FixedTaskAdversary",
    "MultiTaskEnv",
    "RandomAdversary",
    "SubtaskFunctions",
    "get_multitask_env",
    "parse_subtask",
    "parse_task",
    "require_naive_start",
    "return_bounds",
]


# --------------------------------------------------------------------------------------------
# Adversaries: who picks the next subtask.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AdversaryContext:
    """What an adversary sees when a subtask has just been completed.

    Attributes:
        completed_subtask: index of the subtask just completed.
        allowed: ``(K,)`` boolean mask of the subtasks allowed next.
        candidate_observations: ``(K, *obs_shape)`` observation after the jump into each candidate.
        history: the episode's subtasks so far, in order, ending with ``completed_subtask``.
        np_random: the env's random generator (so a seeded env seeds its adversary too).
    """

    completed_subtask: int
    allowed: np.ndarray
    candidate_observations: np.ndarray
    history: tuple[int, ...]
    np_random: np.random.Generator


class Adversary(abc.ABC):
    """Chooses the next subtask each time one is completed (agent 2 of the stagewise game)."""

    @abc.abstractmethod
    def choose(self, context: AdversaryContext) -> int:
        """Return the index of the next subtask; it must be allowed by ``context.allowed``."""


class RandomAdversary(Adversary):
    """Uniformly random over the allowed next subtasks, drawn from the env's generator."""

    def choose(self, context: AdversaryContext) -> int:
        """Pick uniformly among the allowed subtasks."""
        allowed = np.flatnonzero(context.allowed)
        return int(allowed[context.np_random.integers(len(allowed))])

    def __repr__(self) -> str:
        return "RandomAdversary()"


class ExternalAdversary(Adversary):
    """Marks that the next subtask is chosen outside ``step()``, by :meth:`MultiTaskEnv.choose_next_subtask`.

    With it installed, a completing step stops at the final state (``info["awaiting_adversary"]``
    is True, the observation is the completion observation in the completed subtask) and the jump
    happens when the choice arrives. The stagewise game (:mod:`robust_options.envs.game`) uses it to
    give the adversary its own turn.
    """

    def choose(self, context: AdversaryContext) -> int:
        """Never called: the env defers to ``choose_next_subtask``."""
        raise RuntimeError("an ExternalAdversary's choice comes through env.choose_next_subtask()")

    def __repr__(self) -> str:
        return "ExternalAdversary()"


class FixedTaskAdversary(Adversary):
    """Follows a fixed task: after the i-th completion the next subtask is ``task[i]``.

    Past the end of the task it raises, because the env ends the episode when the task is done.
    """

    def __init__(self, task: Sequence[int]) -> None:
        self.task = tuple(int(s) for s in task)

    def choose(self, context: AdversaryContext) -> int:
        """Return the task's subtask at the position after the completed one."""
        position = len(context.history)
        if position >= len(self.task):
            raise ValueError(
                f"task {self.task} has only {len(self.task)} subtasks; a choice for subtask "
                f"{position + 1} was asked for"
            )
        return self.task[position]

    def __repr__(self) -> str:
        return f"FixedTaskAdversary(task={self.task})"


# --------------------------------------------------------------------------------------------
# Relabelling: per-subtask functions on batches of observations.
# --------------------------------------------------------------------------------------------


@runtime_checkable
class SubtaskFunctions(Protocol):
    """Batched per-subtask reward, completion and jump, for envs whose dynamics ignore the subtask.

    All arguments are arrays with a leading batch axis (``subtask`` may be an int or an integer
    array broadcast against the batch). Observations are the ``"observation"`` part of the Dict.
    """

    def reward(
        self,
        observation: np.ndarray,
        action: np.ndarray,
        next_observation: np.ndarray,
        crashed: np.ndarray,
        subtask: np.ndarray | int,
    ) -> np.ndarray:
        """The env's reward for the step in ``subtask``, completion bonus and crash penalty included."""
        ...

    def is_complete(self, observation: np.ndarray, subtask: np.ndarray | int) -> np.ndarray:
        """Whether each observation lies in ``F_subtask``."""
        ...

    def jump(
        self,
        observation: np.ndarray,
        completed_subtask: np.ndarray | int,
        next_subtask: np.ndarray | int,
    ) -> np.ndarray:
        """The observation after the jump from a final state of ``completed_subtask``."""
        ...


# --------------------------------------------------------------------------------------------
# Task parsing.
# --------------------------------------------------------------------------------------------


def parse_subtask(subtask: int | str | np.integer, subtasks: Sequence[str], name: str = "subtask") -> int:
    """Return the index of ``subtask`` given as a name or an index; ``ValueError`` if unknown."""
    if isinstance(subtask, str):
        if subtask not in subtasks:
            raise ValueError(f"{name}: unknown subtask {subtask!r}; the subtasks are {tuple(subtasks)}")
        return list(subtasks).index(subtask)
    return subtask_index(subtask, name, len(subtasks), names=True)


def parse_task(
    task: Sequence[int | str] | str,
    subtasks: Sequence[str],
    successors: np.ndarray | None = None,
) -> tuple[int, ...]:
    """Turn a task (a sequence of subtask names or indices) into a tuple of indices.

    Raises ``ValueError`` for an empty task, an unknown subtask, or (when ``successors`` is given)
    two consecutive subtasks that may not follow each other.
    """
    if isinstance(task, str):
        raise TypeError(f"task must be a sequence of subtasks, not the string {task!r} (wrap it in a list)")
    if isinstance(task, (set, frozenset, Mapping)):
        raise TypeError(f"task must be an ordered sequence of subtasks, got a {type(task).__name__} (it has no order)")
    try:
        items = list(task)
    except TypeError as error:
        raise TypeError(f"task must be a sequence of subtask names or indices, got {type(task).__name__}") from error
    if not items:
        raise ValueError("task must contain at least one subtask")
    indices = tuple(parse_subtask(item, subtasks, name=f"task[{i}]") for i, item in enumerate(items))
    if successors is not None:
        for i, (before, after) in enumerate(itertools.pairwise(indices)):
            if not successors[before, after]:
                raise ValueError(f"task[{i + 1}]: subtask {subtasks[after]!r} may not follow {subtasks[before]!r}")
    return indices


def get_multitask_env(env: gym.Env) -> MultiTaskEnv:
    """Return the :class:`MultiTaskEnv` under ``env``'s wrappers, or raise ``TypeError``."""
    unwrapped = getattr(env, "unwrapped", env)
    if not isinstance(unwrapped, MultiTaskEnv):
        raise TypeError(
            f"expected an env obeying the multi-task contract (a robust_options MultiTaskEnv), "
            f"got {type(unwrapped).__name__}"
        )
    return unwrapped


def require_naive_start(env: gym.Env, who: str) -> MultiTaskEnv:
    """The multi-task env under ``env``, if it offers NAIVE's start distribution; else ``ValueError`` naming ``who``.

    The one check of the optional :meth:`MultiTaskEnv.sample_naive_initial_state` hook, for
    everything that starts episodes from it (the NAIVE baseline, ``SubtaskMDP(start="naive")``).
    """
    multitask = get_multitask_env(env)
    if not multitask.supports_naive_start:
        raise ValueError(
            f"{who} needs the env's hand-chosen start distribution, but {type(multitask).__name__} does not "
            "offer one (it does not override sample_naive_initial_state(subtask))"
        )
    return multitask


def return_bounds(reward_bounds: tuple[float, float], completion_bonus: float, gamma: float) -> tuple[float, float]:
    """The range of every discounted return (and so of every value) when rewards lie in ``reward_bounds``.

    A step's reward lies in ``[low, high + B]`` (at most one completion per step), an episode of
    any length sums ``gamma^t`` times them, so the return lies in
    ``[min(low, 0) / (1 - gamma), max(high + B, 0) / (1 - gamma)]``.
    """
    low, high = (float(bound) for bound in reward_bounds)
    if not (np.isfinite(low) and np.isfinite(high) and low <= high):
        raise ValueError(f"reward_bounds must be finite (low, high) with low <= high, got {reward_bounds!r}")
    gamma = discount(gamma, "gamma")  # in (0, 1): the geometric sum is finite
    return min(low, 0.0) / (1.0 - gamma), max(high + float(completion_bonus), 0.0) / (1.0 - gamma)


# --------------------------------------------------------------------------------------------
# The base env.
# --------------------------------------------------------------------------------------------


class MultiTaskEnv(gym.Env[dict[str, Any], Any], Generic[StateT], abc.ABC):
    """Base class of every multi-task env; see the module docstring for the contract.

    Args:
        observation_space: the space of the ``"observation"`` entry (what the options see).
        action_space: the options' action space.
        subtasks: the subtask names, in index order.
        completion_bonus: B, added to the reward of the step that completes a subtask.
        gamma: the discount factor the env is meant for.
        subtask_time_limit: steps allowed per subtask before truncation (``None``: no limit).
        max_episode_steps: steps allowed per episode before truncation (``None``: no cap).
        initial_subtask: the first subtask (name or index), or ``None`` for a uniformly random one.
        successors: ``(K, K)`` boolean array, ``successors[i, j]`` if subtask j may follow i.
        adversary: who picks the next subtask (default: :class:`RandomAdversary`).
        render_mode: ``"rgb_array"``, ``"human"`` or ``None``.
    """

    # Envs that draw frames (override ``_draw``) declare ["rgb_array", "human"].
    metadata: dict[str, Any] = {"render_modes": [], "render_fps": 10}
    #: ``(low, high)``: every step's reward without the completion bonus lies in it (``None``: not declared).
    reward_bounds: tuple[float, float] | None = None

    def __init__(
        self,
        *,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        subtasks: Sequence[str],
        completion_bonus: float,
        gamma: float,
        subtask_time_limit: int | None,
        max_episode_steps: int | None,
        initial_subtask: int | str | None = None,
        successors: np.ndarray | Sequence[Sequence[bool]] | None = None,
        adversary: Adversary | None = None,
        render_mode: str | None = None,
    ) -> None:
        names = tuple(subtasks)
        if not names:
            raise ValueError("subtasks must name at least one subtask")
        if not all(isinstance(n, str) and n for n in names):
            raise TypeError("subtasks must be non-empty strings")
        if len(set(names)) != len(names):
            raise ValueError(f"subtasks must be distinct, got {names}")
        self.subtasks: tuple[str, ...] = names
        k = len(names)
        if successors is None:
            allowed = np.ones((k, k), dtype=bool)
        else:
            allowed = np.asarray(successors)
            if allowed.shape != (k, k):
                raise ValueError(f"successors must have shape ({k}, {k}), got {allowed.shape}")
            if allowed.dtype != bool:
                if not np.isin(allowed, (0, 1)).all():
                    raise ValueError("successors must be a boolean array")
                allowed = allowed.astype(bool)
            empty = np.flatnonzero(~allowed.any(axis=1))
            if len(empty):
                raise ValueError(
                    f"successors: subtask {names[empty[0]]!r} has no allowed successor "
                    "(every row needs at least one True)"
                )
        self.successors: np.ndarray = allowed.copy()
        self.successors.setflags(write=False)
        self.gamma = discount(gamma, "gamma")
        self.completion_bonus = finite_real(completion_bonus, "completion_bonus")
        self.subtask_time_limit = positive_int(subtask_time_limit, "subtask_time_limit", allow_none=True)
        self.max_episode_steps = positive_int(max_episode_steps, "max_episode_steps", allow_none=True)
        self.initial_subtask: int | None = (
            None if initial_subtask is None else parse_subtask(initial_subtask, names, "initial_subtask")
        )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode

        self.observation_space = spaces.Dict({"observation": observation_space, "subtask": spaces.Discrete(k)})
        self.action_space = action_space
        self._adversary: Adversary = RandomAdversary() if adversary is None else _check_adversary(adversary)

        # Episode state; reset() fills it in.
        self.state: StateT | None = None
        self.current_subtask = 0
        self.history: list[int] = []
        self.subtasks_completed = 0
        self.steps_in_subtask = 0
        self.episode_steps = 0
        # A task given to reset() is followed for that episode only, whatever is installed.
        self._task_adversary: FixedTaskAdversary | None = None
        self._task_length: int | None = None
        # Candidates of a completion whose next subtask an ExternalAdversary has yet to choose.
        self._pending: tuple[int, list[StateT]] | None = None
        self._episode_over = False
        self._trace: list[tuple[float, float]] = []
        self._window: HumanWindow | None = None

    # ---------------------------------------------------------------- structure
    @property
    def num_subtasks(self) -> int:
        """K, the number of subtasks."""
        return len(self.subtasks)

    @property
    def adversary(self) -> Adversary:
        """The installed adversary (a fixed task given to ``reset`` overrides it for one episode)."""
        return self._adversary

    def set_adversary(self, adversary: Adversary | None) -> None:
        """Install the adversary that picks next subtasks from now on (``None``: uniform random)."""
        self._adversary = RandomAdversary() if adversary is None else _check_adversary(adversary)

    @property
    def subtask_functions(self) -> SubtaskFunctions | None:
        """Batched per-subtask reward/completion/jump for relabelling, or ``None`` where unavailable."""
        return None

    def current_observation(self) -> dict[str, Any]:
        """The observation of the current state in the current subtask (what the last reset, step or jump returned).

        After a completion that waits for an external adversary, it is the completion observation
        in the completed subtask; after :meth:`choose_next_subtask`, the post-jump one.
        """
        if self.state is None:
            raise RuntimeError("current_observation() needs an episode: call reset() first")
        return self._dict_observation(self._observe(self.state, self.current_subtask), self.current_subtask)

    # ---------------------------------------------------------------- optional hook: NAIVE's start distribution
    def sample_naive_initial_state(self, subtask: int) -> StateT:
        """A start state for ``subtask`` from the env's hand-chosen NAIVE distribution (from ``self.np_random``).

        Optional (the NAIVE baseline needs it, nothing else does): envs that offer one override this
        method, and :attr:`supports_naive_start` then says ``True``. The base raises
        ``NotImplementedError``. A state it returns must pass ``reset(options={"initial_state": ...})``.
        """
        raise NotImplementedError(f"{type(self).__name__} offers no NAIVE start distribution")

    @property
    def supports_naive_start(self) -> bool:
        """Whether the env overrides :meth:`sample_naive_initial_state` (NAIVE can train on it)."""
        method = getattr(type(self), "sample_naive_initial_state", None)
        return callable(method) and method is not MultiTaskEnv.sample_naive_initial_state

    # ---------------------------------------------------------------- optional hook: moves that complete
    def completing_moves(self, subtask: int) -> list[tuple[StateT, Any]]:
        """``(initial_state, action)`` pairs whose one step completes ``subtask`` for certain.

        Optional: the contract checker (:func:`~robust_options.envs.env_checker.check_multitask_env`)
        starts each pair with ``reset(options={"initial_subtask": subtask, "initial_state": ...})``,
        so that every subtask's completion, jump and candidate observations are checked without a
        policy that completes subtasks. Each state must pass ``reset``'s ``initial_state`` check. The
        base raises ``NotImplementedError``; an empty list says that no single move completes
        ``subtask`` for certain (a stochastic env).
        """
        raise NotImplementedError(f"{type(self).__name__} names no completing moves")

    # ---------------------------------------------------------------- hooks for subclasses
    @abc.abstractmethod
    def _sample_initial_state(self, subtask: int) -> StateT:
        """Draw a start state (from ``self.np_random``) for an episode beginning in ``subtask``."""

    @abc.abstractmethod
    def _check_initial_state(self, state: Any, subtask: int) -> StateT:
        """Validate a user-given initial state; return it in internal form or raise ``ValueError``."""

    @abc.abstractmethod
    def _transition(self, state: StateT, action: Any, subtask: int) -> tuple[StateT, float, bool]:
        """One step of the dynamics: ``(next_state, reward without bonus, crashed)``."""

    @abc.abstractmethod
    def _is_complete(self, state: StateT, subtask: int) -> bool:
        """Whether ``state`` lies in ``F_subtask``."""

    @abc.abstractmethod
    def _jump(self, state: StateT, completed: int, next_subtask: int) -> StateT:
        """The state after the jump from a final state of ``completed`` into ``next_subtask``."""

    @abc.abstractmethod
    def _observe(self, state: StateT, subtask: int) -> Any:
        """The ``"observation"`` entry for ``state`` in ``subtask``."""

    def _jump_candidates(self, state: StateT, completed: int) -> list[StateT]:
        """Post-jump states for every candidate next subtask; override for stochastic jumps."""
        return [self._jump(state, completed, nxt) for nxt in range(self.num_subtasks)]

    def _on_reset(self) -> None:
        """Called after a reset has set the episode state."""

    def _on_step(self, previous: StateT, action: Any, info: dict[str, Any]) -> None:
        """Called at the end of every step, before any jump (``self.trace`` already ends where the step did)."""

    def _on_jump(self) -> None:
        """Called after the state jumped into the next subtask."""

    # ---------------------------------------------------------------- rendering
    def _draw(self) -> np.ndarray:
        """The ``(H, W, 3)`` uint8 frame of the current situation (``self.trace``: the path in this subtask).

        Envs that declare render modes in ``metadata`` override it.
        """
        raise RuntimeError(f"{type(self).__name__} declares render modes but does not draw frames (override _draw)")

    def _trace_point(self, state: StateT) -> tuple[float, float] | None:
        """Where ``state`` is drawn on the path (``None``: the env draws no path)."""
        return None

    @property
    def trace(self) -> list[tuple[float, float]]:
        """The path drawn for the current subtask: the points since the last jump (recorded when rendering)."""
        return self._trace

    def _restart_trace(self) -> None:
        self._trace = []
        assert self.state is not None  # called once reset() or a step set the state
        self._extend_trace(self.state)

    def _extend_trace(self, state: StateT) -> None:
        if self.render_mode is not None:
            point = self._trace_point(state)
            if point is not None:
                self._trace.append((float(point[0]), float(point[1])))

    def render(self) -> np.ndarray | None:
        """The frame (``"rgb_array"``), or show it in a window (``"human"``), or nothing (no ``render_mode``)."""
        if self.render_mode is None:
            return None
        frame = self._draw()
        if self.render_mode == "human":
            if self._window is None:
                self._window = HumanWindow(type(self).__name__, self.metadata.get("render_fps", 10))
            self._window.show(frame)
            return None
        return frame

    def close(self) -> None:
        """Close the human-mode window, if any."""
        if self._window is not None:
            self._window.close()
            self._window = None

    # ---------------------------------------------------------------- Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode.

        ``options`` may hold ``task`` (a sequence of subtask names or indices, followed for this
        episode), ``max_subtasks`` (end the episode with success after that many completions),
        ``initial_subtask`` (name or index) and ``initial_state`` (in the env's documented form).
        """
        super().reset(seed=seed)
        if options is not None and not isinstance(options, Mapping):
            raise TypeError(f"options must be a dict (or None), got {type(options).__name__} {options!r}")
        options = {} if options is None else dict(options)
        unknown = set(options) - {"task", "max_subtasks", "initial_subtask", "initial_state"}
        if unknown:
            raise ValueError(
                f"options: unknown keys {sorted(unknown)}; allowed are task, max_subtasks, "
                "initial_subtask, initial_state"
            )
        task = None
        if options.get("task") is not None:
            task = parse_task(options["task"], self.subtasks, self.successors)
        max_subtasks = options.get("max_subtasks")
        if max_subtasks is not None:
            max_subtasks = positive_int(max_subtasks, "options['max_subtasks']")
            if task is not None and max_subtasks != len(task):
                raise ValueError(f"options: max_subtasks={max_subtasks} contradicts a task of length {len(task)}")

        if task is not None:
            subtask = task[0]
            if options.get("initial_subtask") is not None:
                given = parse_subtask(options["initial_subtask"], self.subtasks, "options['initial_subtask']")
                if given != subtask:
                    raise ValueError("options: initial_subtask differs from the task's first subtask")
            self._task_adversary = FixedTaskAdversary(task)
            self._task_length = len(task)
        else:
            if options.get("initial_subtask") is not None:
                subtask = parse_subtask(options["initial_subtask"], self.subtasks, "options['initial_subtask']")
            elif self.initial_subtask is not None:
                subtask = self.initial_subtask
            else:
                subtask = int(self.np_random.integers(self.num_subtasks))
            self._task_adversary = None
            self._task_length = max_subtasks

        if options.get("initial_state") is not None:
            state = self._check_initial_state(options["initial_state"], subtask)
        else:
            state = self._sample_initial_state(subtask)

        self.state = state
        self.current_subtask = subtask
        self.history = [subtask]
        self.subtasks_completed = 0
        self.steps_in_subtask = 0
        self.episode_steps = 0
        self._pending = None
        self._episode_over = False
        self._restart_trace()
        self._on_reset()
        if self.render_mode == "human":
            self.render()
        info: dict[str, Any] = {"subtasks_completed": 0}
        return self._dict_observation(self._observe(state, subtask), subtask), info

    def step(self, action: Any):
        """Take one step of the current subtask's option; see the module docstring for ``info``."""
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        if self._pending is not None:
            raise RuntimeError("a subtask was completed: call choose_next_subtask() before step()")
        if self._episode_over:
            logger.warn(
                "step() called after the episode ended (terminated or truncated); call reset() first: "
                "what follows is outside the multi-task MDP"
            )
        action = self._prepare_action(action)
        previous = self.state
        subtask = self.current_subtask
        state, reward, crashed = self._transition(previous, action, subtask)
        step_end = state  # where the step ended, before any jump
        self.steps_in_subtask += 1
        self.episode_steps += 1
        terminated = bool(crashed)
        info: dict[str, Any] = {"subtask_completed": False, "crashed": bool(crashed)}

        if not crashed and self._is_complete(state, subtask):
            reward += self.completion_bonus
            self.subtasks_completed += 1
            allowed = self.successors[subtask]
            candidates = self._jump_candidates(state, subtask)
            candidate_observations = np.stack([np.asarray(self._observe(c, nxt)) for nxt, c in enumerate(candidates)])
            info.update(
                subtask_completed=True,
                completed_subtask=subtask,
                allowed_next_subtasks=allowed.copy(),
                candidate_observations=candidate_observations,
                completion_observation=np.asarray(self._observe(state, subtask)),
            )
            if self._task_length is not None and self.subtasks_completed >= self._task_length:
                terminated = True
                info["next_subtask"] = None
                info["is_success"] = True
            else:
                adversary = self._task_adversary if self._task_adversary is not None else self._adversary
                self.steps_in_subtask = 0
                if isinstance(adversary, ExternalAdversary):
                    self._pending = (subtask, candidates)
                    info["next_subtask"] = None
                    info["awaiting_adversary"] = True
                else:
                    context = AdversaryContext(
                        completed_subtask=subtask,
                        allowed=allowed,
                        candidate_observations=candidate_observations,
                        history=tuple(self.history),
                        np_random=self.np_random,
                    )
                    nxt = self._validate_choice(adversary.choose(context), subtask)
                    info["next_subtask"] = nxt
                    state = candidates[nxt]
                    self.current_subtask = nxt
                    self.history.append(nxt)

        self.state = state
        timed_out = self.subtask_time_limit is not None and self.steps_in_subtask >= self.subtask_time_limit
        truncated = not terminated and (
            timed_out or (self.max_episode_steps is not None and self.episode_steps >= self.max_episode_steps)
        )
        if truncated and timed_out:
            info["subtask_timed_out"] = True
        if terminated and crashed and self._task_length is not None:
            info["is_success"] = False
        elif truncated and self._task_length is not None:
            info["is_success"] = False
        info["subtasks_completed"] = self.subtasks_completed
        self._episode_over = terminated or truncated
        self._extend_trace(step_end)
        self._on_step(previous, action, info)
        if info.get("next_subtask") is not None:
            self._restart_trace()
            self._on_jump()
        if self.render_mode == "human":
            self.render()
        if info["subtask_completed"]:
            # No jump (task over, or awaiting the adversary), or the jump's observation, already computed.
            nxt = info["next_subtask"]
            observation = info["completion_observation"] if nxt is None else info["candidate_observations"][nxt].copy()
        else:
            observation = self._observe(state, subtask)
        return self._dict_observation(observation, self.current_subtask), float(reward), terminated, truncated, info

    def choose_next_subtask(self, subtask: int | str) -> tuple[dict[str, Any], dict[str, Any]]:
        """Apply an external adversary's choice after a completion; return ``(observation, info)``.

        Only valid right after a step that reported ``info["awaiting_adversary"]``.
        """
        if self._pending is None:
            raise RuntimeError("choose_next_subtask() is only valid right after a completion awaiting the adversary")
        completed, candidates = self._pending
        nxt = self._validate_choice(parse_subtask(subtask, self.subtasks, "subtask"), completed)
        self._pending = None
        self.state = candidates[nxt]
        self.current_subtask = nxt
        self.history.append(nxt)
        info = {"subtasks_completed": self.subtasks_completed, "next_subtask": nxt}
        self._restart_trace()
        self._on_jump()
        if self.render_mode == "human":
            self.render()
        return self.current_observation(), info

    @property
    def awaiting_adversary(self) -> bool:
        """Whether a completion waits for :meth:`choose_next_subtask` (external adversary only)."""
        return self._pending is not None

    # ---------------------------------------------------------------- helpers
    def _validate_choice(self, choice: Any, completed: int) -> int:
        choice = integer(choice, "the adversary's choice", rule="an integer subtask index")
        allowed = self.successors[completed]
        if not (0 <= choice < self.num_subtasks and allowed[choice]):
            raise ValueError(
                f"the adversary chose subtask {choice}, which may not follow "
                f"{self.subtasks[completed]!r} (allowed: {np.flatnonzero(allowed).tolist()})"
            )
        return choice

    def _dict_observation(self, observation: Any, subtask: int) -> dict[str, Any]:
        return {"observation": observation, "subtask": np.int64(subtask)}

    def _prepare_action(self, action: Any) -> Any:
        """Validate an action; clip it into a ``Box`` action space (SB3 convention)."""
        space = self.action_space
        if isinstance(space, spaces.Box):
            try:
                array = real_array(action)
            except (TypeError, ValueError):
                raise ValueError(f"action must be numbers of shape {space.shape}, got {action!r}") from None
            if array.shape != space.shape:
                if array.size == int(np.prod(space.shape)):
                    array = array.reshape(space.shape)
                else:
                    raise ValueError(f"action must have shape {space.shape}, got {np.shape(action)}")
            if not np.isfinite(array).all():
                raise ValueError(f"action must be finite, got {action!r}")
            return np.clip(array, space.low, space.high)
        if isinstance(space, spaces.Discrete):
            array = np.asarray(action)
            if array.size != 1 or not np.issubdtype(array.dtype, np.integer):
                raise ValueError(f"action must be an integer in [0, {space.n}), got {action!r}")
            value = int(array.reshape(()))
            if not space.start <= value < space.start + space.n:
                raise ValueError(f"action must be an integer in [{space.start}, {space.start + space.n}), got {value}")
            return value
        if not space.contains(action):
            raise ValueError(f"action {action!r} is not in the action space {space}")
        return action


def _check_adversary(adversary: Any) -> Adversary:
    if not callable(getattr(adversary, "choose", None)):
        raise TypeError(f"adversary must have a choose(context) method, got {type(adversary).__name__}")
    return adversary
