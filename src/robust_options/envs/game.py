"""The stagewise zero-sum Markov game G of a multi-task env, as a PettingZoo AEC environment.

The paper (Section 3) reduces robust subtask learning to a two-agent zero-sum game
``G = (S x Sigma, A_1, A_2, P, R, gamma_bar, eta_bar)``. Its states split into ``S_1`` (the current
subtask is not complete: agent 1, the options, acts and the multi-task env takes a step) and ``S_2``
(a final state of the current subtask was reached: agent 2, the adversary, picks the next subtask
and the state jumps). :class:`StagewiseGame` plays G on any env obeying the multi-task contract of
:mod:`robust_options.envs.core`.

Agents (``possible_agents``): ``"options"`` and ``"adversary"``.

Turn order follows the game, not a cycle: the options act until a step completes a subtask; then
the adversary acts once (the jump, no env step); then the options again. A game starts with the
options.

Spaces:

* ``"options"``: the env's action space; observation = the env's ``Dict(observation, subtask)``.
  During the adversary's turn it is the observation of the final state, still in the completed
  subtask; after the adversary's move, the observation after the jump into the chosen subtask.
* ``"adversary"``: ``Discrete(K)`` (the next subtask); observation =
  ``Dict(completed_subtask=Discrete(K), candidate_observations=<(K, *obs_shape) space>,
  action_mask=Box(0, 1, (K,), int8))``. ``candidate_observations[k]`` is the options' observation
  after the jump into subtask ``k``; it is a ``Box`` (or ``MultiDiscrete``, ``MultiBinary``)
  matching the env's inner observation space. ``action_mask`` marks the subtasks allowed next.
  Outside its turn the adversary observes a blank observation: ``completed_subtask = 0``,
  candidates at the space's zero point (zero clipped into a ``Box``, ``start`` of a
  ``MultiDiscrete``) and an all-zero mask, the PettingZoo sign for "no legal move now".

Rewards are zero-sum: an options' step with env reward ``r`` gives ``r`` to the options and ``-r``
to the adversary; the adversary's move gives 0 to both (``R_bar`` is 0 on ``S_2``). ``last()``
reports each agent's reward accumulated since its previous turn, as PettingZoo requires.

Discount: ``infos[agent]["discount"]`` is ``gamma_bar`` of the step just taken, for both agents:
the env's ``gamma`` after an options' step, ``1.0`` after the adversary's move (a change of
subtask is not a step of the multi-task MDP), and ``1.0`` after ``reset`` (no step taken yet).
The options' ``infos`` also carry the wrapped env's info of the step (after the adversary's move,
the info returned by ``choose_next_subtask``).

Termination and truncation of the env (a crash, a completed task, a time limit) end the game for
both agents; each then takes its final ``step(None)`` (options first), after which ``agents`` is
empty. A completion that coincides with a truncation ends the game without the adversary's move;
the options' info still carries every candidate observation.

Length: the game ends when the wrapped env does; ``env("RobustRooms-v0", max_episode_steps=N)``
caps it at N options' steps (gymnasium's ``TimeLimit`` truncates both agents). PettingZoo's
``max_cycles`` is refused: it counts cycles in which every agent acts once, which the turns here
are not (so ``pettingzoo.test.max_cycles_test``, which asserts that, does not apply).

``reset(seed=..., options=...)`` seeds the wrapped env (the only source of randomness) and forwards
``initial_state``, ``initial_subtask`` and ``max_subtasks`` to it. A ``task`` is rejected with
``ValueError``: in the game the adversary agent picks every next subtask (play it by the task to
follow one). Other keys are ignored with a warning.

The game installs :class:`~robust_options.envs.core.ExternalAdversary` on the wrapped env, so the
env stops at every completion until :meth:`MultiTaskEnv.choose_next_subtask` is called. Gymnasium
wrappers around the env may change actions but not observations (the observation after a jump
comes from the unwrapped env).

Observation modes: ``observation_mode="dict"`` (the default) gives the Dict observations above.
``observation_mode="flat"`` gives each agent a flat ``Box`` instead, for multi-agent trainers and
wrappers that take only Box observations (SuperSuit, skrl, tianshou): Gymnasium's
``spaces.flatten`` of the Dict observation, so the options see the env observation followed by the
one-hot subtask (exactly what ``gymnasium.wrappers.FlattenObservation`` gives on the single-agent
env, so one policy serves both), and the adversary sees its mask, its flattened candidate
observations and the one-hot completed subtask (the Dict's keys in sorted order). In flat mode
the adversary's legal moves are also in ``infos["adversary"]["action_mask"]`` (PettingZoo's
convention for non-Dict observations; all zero outside its turn). ``observation_mode="classic"``
is the form of PettingZoo's classic games for the adversary, read by clients that look for
``observation["observation"]`` and ``observation["action_mask"]`` (PettingZoo's own tutorials,
``action_space(agent).sample(mask=...)``, RLlib's action-masking models):
``Dict(observation=Box, action_mask=Box(0, 1, (K,), int8))``, the ``Box`` being the flat mode's
view without the mask (candidates, then the one-hot completed subtask); the options see the flat
mode's ``Box``. It needs ``adversary_action="index"``.

Adversary actions: ``adversary_action="index"`` (the default) is the ``Discrete(K)`` move above; a
move out of range or masked raises ``ValueError``. ``adversary_action="scores"`` makes it a
``Box(-1, 1, (K,))`` of scores, and the move the allowed subtask with the highest score (the
lowest index among ties), and the legal moves are named ``allowed_subtasks`` instead of
``action_mask`` (in the Dict observation and in flat mode's ``infos``: PettingZoo's
``action_mask`` marks a ``Discrete`` action to be sampled with it). Every action is legal, so
trainers that need one kind of action space for both agents (SuperSuit's ``pad_action_space_v0``
and vector envs, tianshou's ``PettingZooEnv``, parameter sharing) can play the game where the
options act in a ``Box`` (Rooms, F1/10th), and trainers that never read the mask cannot make a
masked move.

State: ``state()`` is the global view, in both modes: the flattened observations of both agents,
options first, in the ``Box`` ``state_space`` (the centralised critic's input of MAPPO-style
trainers).

Conversions: :func:`parallel_env` applies PettingZoo's ``turn_based_aec_to_parallel`` (each
parallel step steps the agent whose turn it is; the other agent's action is ignored and the active
agent is named in ``infos[agent]["active_agent"]``, also after ``reset``). A parallel ``step``
whose actions lack the active agent raises ``ValueError``. ``aec_to_parallel`` does not apply: the
turns are not a cycle, so ``metadata["is_parallelizable"]`` is False.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import turn_based_aec_to_parallel_wrapper

from robust_options.envs.core import (
    Adversary,
    AdversaryContext,
    ExternalAdversary,
    MultiTaskEnv,
    RandomAdversary,
    get_multitask_env,
)

__all__ = [
    "ADVERSARY",
    "ADVERSARY_ACTIONS",
    "OBSERVATION_MODES",
    "OPTIONS",
    "OptionsView",
    "StagewiseGame",
    "TurnBasedParallelEnv",
    "env",
    "parallel_env",
    "raw_env",
]

OPTIONS = "options"
ADVERSARY = "adversary"
OBSERVATION_MODES = ("dict", "flat", "classic")
ADVERSARY_ACTIONS = ("index", "scores")

# reset() options that mean the same in the game as in the wrapped env.
_FORWARDED_RESET_OPTIONS = ("initial_state", "initial_subtask", "max_subtasks")


def candidate_observation_space(space: spaces.Space, num_subtasks: int) -> spaces.Space:
    """The space of ``(K, *space.shape)`` stacks of observations from ``space`` (one per subtask)."""
    k = int(num_subtasks)
    if isinstance(space, spaces.Box):
        shape = (k, *space.shape)
        return spaces.Box(np.broadcast_to(space.low, shape), np.broadcast_to(space.high, shape), dtype=space.dtype)
    if isinstance(space, spaces.Discrete):
        return spaces.MultiDiscrete(np.full(k, space.n), dtype=space.dtype, start=np.full(k, space.start))
    if isinstance(space, spaces.MultiDiscrete):
        shape = (k, *space.shape)
        return spaces.MultiDiscrete(
            np.broadcast_to(space.nvec, shape), dtype=space.dtype, start=np.broadcast_to(space.start, shape)
        )
    if isinstance(space, spaces.MultiBinary):
        return spaces.MultiBinary((k, *space.shape))
    raise TypeError(
        "the env's inner observation space must be a Box, Discrete, MultiDiscrete or MultiBinary for the "
        f"adversary's candidate observations, got {type(space).__name__}"
    )


def _blank(space: spaces.Space) -> np.ndarray:
    """The zero point of a candidate space: zero clipped into a Box, ``start`` of a MultiDiscrete."""
    if isinstance(space, spaces.Box):
        return np.clip(np.zeros(space.shape), space.low, space.high).astype(space.dtype)
    if isinstance(space, spaces.MultiDiscrete):
        return np.array(space.start, dtype=space.dtype)
    assert isinstance(space, spaces.MultiBinary)  # candidate_observation_space makes nothing else
    return np.zeros(space.shape, dtype=space.dtype)


def _check_forms(observation_mode: str, adversary_action: str, env_kwargs: dict[str, Any]) -> None:
    """Refuse an unknown or inconsistent observation mode / adversary action, and ``max_cycles``."""
    if observation_mode not in OBSERVATION_MODES:
        raise ValueError(f"observation_mode must be one of {OBSERVATION_MODES}, got {observation_mode!r}")
    if adversary_action not in ADVERSARY_ACTIONS:
        raise ValueError(f"adversary_action must be one of {ADVERSARY_ACTIONS}, got {adversary_action!r}")
    if observation_mode == "classic" and adversary_action != "index":
        raise ValueError(
            "observation_mode='classic' gives the adversary PettingZoo's action_mask, which marks the moves "
            "of a Discrete action: use adversary_action='index' (score actions need no mask: use 'flat')"
        )
    if "max_cycles" in env_kwargs:
        raise TypeError(
            "max_cycles: the game's turns are not cycles (the adversary moves only when a subtask "
            "completes), so PettingZoo's max_cycles, and its max_cycles_test, do not apply; cap the "
            "game by the env's steps instead: max_episode_steps=N (the options' steps, then both agents "
            "are truncated)"
        )


def _game_env(env: gym.Env | str, render_mode: str | None, env_kwargs: dict[str, Any]) -> gym.Env:
    """The multi-task env the game is played on: made from an id, or an instance checked against the arguments."""
    if isinstance(env, str):
        return gym.make(env, render_mode=render_mode, **env_kwargs)
    if not isinstance(env, gym.Env):
        raise TypeError(f"env must be a gymnasium.Env or an env id string, got {type(env).__name__}")
    if env_kwargs:
        raise TypeError(f"env_kwargs {sorted(env_kwargs)} are only accepted with an env id, not with an env instance")
    if render_mode is not None and render_mode != env.render_mode:
        raise ValueError(f"render_mode={render_mode!r} differs from the env instance's render_mode {env.render_mode!r}")
    return env


class StagewiseGame(AECEnv[str, dict[str, Any], Any]):
    """The stagewise zero-sum game G of a multi-task env; see the module docstring.

    Args:
        env: an env obeying the multi-task contract (possibly under Gymnasium wrappers), or an env
            id for ``gymnasium.make``.
        render_mode: passed to ``gymnasium.make`` with an env id; with an instance it must be
            ``None`` or the instance's own render mode.
        observation_mode: ``"dict"`` (Dict observations), ``"flat"`` (flat ``Box`` observations,
            legal adversary moves also in ``infos``) or ``"classic"`` (PettingZoo classic's
            ``{"observation", "action_mask"}`` for the adversary); see the module docstring.
        adversary_action: ``"index"`` (``Discrete(K)``: the next subtask) or ``"scores"``
            (``Box(-1, 1, (K,))``: a score per subtask; the move is the allowed subtask with the
            highest score, the lowest index among ties), for trainers whose agents must share one
            kind of action space (see the module docstring).
        **env_kwargs: keyword arguments for ``gymnasium.make`` (only with an env id).
    """

    possible_agents = [OPTIONS, ADVERSARY]

    def __init__(
        self,
        env: gym.Env | str,
        *,
        render_mode: str | None = None,
        observation_mode: str = "dict",
        adversary_action: str = "index",
        **env_kwargs: Any,
    ) -> None:
        super().__init__()
        _check_forms(observation_mode, adversary_action, env_kwargs)
        self.adversary_action = adversary_action
        # PettingZoo's "action_mask" means a Discrete action sampled with it; scores take no mask.
        self._mask_key = "action_mask" if adversary_action == "index" else "allowed_subtasks"
        env = _game_env(env, render_mode, env_kwargs)
        multitask = get_multitask_env(env)
        if env.observation_space != multitask.observation_space:
            raise ValueError(
                "env: Gymnasium wrappers that change observations are not supported (the observation after "
                "the adversary's move comes from the unwrapped env)"
            )
        self.env = env
        self._multitask: MultiTaskEnv = multitask
        multitask.set_adversary(ExternalAdversary())
        self.render_mode = env.render_mode
        self.metadata = {
            "name": "robust_stagewise_game_v0",
            "render_modes": list(env.metadata.get("render_modes", [])),
            "render_fps": env.metadata.get("render_fps"),
            "is_parallelizable": False,
        }
        self.possible_agents = list(StagewiseGame.possible_agents)
        self.observation_mode = observation_mode
        self._build_spaces()

        # Episode state; reset() fills it in.
        self.agents: list[str] = []
        self.rewards: dict[str, float] = {}
        self._cumulative_rewards: dict[str, float] = {}
        self.terminations: dict[str, bool] = {}
        self.truncations: dict[str, bool] = {}
        self.infos: dict[str, dict[str, Any]] = {}
        self.agent_selection = OPTIONS
        self._has_reset = False
        self._options_observation: dict[str, Any] | None = None
        # (completed subtask, int8 mask, candidate observations) while the adversary is to move.
        self._adversary_turn: tuple[int, np.ndarray, np.ndarray] | None = None

    def _build_spaces(self) -> None:
        """Both agents' observation and action spaces, and the state space, in the game's observation mode."""
        multitask = self._multitask
        k = multitask.num_subtasks
        # The multi-task contract: a Dict observation space.
        options_space = multitask.observation_space
        assert isinstance(options_space, spaces.Dict)
        candidates = candidate_observation_space(cast(spaces.Dict, options_space)["observation"], k)
        # The Dict spaces of both agents; flat mode flattens them with Gymnasium's spaces.flatten.
        self._dict_spaces: dict[str, spaces.Dict] = {
            OPTIONS: options_space,
            ADVERSARY: spaces.Dict(
                {
                    "completed_subtask": spaces.Discrete(k),
                    "candidate_observations": candidates,
                    self._mask_key: spaces.Box(0, 1, shape=(k,), dtype=np.int8),
                }
            ),
        }
        if self.observation_mode == "flat":
            self.observation_spaces = {a: spaces.flatten_space(s) for a, s in self._dict_spaces.items()}
        elif self.observation_mode == "classic":
            # PettingZoo's classic games' form for the adversary: its view flattened, and its legal moves.
            self._adversary_view = spaces.Dict(
                {key: space for key, space in self._dict_spaces[ADVERSARY].items() if key != self._mask_key}
            )
            self.observation_spaces = {
                OPTIONS: spaces.flatten_space(options_space),
                ADVERSARY: spaces.Dict(
                    {
                        "observation": spaces.flatten_space(self._adversary_view),
                        "action_mask": self._dict_spaces[ADVERSARY][self._mask_key],
                    }
                ),
            }
        else:
            self.observation_spaces = dict(self._dict_spaces)
        self._state_parts = spaces.Tuple((self._dict_spaces[OPTIONS], self._dict_spaces[ADVERSARY]))
        state_space = spaces.flatten_space(self._state_parts)
        assert isinstance(state_space, spaces.Box)  # the parts are Box, Discrete and MultiDiscrete spaces
        self.state_space: spaces.Box = state_space
        adversary_space: spaces.Space = (
            spaces.Discrete(k) if self.adversary_action == "index" else spaces.Box(-1.0, 1.0, (k,), np.float32)
        )
        self.action_spaces = {OPTIONS: self.env.action_space, ADVERSARY: adversary_space}

    # ---------------------------------------------------------------- structure
    @property
    def multitask_env(self) -> MultiTaskEnv:
        """The unwrapped multi-task env the game is played on."""
        return self._multitask

    @property
    def subtasks(self) -> tuple[str, ...]:
        """The subtask names, in index order (the adversary's actions)."""
        return self._multitask.subtasks

    @property
    def gamma(self) -> float:
        """The discount of an options' step (the adversary's move is not discounted)."""
        return self._multitask.gamma

    def observation_space(self, agent: str) -> spaces.Space:
        """The observation space of ``agent`` (the same object on every call)."""
        return self.observation_spaces[self._check_agent(agent)]

    def action_space(self, agent: str) -> spaces.Space:
        """The action space of ``agent`` (the same object on every call)."""
        return self.action_spaces[self._check_agent(agent)]

    def _check_agent(self, agent: Any) -> str:
        if agent not in self.possible_agents:
            raise ValueError(f"agent must be one of {self.possible_agents}, got {agent!r}")
        return agent

    # ---------------------------------------------------------------- PettingZoo API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> None:
        """Start a game: reset the wrapped env (seeded by ``seed``); the options move first.

        ``options`` may hold ``initial_state``, ``initial_subtask`` and ``max_subtasks`` (forwarded
        to the env); ``task`` raises ``ValueError``; other keys are ignored with a warning.
        """
        forwarded = self._forwarded_options(options)
        if not isinstance(self._multitask.adversary, ExternalAdversary):
            self._multitask.set_adversary(ExternalAdversary())  # someone replaced it since
        observation, info = self.env.reset(seed=seed, options=forwarded)
        self._options_observation = observation
        self._adversary_turn = None
        self.agents = list(self.possible_agents)
        self.rewards = dict.fromkeys(self.agents, 0.0)
        self._cumulative_rewards = dict.fromkeys(self.agents, 0.0)
        self.terminations = dict.fromkeys(self.agents, False)
        self.truncations = dict.fromkeys(self.agents, False)
        self._set_infos(info, 1.0)
        self.agent_selection = OPTIONS
        self._skip_agent_selection = None
        self._has_reset = True

    def _forwarded_options(self, options: dict[str, Any] | None) -> dict[str, Any]:
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
        if options.get("task") is not None:
            raise ValueError(
                "options: 'task' is not accepted by the stagewise game, where the adversary agent picks every "
                "next subtask; to follow a fixed task, play the adversary agent by it (with initial_subtask set "
                "to its first subtask and max_subtasks to its length), or use the single-agent env"
            )
        ignored = sorted(set(options) - {"task", *_FORWARDED_RESET_OPTIONS})
        if ignored:
            warnings.warn(
                f"StagewiseGame.reset: options {ignored} are ignored; the game forwards only "
                f"{list(_FORWARDED_RESET_OPTIONS)} to the env",
                UserWarning,
                stacklevel=3,
            )
        return {key: options[key] for key in _FORWARDED_RESET_OPTIONS if options.get(key) is not None}

    def observe(self, agent: str) -> Any:
        """The current observation of ``agent`` (see the module docstring for both agents and modes)."""
        agent = self._check_agent(agent)
        if not self._has_reset:
            raise RuntimeError("call reset() before observe()")
        observation = self._dict_observe(agent)
        if self.observation_mode == "flat" or (self.observation_mode == "classic" and agent == OPTIONS):
            return spaces.flatten(self._dict_spaces[agent], observation)
        if self.observation_mode == "classic":
            mask = observation.pop(self._mask_key)
            return {"observation": spaces.flatten(self._adversary_view, observation), "action_mask": mask}
        return observation

    def state(self) -> np.ndarray:
        """The global view: both agents' flattened observations, options first (in ``state_space``)."""
        if not self._has_reset:
            raise RuntimeError("call reset() before state()")
        return np.asarray(
            spaces.flatten(self._state_parts, (self._dict_observe(OPTIONS), self._dict_observe(ADVERSARY)))
        )

    def _set_infos(self, options_info: dict[str, Any], discount: float) -> None:
        self.infos = {OPTIONS: {**options_info, "discount": discount}, ADVERSARY: {"discount": discount}}
        if self.observation_mode == "flat":
            mask = self._adversary_turn[1] if self._adversary_turn is not None else None
            k = self._multitask.num_subtasks
            self.infos[ADVERSARY][self._mask_key] = np.zeros(k, dtype=np.int8) if mask is None else mask.copy()

    def _dict_observe(self, agent: str) -> dict[str, Any]:
        if agent == OPTIONS:
            assert self._options_observation is not None  # observed only after reset()
            return dict(self._options_observation)
        space = self._dict_spaces[ADVERSARY]
        if self._adversary_turn is None:
            k = self._multitask.num_subtasks
            return {
                "completed_subtask": np.int64(0),
                "candidate_observations": _blank(space["candidate_observations"]),
                self._mask_key: np.zeros(k, dtype=np.int8),
            }
        completed, mask, candidates = self._adversary_turn
        return {
            "completed_subtask": np.int64(completed),
            "candidate_observations": candidates.copy(),
            self._mask_key: mask.copy(),
        }

    def step(self, action: Any) -> None:
        """Play ``action`` for ``agent_selection``: an env step (options) or the next subtask (adversary).

        A terminated or truncated agent must pass ``None`` (its final step).
        """
        if not self._has_reset:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            raise RuntimeError("the game is over (every agent took its final step): call reset() first")
        agent = self.agent_selection
        if self.terminations[agent] or self.truncations[agent]:
            self._was_dead_step(action)
            return
        if action is None:
            raise ValueError(
                f"action for {agent!r} is None, which PettingZoo allows only for a terminated or truncated agent"
            )
        if agent == OPTIONS:
            self._options_step(action)
        else:
            self._adversary_step(action)
        self._accumulate_rewards()

    def _options_step(self, action: Any) -> None:
        # The env validates the action before changing anything, so a bad one leaves the game intact.
        observation, reward, terminated, truncated, info = self.env.step(action)
        self._cumulative_rewards[OPTIONS] = 0.0
        reward = cast(float, reward)  # a multi-task env's reward is a float (the env contract)
        self.rewards = {OPTIONS: reward, ADVERSARY: -reward}
        self._options_observation = observation
        if terminated or truncated:
            self.terminations = dict.fromkeys(self.agents, bool(terminated))
            self.truncations = dict.fromkeys(self.agents, bool(truncated))
            self._adversary_turn = None
            self.agent_selection = OPTIONS  # dead steps: options first, then adversary
        elif self._multitask.awaiting_adversary:
            space = self._dict_spaces[ADVERSARY]["candidate_observations"]
            self._adversary_turn = (
                int(info["completed_subtask"]),
                np.asarray(info["allowed_next_subtasks"], dtype=np.int8),
                np.asarray(info["candidate_observations"], dtype=space.dtype),
            )
            self.agent_selection = ADVERSARY
        self._set_infos(info, self.gamma)

    def _adversary_step(self, action: Any) -> None:
        subtask = self._check_adversary_action(action)
        observation, info = self._multitask.choose_next_subtask(subtask)
        self._cumulative_rewards[ADVERSARY] = 0.0
        self.rewards = dict.fromkeys(self.agents, 0.0)
        self._options_observation = observation
        self._adversary_turn = None
        self._set_infos(info, 1.0)
        self.agent_selection = OPTIONS

    def adversary_move(self, subtask: int) -> Any:
        """The adversary's action that picks ``subtask``: the index, or scores with its entry highest."""
        if self.adversary_action == "index":
            return subtask
        scores = np.full(self._multitask.num_subtasks, -1.0, dtype=np.float32)
        scores[subtask] = 1.0
        return scores

    def _check_adversary_action(self, action: Any) -> int:
        assert self._adversary_turn is not None  # the adversary acts only on its turn
        completed, mask, _ = self._adversary_turn
        allowed = np.flatnonzero(mask).tolist()
        array = np.asarray(action)
        k = self._multitask.num_subtasks
        if self.adversary_action == "scores":
            if array.shape != (k,) or not np.issubdtype(array.dtype, np.number) or not np.isfinite(array).all():
                raise ValueError(f"adversary action must be {k} finite scores, one per subtask, got {action!r}")
            # the highest-scoring allowed subtask; argmax keeps the lowest index among ties
            return int(np.asarray(allowed)[np.argmax(array[allowed])])
        if array.size != 1 or not np.issubdtype(array.dtype, np.integer):
            raise TypeError(f"adversary action must be an integer subtask index, got {action!r}")
        subtask = int(array.reshape(()))
        if not 0 <= subtask < k:
            raise ValueError(f"adversary action {subtask} is out of range [0, {k}); allowed next subtasks: {allowed}")
        if not mask[subtask]:
            names = self.subtasks
            raise ValueError(
                f"adversary action {subtask} ({names[subtask]!r}) is masked: it may not follow "
                f"{names[completed]!r}; allowed next subtasks (action_mask): {allowed}"
            )
        return subtask

    def render(self) -> np.ndarray | None:
        """Render the wrapped env in its ``render_mode`` (during the adversary's turn: the final state)."""
        # The multi-task envs render "rgb_array" frames, else None ("human" or no render_mode).
        return cast("np.ndarray | None", self.env.render())

    def close(self) -> None:
        """Close the wrapped env (and its window, if any)."""
        self.env.close()


class OptionsView(gym.Env):
    """The options agent's view of a :class:`StagewiseGame`, as a Gymnasium env.

    It plays the ``"options"`` agent and answers every turn of the ``"adversary"`` agent with an
    :class:`~robust_options.envs.core.Adversary` (uniform random until :meth:`set_adversary`), so
    single-agent learners such as ROSAC train on a game object directly. Steps, observations and
    ``info`` follow the multi-task contract exactly as the wrapped env does under the same
    adversary: ``info["next_subtask"]`` is the adversary agent's move, and the adversary draws its
    randomness from the wrapped env's generator, so the same seed gives the same run on the game
    as on the env.

    Args:
        game: a :class:`StagewiseGame` (possibly under PettingZoo wrappers).
        adversary: answers the adversary agent's turns (default uniform random).
    """

    def __init__(self, game: AECEnv, adversary: Adversary | None = None) -> None:
        unwrapped = getattr(game, "unwrapped", game)
        if not isinstance(unwrapped, StagewiseGame):
            raise TypeError(f"game must be a StagewiseGame, got {type(unwrapped).__name__}")
        if unwrapped.observation_mode != "dict":
            raise ValueError(
                "game: OptionsView follows the multi-task contract's Dict observations; build the game with "
                f"observation_mode='dict', not {unwrapped.observation_mode!r}"
            )
        self.game = game
        self._game = unwrapped
        self.observation_space = unwrapped.observation_space(OPTIONS)
        self.action_space = unwrapped.action_space(OPTIONS)
        self.metadata = unwrapped.metadata
        self.render_mode = unwrapped.render_mode
        self.spec = unwrapped.env.spec  # the env the game is played on (algorithms read its id)
        self._adversary: Adversary = RandomAdversary() if adversary is None else adversary

    # The multi-task structure, read by algorithms through get_attr.
    @property
    def multitask_env(self) -> MultiTaskEnv:
        """The multi-task env under the game."""
        return self._game.multitask_env

    @property
    def subtasks(self) -> tuple[str, ...]:
        """The subtask names."""
        return self._game.subtasks

    @property
    def successors(self) -> np.ndarray:
        """Which subtasks may follow which."""
        return self.multitask_env.successors

    @property
    def subtask_functions(self):
        """The env's batched per-subtask functions (for relabelling), or ``None``."""
        return self.multitask_env.subtask_functions

    @property
    def adversary(self) -> Adversary:
        """Who answers the adversary agent's turns."""
        return self._adversary

    def set_adversary(self, adversary: Adversary | None) -> None:
        """Install the adversary that answers the adversary agent's turns (``None``: uniform random)."""
        self._adversary = RandomAdversary() if adversary is None else adversary

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the game (``options`` as :meth:`StagewiseGame.reset`); return the options' observation and info."""
        self.game.reset(seed=seed, options=options)
        return self.game.observe(OPTIONS), self._options_info()

    def step(self, action: Any):
        """One options' step; a completion is answered by the adversary before returning."""
        game = self._game
        self.game.step(action)
        reward = float(game.rewards[OPTIONS])
        terminated, truncated = bool(game.terminations[OPTIONS]), bool(game.truncations[OPTIONS])
        info = self._options_info()
        if info.get("awaiting_adversary"):
            choice = self._choose(info)
            del info["awaiting_adversary"]
            info["next_subtask"] = choice
            if game.agent_selection == ADVERSARY:
                self.game.step(game.adversary_move(choice))
            else:
                # The completion coincided with the end of the game: make the jump the env would make.
                self.multitask_env.choose_next_subtask(choice)
                return self.multitask_env.current_observation(), reward, terminated, truncated, info
        return self.game.observe(OPTIONS), reward, terminated, truncated, info

    def _choose(self, info: dict[str, Any]) -> int:
        env = self.multitask_env
        context = AdversaryContext(
            completed_subtask=int(info["completed_subtask"]),
            allowed=np.asarray(info["allowed_next_subtasks"], dtype=bool),
            candidate_observations=info["candidate_observations"],
            history=tuple(env.history),
            np_random=env.np_random,
        )
        return int(self._adversary.choose(context))

    def _options_info(self) -> dict[str, Any]:
        info = dict(self._game.infos[OPTIONS])
        info.pop("discount", None)
        return info

    def render(self):
        """Render the game (the wrapped env)."""
        return self.game.render()

    def close(self) -> None:
        """Close the game."""
        self.game.close()


def raw_env(env_id: gym.Env | str, **kwargs: Any) -> StagewiseGame:
    """The stagewise game of ``env_id`` (an env id or instance), without PettingZoo wrappers."""
    return StagewiseGame(env_id, **kwargs)


def env(env_id: gym.Env | str, **kwargs: Any) -> AECEnv:
    """The stagewise game of ``env_id`` under PettingZoo's ``OrderEnforcingWrapper``.

    PettingZoo's other default wrappers do not fit: ``AssertOutOfBounds`` and ``ClipOutOfBounds``
    need every agent to have a Discrete (resp. Box) action space, and ``TerminateIllegal`` would turn
    a masked adversary move into a loss, where the game raises ``ValueError`` instead.
    """
    return wrappers.OrderEnforcingWrapper(raw_env(env_id, **kwargs))


class TurnBasedParallelEnv(turn_based_aec_to_parallel_wrapper):
    """PettingZoo's turn-based parallel conversion of the game, with clear errors and the active agent at reset.

    Each parallel step applies the action of the agent whose turn it is (named in
    ``infos[agent]["active_agent"]``, after ``reset`` too); the other agent's action is ignored.
    """

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the game; ``infos[agent]["active_agent"]`` names who moves first."""
        observations, infos = super().reset(seed=seed, options=options)
        for agent in self.aec_env.agents:
            infos[agent]["active_agent"] = self.aec_env.agent_selection
        return observations, infos

    def step(self, actions: Mapping[str, Any]):
        """Play the active agent's entry of ``actions`` (a dict agent -> action)."""
        if not hasattr(self, "agents"):
            raise RuntimeError("call reset() before step()")
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict mapping agents to actions, got {type(actions).__name__}")
        unknown = sorted(str(agent) for agent in actions if agent not in self.possible_agents)
        if unknown:
            raise ValueError(f"actions: {unknown} are not agents of this game ({list(self.possible_agents)})")
        if self.agents:
            active = self.aec_env.agent_selection
            if active not in actions:
                raise ValueError(
                    f"actions must hold an action for {active!r}, the agent whose turn it is "
                    f"(infos[agent]['active_agent']); got actions for {sorted(map(str, actions))}"
                )
        return super().step(actions)


def parallel_env(env_id: gym.Env | str, **kwargs: Any) -> ParallelEnv:
    """The game as a PettingZoo ``ParallelEnv`` (:class:`TurnBasedParallelEnv`), ``kwargs`` as :func:`env`.

    Each parallel step applies the action of the agent whose turn it is (named in
    ``infos[agent]["active_agent"]``); the other agent's action is ignored.
    """
    return TurnBasedParallelEnv(env(env_id, **kwargs))
