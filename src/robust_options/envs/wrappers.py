"""Wrappers over multi-task envs: the subtask MDP ``M_sigma^V`` and a transform of every observation.

:class:`TransformMultiTaskObservation` applies one function to every inner observation the env
hands out: the step's, the candidates after a jump, the completion observation, the training
adversary's view, and (given the inverse) the relabelling functions'. Gymnasium's own observation
wrappers transform the step's observation only, which would train on one view of the states and
value jumps on another.

The subtask MDP ``M_sigma^V`` (paper, Section 3.1) over any multi-task env.

Given a multi-task env, a subtask ``sigma`` and a value estimate ``V``, :class:`SubtaskMDP`
behaves like the env in ``sigma`` until ``F_sigma`` is reached, and then ends. The paper's
``M_sigma^V`` moves from a final state ``s`` to a dead state, paying the extended value
``V^(s, sigma) = min over sigma' of V(s''_sigma', sigma')`` on that last move; ending the episode on
the completing step and adding the discounted value to its reward is the same MDP:

* the step that completes ``sigma`` **terminates**, paying the env's reward (which already holds
  the completion bonus B) plus, with ``bonus="robust"`` (AROSAC),
  ``gamma * min over allowed sigma' of V(s''_sigma', sigma')``, where ``s''_sigma'`` is the post-jump
  observation for candidate ``sigma'`` (``info["candidate_observations"]``); with
  ``bonus="plain"`` (DAGGER, NAIVE) just the env's reward;
* a crash terminates (the env's reward, crash penalty included);
* the env's per-subtask time limit (and its episode cap) **truncates**.

Spaces: the observation is the env's inner ``"observation"`` entry only (the subtask is fixed);
the action space is the env's.

Resets draw the start state of ``sigma`` with ``start="env"`` from the initial-state set ``D``
(:attr:`SubtaskMDP.initial_states`, uniformly) with probability ``mix`` when ``D`` is not empty,
else from the env's own start distribution; with ``start="naive"`` always from the env's
hand-chosen NAIVE distribution (``env.unwrapped.sample_naive_initial_state(subtask)``).
``reset(options={"initial_state": s})`` pins a start state.

``V`` is either an object with ``candidate_values(candidate_observations, generator) -> (K,)``
(the protocol of :class:`robust_options.algos.rosac.rosac.PolicySnapshot`; ``generator`` is a
``torch.Generator`` for the sampled action inside V~) or a plain callable
``V(candidate_observations) -> (K,)``.

Determinism: every random draw (the start-state choice, the NAIVE sample, the seed of V~'s
generator) comes from the wrapped env's ``np_random``, which ``reset(seed=...)`` seeds.

Extra ``info`` keys: ``is_success`` (the subtask was completed) on every step; on the completing
step ``plain_reward`` (the env's reward) and, with the robust bonus, ``completion_value`` (the
min over allowed successors of V).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Iterable
from typing import Any, cast

import gymnasium as gym
import numpy as np

from robust_options._validation import discount, probability
from robust_options.envs.core import (
    Adversary,
    AdversaryContext,
    SubtaskFunctions,
    get_multitask_env,
    parse_subtask,
    require_naive_start,
)

__all__ = ["BONUSES", "STARTS", "SubtaskMDP", "TransformMultiTaskObservation", "min_successor_value"]

BONUSES = ("robust", "plain")
STARTS = ("env", "naive")


def min_successor_value(
    value: Any, candidate_observations: np.ndarray, allowed: np.ndarray, np_random: np.random.Generator
) -> float:
    """``min over allowed sigma' of V(s''_sigma', sigma')`` for one completion.

    ``value`` follows the protocol of the module docstring; when it takes a generator, the generator
    is seeded from ``np_random`` so the sampled action inside V~ is reproducible.
    """
    allowed = np.asarray(allowed, dtype=bool)
    if not allowed.any():
        raise ValueError("allowed: at least one next subtask must be allowed")
    if callable(getattr(value, "candidate_values", None)):
        import torch  # only value estimates that sample actions need torch

        generator = torch.Generator().manual_seed(int(np_random.integers(2**63 - 1)))
        values = value.candidate_values(candidate_observations, generator)
    else:
        values = value(candidate_observations)
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.shape != allowed.shape:
        raise ValueError(f"value: expected {allowed.shape[0]} candidate values (one per subtask), got {values.shape}")
    return float(values[allowed].min())


class SubtaskMDP(gym.Wrapper):
    """``M_sigma^V``: the env in one subtask, ending at completion with the (robust) completion reward.

    See the module docstring for the reward, termination, spaces and resets.

    Args:
        env: a multi-task env (any wrappers around a :class:`~robust_options.envs.core.MultiTaskEnv`).
        subtask: the subtask ``sigma`` (name or index).
        value: the value estimate ``V`` (robust bonus only).
        bonus: ``"robust"`` (AROSAC: add ``gamma * min V`` at completion) or ``"plain"`` (DAGGER,
            NAIVE); ``None`` picks ``"robust"`` when a value is given, else ``"plain"``.
        initial_states: the initial-state set ``D`` of this subtask (states in the form
            ``reset(options={"initial_state": ...})`` accepts); grown with :meth:`add_initial_states`.
        mix: probability that a reset draws from ``D`` (when ``D`` is not empty).
        start: ``"env"`` (``D`` mixed with the env's start distribution) or ``"naive"`` (the env's
            hand-chosen NAIVE distribution; no ``D``).
        gamma: the discount of the bonus (default: the env's ``gamma``).
    """

    def __init__(
        self,
        env: gym.Env,
        subtask: int | str,
        *,
        value: Any = None,
        bonus: str | None = None,
        initial_states: Iterable[Any] | None = None,
        mix: float = 0.75,
        start: str = "env",
        gamma: float | None = None,
    ) -> None:
        super().__init__(env)
        self.multitask = get_multitask_env(env)
        self.subtask = parse_subtask(subtask, self.multitask.subtasks, "subtask")
        if bonus is None:
            bonus = "plain" if value is None else "robust"
        if bonus not in BONUSES:
            raise ValueError(f"bonus must be one of {BONUSES}, got {bonus!r}")
        if bonus == "plain" and value is not None:
            raise ValueError("value: a value estimate is only used with bonus='robust'; the plain reward ignores it")
        self.bonus = bonus
        self._value: Any = None
        if value is not None:
            self.set_value(value)
        if start not in STARTS:
            raise ValueError(f"start must be one of {STARTS}, got {start!r}")
        if start == "naive":
            require_naive_start(self.multitask, "start='naive'")
            if initial_states:
                raise ValueError("initial_states: start='naive' draws from the env's NAIVE distribution only (no D)")
        self.start = start
        self.mix = probability(mix, "mix")
        self.gamma = discount(self.multitask.gamma if gamma is None else gamma, "gamma")
        self.initial_states: list[Any] = []
        if initial_states is not None:
            self.add_initial_states(initial_states)
        self.observation_space = cast(gym.spaces.Dict, self.multitask.observation_space)["observation"]
        self.action_space = env.action_space
        self.statistics = self._empty_statistics()
        self._episode_return = 0.0

    # ------------------------------------------------------------------ configuration
    @property
    def value(self) -> Any:
        """The value estimate ``V`` of the robust bonus (``None`` with the plain reward)."""
        return self._value

    def set_value(self, value: Any) -> None:
        """Install the value estimate used by the robust completion reward (AROSAC's frozen V~)."""
        if self.bonus != "robust":
            raise ValueError("value: a value estimate is only used with bonus='robust'")
        if value is None or not (callable(value) or callable(getattr(value, "candidate_values", None))):
            raise TypeError(
                "value must have candidate_values(candidate_observations, generator) or be a callable "
                f"V(candidate_observations), got {type(value).__name__}"
            )
        self._value = value

    def add_initial_states(self, states: Iterable[Any]) -> None:
        """Add start states of this subtask to ``D`` (DAgger aggregation)."""
        if self.start == "naive":
            raise ValueError("initial_states: start='naive' has no initial-state set D")
        self.initial_states.extend(copy.deepcopy(list(states)))

    @staticmethod
    def _empty_statistics() -> dict[str, float]:
        return {"episodes": 0, "completions": 0, "crashes": 0, "truncations": 0, "return_sum": 0.0, "steps": 0}

    def reset_statistics(self) -> dict[str, float]:
        """Return the episode counters since the last call (ended episodes only) and zero them."""
        statistics, self.statistics = self.statistics, self._empty_statistics()
        return statistics

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode in the subtask; ``options`` may pin ``initial_state``."""
        options = {} if options is None else dict(options)
        unknown = set(options) - {"initial_state"}
        if unknown:
            raise ValueError(f"options: unknown keys {sorted(unknown)}; SubtaskMDP accepts initial_state only")
        # max_subtasks=1 makes the env end the episode at completion, before any adversary is asked.
        base = {"initial_subtask": self.subtask, "max_subtasks": 1}
        seeded = None
        if seed is not None:
            # Seeds the env's generator, from which every draw below comes; the episode it starts
            # (from the env's own distribution) is kept when that is what the draw picks.
            seeded = self.env.reset(seed=seed, options=base)
        state = options.get("initial_state")
        if state is None:
            state = self._draw_initial_state()
        if state is None and seeded is not None:
            observation, info = seeded
        else:
            observation, info = self.env.reset(options={**base, "initial_state": state})
        self._episode_return = 0.0
        return observation["observation"], info

    def _draw_initial_state(self) -> Any:
        """A start state from NAIVE's distribution or ``D``; ``None`` for the env's own distribution."""
        rng = self.np_random
        if self.start == "naive":
            # An optional hook of the contract, checked in __init__ for start="naive".
            return self.multitask.sample_naive_initial_state(self.subtask)
        if self.initial_states and rng.random() < self.mix:
            return self.initial_states[int(rng.integers(len(self.initial_states)))]
        return None

    def step(self, action: Any):
        """One step in the subtask; see the module docstring for reward and termination."""
        observation, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        completed = bool(info.get("subtask_completed", False))
        info["is_success"] = completed
        if completed:
            terminated, truncated = True, False
            info["plain_reward"] = float(reward)
            if self.bonus == "robust":
                if self._value is None:
                    raise RuntimeError("bonus='robust' needs a value estimate: call set_value() before stepping")
                value = min_successor_value(
                    self._value, info["candidate_observations"], info["allowed_next_subtasks"], self.np_random
                )
                info["completion_value"] = value
                reward = float(reward) + self.gamma * value
        self._episode_return += float(reward)
        self.statistics["steps"] += 1
        if terminated or truncated:
            self.statistics["episodes"] += 1
            self.statistics["completions"] += int(completed)
            self.statistics["crashes"] += int(bool(info.get("crashed", False)))
            self.statistics["truncations"] += int(bool(truncated))
            self.statistics["return_sum"] += self._episode_return
        return observation["observation"], float(reward), bool(terminated), bool(truncated), info

    def __repr__(self) -> str:
        return (
            f"SubtaskMDP({self.env!r}, subtask={self.multitask.subtasks[self.subtask]!r}, bonus={self.bonus!r}, "
            f"start={self.start!r}, |D|={len(self.initial_states)})"
        )


class _TransformedAdversary(Adversary):
    """An adversary shown the transformed candidate observations (what the options see)."""

    def __init__(self, adversary: Adversary, wrapper: TransformMultiTaskObservation) -> None:
        self.adversary = adversary
        self.wrapper = wrapper

    def choose(self, context: AdversaryContext) -> int:
        """The wrapped adversary's choice on the transformed context."""
        candidates = self.wrapper.transform(context.candidate_observations, lead=1)
        return self.adversary.choose(dataclasses.replace(context, candidate_observations=candidates))

    def __repr__(self) -> str:
        return f"{self.adversary!r} (on transformed observations)"


class _TransformedFunctions:
    """The env's relabelling functions on transformed observations: inverse in, transform out."""

    def __init__(self, functions: SubtaskFunctions, wrapper: TransformMultiTaskObservation) -> None:
        self.functions = functions
        self.wrapper = wrapper

    def _raw(self, observation: np.ndarray) -> np.ndarray:
        return self.wrapper.untransform(np.asarray(observation))

    def reward(
        self,
        observation: np.ndarray,
        action: np.ndarray,
        next_observation: np.ndarray,
        crashed: np.ndarray,
        subtask: np.ndarray | int,
    ) -> np.ndarray:
        """The env's reward, from the raw observations behind the transformed ones."""
        return self.functions.reward(self._raw(observation), action, self._raw(next_observation), crashed, subtask)

    def is_complete(self, observation: np.ndarray, subtask: np.ndarray | int) -> np.ndarray:
        """Completion, from the raw observations."""
        return self.functions.is_complete(self._raw(observation), subtask)

    def jump(
        self, observation: np.ndarray, completed_subtask: np.ndarray | int, next_subtask: np.ndarray | int
    ) -> np.ndarray:
        """The transformed observation after the jump from the raw one."""
        jumped = np.asarray(self.functions.jump(self._raw(observation), completed_subtask, next_subtask))
        return self.wrapper.transform(jumped, lead=jumped.ndim - len(self.wrapper.inner_shape(raw=True)))


class TransformMultiTaskObservation(gym.Wrapper):
    """Apply ``func`` to every inner observation of a multi-task env, candidates after a jump included.

    Use it for a fixed transform of the observations (scaling the F1/10th LiDAR, clipping,
    selecting features); ROSAC's running normalisation is ``policy_kwargs={"normalize_observations":
    True}``. The step's and reset's ``observation["observation"]``, ``info["candidate_observations"]``
    (row by row), ``info["completion_observation"]``, :meth:`current_observation`,
    :meth:`choose_next_subtask`'s observation and the candidates an adversary installed with
    :meth:`set_adversary` sees (ROSAC's exploration adversary values them with the policy) are all
    transformed, so the critic target, the adversary and acting read one view of the states.

    Relabelling recomputes rewards, completions and jumps from stored observations, which are
    transformed: with ``inverse`` (raw observations from transformed ones) :attr:`subtask_functions`
    computes them from the raw observations and transforms the jumps; without it the wrapper
    offers no relabelling functions (``None``), and ROSAC trains each option on its own steps.

    Args:
        env: a multi-task env (any wrappers around a :class:`~robust_options.envs.core.MultiTaskEnv`).
        func: maps an array of inner observations with any leading axes, ``(..., *shape)``, to
            ``(..., *observation_space.shape)``, row by row (numpy's elementwise operations do).
        observation_space: the space of the transformed inner observations (a ``Box``).
        inverse: maps transformed observations back to raw ones, the same way (optional).
    """

    def __init__(
        self,
        env: gym.Env,
        func: Any,
        observation_space: gym.spaces.Box,
        inverse: Any = None,
    ) -> None:
        super().__init__(env)
        self.multitask = get_multitask_env(env)
        if not callable(func):
            raise TypeError(f"func must be callable, got {type(func).__name__}")
        if inverse is not None and not callable(inverse):
            raise TypeError(f"inverse must be callable or None, got {type(inverse).__name__}")
        if not isinstance(observation_space, gym.spaces.Box):
            raise TypeError(f"observation_space must be a gymnasium.spaces.Box, got {type(observation_space).__name__}")
        self.func, self.inverse = func, inverse
        outer = cast(gym.spaces.Dict, env.observation_space)
        self._raw_space = outer["observation"]
        self.observation_space = gym.spaces.Dict({"observation": observation_space, "subtask": outer["subtask"]})

    def inner_shape(self, raw: bool = False) -> tuple[int, ...]:
        """The shape of one inner observation, transformed (or ``raw``)."""
        space = self._raw_space if raw else cast(gym.spaces.Dict, self.observation_space)["observation"]
        return tuple(space.shape or ())

    def _apply(self, function: Any, name: str, observations: Any, lead: int, out: gym.spaces.Space) -> np.ndarray:
        observations = np.asarray(observations)
        result = np.asarray(function(observations), dtype=out.dtype)
        expected = observations.shape[:lead] + tuple(out.shape or ())
        if result.shape != expected:
            raise ValueError(
                f"{name} must map {observations.shape} observations to shape {expected}, got {result.shape}"
            )
        return result

    def transform(self, observations: Any, lead: int = 0) -> np.ndarray:
        """``func`` on raw inner observations with ``lead`` leading axes, checked against the space's shape."""
        space = cast(gym.spaces.Dict, self.observation_space)["observation"]
        return self._apply(self.func, "func", observations, lead, space)

    def untransform(self, observations: np.ndarray) -> np.ndarray:
        """``inverse`` on transformed inner observations (any leading axes)."""
        if self.inverse is None:
            raise ValueError("inverse: this wrapper was built without one, so raw observations cannot be recovered")
        lead = observations.ndim - len(self.inner_shape())
        return self._apply(self.inverse, "inverse", observations, lead, self._raw_space)

    def _observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        return {**observation, "observation": self.transform(observation["observation"])}

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        if "candidate_observations" not in info and "completion_observation" not in info:
            return info
        info = dict(info)
        if "candidate_observations" in info:
            info["candidate_observations"] = self.transform(info["candidate_observations"], lead=1)
        if "completion_observation" in info:
            info["completion_observation"] = self.transform(info["completion_observation"])
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """The env's reset, transformed."""
        observation, info = self.env.reset(seed=seed, options=options)
        return self._observation(observation), self._info(info)

    def step(self, action: Any):
        """The env's step, transformed (observation and the completion's observations in ``info``)."""
        observation, reward, terminated, truncated, info = self.env.step(action)
        return self._observation(observation), reward, terminated, truncated, self._info(info)

    def set_adversary(self, adversary: Adversary | None) -> None:
        """Install ``adversary`` in the env, shown transformed candidate observations."""
        wrapped = None if adversary is None else _TransformedAdversary(adversary, self)
        self.env.get_wrapper_attr("set_adversary")(wrapped)

    def current_observation(self) -> dict[str, Any]:
        """The env's current observation, transformed."""
        return self._observation(self.env.get_wrapper_attr("current_observation")())

    def choose_next_subtask(self, subtask: int | str) -> tuple[dict[str, Any], dict[str, Any]]:
        """The env's ``choose_next_subtask``, its observation transformed."""
        observation, info = self.env.get_wrapper_attr("choose_next_subtask")(subtask)
        return self._observation(observation), info

    @property
    def subtask_functions(self) -> _TransformedFunctions | None:
        """The env's relabelling functions on transformed observations (``None`` without ``inverse``)."""
        functions = self.env.get_wrapper_attr("subtask_functions")
        if functions is None or self.inverse is None:
            return None
        return _TransformedFunctions(functions, self)
