"""The subtask MDP ``M_sigma^V`` (paper, Section 3.1) over any multi-task env.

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
(the protocol of :class:`robust_options.algos.rosac.PolicySnapshot`; ``generator`` is a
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
from collections.abc import Iterable
from typing import Any, cast

import gymnasium as gym
import numpy as np

from robust_options._validation import discount, probability
from robust_options.envs.core import get_multitask_env, parse_subtask, require_naive_start

__all__ = ["BONUSES", "STARTS", "SubtaskMDP", "min_successor_value"]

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
