"""MADDPG (Lowe et al., 2017, "Multi-Agent Actor-Critic for Mixed Cooperative-Competitive Environments").

A general MADDPG over PettingZoo **parallel** envs: every agent has a decentralised actor on its own
observation and a centralised critic ``Q_i(o_1..o_N, a_1..a_N)``; both have target copies, updated
by Polyak averaging. One update (every ``train_freq`` env steps once ``learning_starts`` samples are
stored), for each agent ``i`` on its own minibatch of the shared replay buffer:

1. critic: ``y = r_i + gamma (1 - terminated_i) Q'_i(o', a'_1..a'_N)`` with ``a'_j`` sampled from the
   target actors; loss ``mean (Q_i - y)^2 + q_regularization * mean Q_i^2``;
2. actor: ``-mean Q_i(o, a_1..pi_i(o_i)..a_N) + policy_regularization * mean(pi_i's outputs^2)``,
   the other agents' actions taken from the batch;
3. each step's gradient norm is clipped to ``max_grad_norm``; after all agents, every target moves
   ``tau`` of the way to its network.

Action spaces:

* ``Box``: a Gaussian with state-dependent log-std (clamped to [-20, 2]), reparametrised, squashed by
  tanh into the box. The deterministic action is the squashed mean.
* ``Discrete``: ``discrete_policy="gumbel"`` (the original MADDPG): logits, env actions sampled from
  the categorical, the actor trained through a Gumbel-softmax relaxation (temperature 1);
  ``"softmax"`` (the authors of the robust-options paper, for their adversary): the actor is trained
  on the exact expectation ``sum_k p_k Q(.., e_k, ..)``. Either way a PettingZoo ``action_mask`` in
  the agent's ``info`` (or in a Dict observation) masks the softmax, and the critic sees one-hots.

On the robust-options problem (:class:`RobustOptionsParallelEnv`) the game is played as the paper's
authors did (keyshor/rosac, ``hybrid_gym/rl/maddpg/train.py`` and ``hybrid_gym/util/wrappers.py``,
``AdvEnv``): two players, the options agent (env observation + one-hot subtask, Gaussian action) and
the adversary (same observation, a softmax over subtasks), acting **concurrently on every step**;
the adversary's action takes effect only on a step that completes the subtask, where it is the
next subtask. Zero-sum: the adversary's reward is minus the options'. See ``docs/baselines.md``.
"""

from __future__ import annotations

import copy
import io
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from torch import nn

from robust_options._validation import layer_sizes, non_negative, positive, positive_int, probability
from robust_options.algos.baselines.base import GameAlgorithm
from robust_options.envs.core import Adversary, AdversaryContext, MultiTaskEnv, get_multitask_env

__all__ = [
    "ADVERSARY",
    "MADDPG",
    "MADDPG_HYPERPARAMETERS",
    "MPE_HYPERPARAMETERS",
    "OPTIONS",
    "RobustOptionsParallelEnv",
]

OPTIONS, ADVERSARY = "options", "adversary"
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
DISCRETE_POLICIES = ("gumbel", "softmax")

# The original MADDPG's settings on MPE (openai/maddpg, experiments/train.py): also the default on
# any env not in the table below.
MPE_HYPERPARAMETERS: dict[str, Any] = dict(
    learning_rate=1e-2,
    batch_size=1024,
    gamma=0.95,
    tau=0.01,
    net_arch=[64, 64],
    policy_regularization=1e-3,
    q_regularization=0.0,
    learning_starts=1024 * 25,
    train_freq=100,
    max_grad_norm=0.5,
)
# The paper (Appendix, "Experimental Details") and the authors' code (keyshor/rosac,
# hybrid_gym/rl/maddpg/trainer/maddpg.py, test/rooms/maddpg.py): hidden 2 x 128, lr 3e-4, batch 256,
# gamma 0.95, polyak 0.01, clip 0.5, 1e-2 on the policy outputs, 3e-3 on Q^2, one update every 100
# steps once 10 batches are stored; no per-subtask time limit, only the episode cap.
_PAPER = dict(
    learning_rate=3e-4,
    batch_size=256,
    gamma=0.95,
    tau=0.01,
    net_arch=[128, 128],
    policy_regularization=1e-2,
    q_regularization=3e-3,
    learning_starts=2560,
    train_freq=100,
    max_grad_norm=0.5,
    subtask_time_limit=None,
)
MADDPG_HYPERPARAMETERS: dict[str, dict[str, Any]] = {
    "RobustRooms-v0": dict(_PAPER),
    "RobustF110-v0": dict(_PAPER),
    "*": dict(MPE_HYPERPARAMETERS),
}


# --------------------------------------------------------------------------------------------
# The robust-options game as a concurrent parallel env.
# --------------------------------------------------------------------------------------------


class _ChoiceAdversary(Adversary):
    """Answers the env's completion with the adversary agent's action of the current step."""

    def __init__(self) -> None:
        self.choice: int | None = None

    def choose(self, context: AdversaryContext) -> int:
        """The adversary agent's action of this step (validated by the env against ``context.allowed``)."""
        if self.choice is None:
            raise RuntimeError("the adversary agent has not acted on this step")
        return self.choice


class RobustOptionsParallelEnv(ParallelEnv):
    """The stagewise game of a multi-task env, played concurrently (PettingZoo ``ParallelEnv``).

    Agents ``"options"`` and ``"adversary"`` both observe ``concat(flattened observation,
    one_hot(subtask))`` and act on every step: the options' action steps the env; the adversary's
    action (a subtask index) is the next subtask if this step completes the current one, and is
    ignored otherwise. ``infos["adversary"]["action_mask"]`` marks the subtasks allowed to follow the
    current one. Rewards: the env's for the options, its negative for the adversary. Crashes and a
    completed task terminate both; the env's time limits truncate both. This is the game of the
    authors' MADDPG (keyshor/rosac, ``hybrid_gym/util/wrappers.py``, ``AdvEnv``).

    Args:
        env: a multi-task env (instance or registered id). An instance is used as it is (its
            adversary is replaced by this game's).
        subtask_time_limit: ``"env"`` keeps the env's per-subtask limit; an int or ``None`` (no
            limit, as the authors' game) replaces it on the env.
    """

    metadata = {"name": "robust_options_parallel_game", "render_modes": []}

    def __init__(self, env: gym.Env | str, subtask_time_limit: int | str | None = "env") -> None:
        if isinstance(env, str):
            import robust_options  # noqa: F401  (registers the envs)

            env = gym.make(env)
        self.env = env
        self.multitask: MultiTaskEnv = get_multitask_env(env)
        if subtask_time_limit != "env":
            self.multitask.subtask_time_limit = positive_int(subtask_time_limit, "subtask_time_limit", allow_none=True)
        self._choice = _ChoiceAdversary()
        self.multitask.set_adversary(self._choice)
        inner: Any = self.multitask.observation_space["observation"]  # type: ignore[index]
        if not isinstance(inner, (spaces.Box, spaces.Discrete)):
            raise TypeError(f"env: the inner observation space must be a Box or Discrete, got {inner}")
        self.inner_space = inner
        self.num_subtasks = self.multitask.num_subtasks
        size = flat_size(inner) + self.num_subtasks
        observation_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)
        self.possible_agents = [OPTIONS, ADVERSARY]
        self.agents: list[str] = []
        self.observation_spaces = {OPTIONS: observation_space, ADVERSARY: observation_space}
        self.action_spaces = {OPTIONS: self.multitask.action_space, ADVERSARY: spaces.Discrete(self.num_subtasks)}
        self.spec = getattr(env, "spec", None)

    def observation_space(self, agent: str) -> spaces.Space:
        """The (shared) observation space."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        """The env's action space (options) or ``Discrete(K)`` (adversary)."""
        return self.action_spaces[agent]

    def game_observation(self, observation: Mapping[str, Any]) -> np.ndarray:
        """``concat(flattened observation, one_hot(subtask))`` of a Dict observation (batched or not)."""
        return game_observations(observation, self.inner_space, self.num_subtasks)

    def _outputs(self, observation: Mapping[str, Any], info: dict[str, Any]):
        game = self.game_observation(observation)
        mask = self.multitask.successors[int(observation["subtask"])].astype(np.int8)
        observations = {OPTIONS: game, ADVERSARY: game.copy()}
        infos = {OPTIONS: dict(info), ADVERSARY: {"action_mask": mask}}
        return observations, infos

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the env (``options`` forwarded); both agents get the same observation."""
        if self.multitask.adversary is not self._choice:
            self.multitask.set_adversary(self._choice)
        observation, info = self.env.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return self._outputs(observation, info)

    def step(self, actions: Mapping[str, Any]):
        """Step the env with the options' action; the adversary's action answers a completion."""
        if not self.agents:
            raise RuntimeError("the game is over: call reset() first")
        missing = set(self.possible_agents) - set(actions)
        if missing:
            raise ValueError(f"actions: every agent acts on every step; missing {sorted(missing)}")
        choice = np.asarray(actions[ADVERSARY])
        if choice.size != 1 or not np.issubdtype(choice.dtype, np.integer):
            raise TypeError(f"actions['adversary'] must be an integer subtask index, got {actions[ADVERSARY]!r}")
        self._choice.choice = int(choice.reshape(()))
        try:
            observation, reward, terminated, truncated, info = self.env.step(actions[OPTIONS])
        finally:
            self._choice.choice = None
        observations, infos = self._outputs(observation, info)
        rewards = {OPTIONS: float(reward), ADVERSARY: -float(reward)}
        terminations = dict.fromkeys(self.possible_agents, bool(terminated))
        truncations = dict.fromkeys(self.possible_agents, bool(truncated))
        if terminated or truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def close(self) -> None:
        """Close the env."""
        self.env.close()


def flat_size(space: spaces.Space) -> int:
    """Length of a Box's flattened sample or a Discrete's one-hot."""
    return int(space.n) if isinstance(space, spaces.Discrete) else int(np.prod(space.shape or ()))


def game_observations(observation: Mapping[str, Any], inner: spaces.Space, num_subtasks: int) -> np.ndarray:
    """Rows ``concat(flattened observation, one_hot(subtask))`` for Dict observations (batch axis optional)."""
    subtask = np.asarray(observation["subtask"], dtype=np.int64)
    raw = np.asarray(observation["observation"])
    if subtask.ndim == 0 and isinstance(inner, spaces.Box):
        # One observation (every env step): the same row, built without the batch machinery.
        index = int(subtask)
        if not 0 <= index < num_subtasks:
            raise ValueError(f"observation['subtask'] must lie in [0, {num_subtasks}), got {index}")
        row = np.zeros(raw.size + num_subtasks, dtype=np.float32)
        row[: raw.size] = raw.reshape(-1)
        row[raw.size + index] = 1.0
        return row
    if isinstance(inner, spaces.Discrete):
        flat = np.eye(inner.n, dtype=np.float32)[raw.astype(np.int64) - inner.start]
    else:
        flat = raw.reshape(*subtask.shape, -1).astype(np.float32)
    if subtask.size and (subtask.min() < 0 or subtask.max() >= num_subtasks):
        raise ValueError(f"observation['subtask'] must lie in [0, {num_subtasks}), got {subtask.tolist()}")
    return np.concatenate([flat, np.eye(num_subtasks, dtype=np.float32)[subtask]], axis=-1)


# --------------------------------------------------------------------------------------------
# Networks.
# --------------------------------------------------------------------------------------------


def mlp(in_features: int, hidden: Sequence[int], out_features: int) -> nn.Sequential:
    """Linear layers with ReLU between them (``hidden`` may be empty: one linear map)."""
    layers: list[nn.Module] = []
    width = in_features
    for size in hidden:
        layers += [nn.Linear(width, size), nn.ReLU()]
        width = size
    layers.append(nn.Linear(width, out_features))
    return nn.Sequential(*layers)


def run_mlp(network: nn.Module, x: th.Tensor) -> th.Tensor:
    """``network(x)`` for an :func:`mlp`, calling the layers' functions directly.

    The same operations as the modules' (so the same numbers), without the per-module call overhead,
    which on one observation per env step costs more than the arithmetic.
    """
    if not isinstance(network, nn.Sequential):
        return network(x)
    for layer in network:
        if type(layer) is nn.Linear:
            x = nn.functional.linear(x, layer.weight, layer.bias)
        elif type(layer) is nn.ReLU:
            x = th.relu(x)
        else:
            x = layer(x)
    return x


class AgentSpec:
    """One agent's spaces and policy kind, and the maps between env actions and critic inputs."""

    def __init__(
        self, name: str, observation_space: spaces.Space, action_space: spaces.Space, discrete_policy: str
    ) -> None:
        if not isinstance(observation_space, spaces.Box):
            raise TypeError(
                f"env: agent {name!r} has observation space {observation_space}; MADDPG needs a Box "
                "(a Dict with 'observation' and 'action_mask' is read too)"
            )
        if isinstance(action_space, spaces.Box):
            self.kind = "box"
            self.action_dim = int(np.prod(action_space.shape))
            self.output_dim = 2 * self.action_dim
            low, high = action_space.low.reshape(-1), action_space.high.reshape(-1)
            if not (np.isfinite(low).all() and np.isfinite(high).all()):
                raise ValueError(f"env: agent {name!r} has an unbounded Box action space; MADDPG squashes into bounds")
            self.low = th.as_tensor(low, dtype=th.float32)
            self.half_range = th.as_tensor((high - low) / 2.0, dtype=th.float32)
        elif isinstance(action_space, spaces.Discrete):
            if discrete_policy not in DISCRETE_POLICIES:
                raise ValueError(f"discrete_policy must be one of {DISCRETE_POLICIES}, got {discrete_policy!r}")
            self.kind = discrete_policy
            self.action_dim = self.output_dim = int(action_space.n)
            self.start = int(action_space.start)
        else:
            raise TypeError(f"env: agent {name!r} has action space {action_space}; MADDPG takes Box or Discrete")
        self.name = name
        self.observation_space, self.action_space = observation_space, action_space
        self.observation_dim = int(np.prod(observation_space.shape))

    def squash(self, pre_tanh: th.Tensor) -> th.Tensor:
        """A Box action from a pre-squash Gaussian value."""
        return self.low + self.half_range * (th.tanh(pre_tanh) + 1.0)

    def box_distribution(self, output: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and clamped log-std of the pre-squash Gaussian."""
        mean, log_std = output.split(self.action_dim, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)


def masked_logits(logits: th.Tensor, mask: th.Tensor | None) -> th.Tensor:
    """Logits with disallowed actions (``mask == 0``) pushed to a large negative value (probability 0)."""
    if mask is None:
        return logits
    return logits.masked_fill(mask <= 0, -1e9)


def gumbel(shape: tuple[int, ...], generator: th.Generator) -> th.Tensor:
    """Standard Gumbel noise."""
    uniform = th.rand(shape, generator=generator).clamp(1e-20, 1.0 - 1e-7)
    return -th.log(-th.log(uniform))


# --------------------------------------------------------------------------------------------
# Replay buffer.
# --------------------------------------------------------------------------------------------


class _ReplayBuffer:
    """A ring buffer of joint transitions: per agent observation, critic action, reward, termination, masks.

    With ``shared_observation`` every agent sees the first agent's observation (the robust-options
    game: both players observe the env's observation and subtask), so ``obs`` and ``next_obs`` are
    stored once and every agent's keys read that one copy: half the memory on F1/10th, whose
    1,086-float game observations dominate a row.
    """

    def __init__(self, capacity: int, agents: Sequence[AgentSpec], shared_observation: bool = False) -> None:
        self.capacity, self.size, self.position = capacity, 0, 0
        self.arrays: dict[str, np.ndarray] = {}
        self.aliases: dict[str, str] = {}  # an agent's key -> the stored key it reads
        first = agents[0]
        for agent in agents:
            n = agent.name
            for key in ("obs", "next_obs"):
                if shared_observation and agent is not first:
                    if agent.observation_dim != first.observation_dim:
                        raise ValueError("shared_observation needs every agent to have the same observation size")
                    self.aliases[f"{n}/{key}"] = f"{first.name}/{key}"
                else:
                    self.arrays[f"{n}/{key}"] = np.zeros((capacity, agent.observation_dim), np.float32)
            self.arrays[f"{n}/action"] = np.zeros((capacity, agent.action_dim), np.float32)
            self.arrays[f"{n}/reward"] = np.zeros(capacity, np.float32)
            self.arrays[f"{n}/terminated"] = np.zeros(capacity, np.float32)
            if agent.kind != "box":
                self.arrays[f"{n}/mask"] = np.ones((capacity, agent.action_dim), np.float32)
                self.arrays[f"{n}/next_mask"] = np.ones((capacity, agent.action_dim), np.float32)

    def add(self, row: Mapping[str, Any]) -> None:
        """Store one joint transition (keys as the arrays'; an aliased agent's observations are not read)."""
        for key, array in self.arrays.items():
            array[self.position] = row[key]
        self.position = (self.position + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def __getstate__(self) -> dict[str, Any]:
        # Only the rows written: a fresh 1M-row F1/10th buffer would otherwise pickle gigabytes of zeros.
        state = dict(self.__dict__)
        state["arrays"] = {key: array[: self.size] for key, array in self.arrays.items()}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        arrays = state.pop("arrays")
        self.__dict__.update(state)
        self.arrays = {}
        for key, rows in arrays.items():  # rows past ``size`` are never read (sample draws below it)
            self.arrays[key] = np.zeros((self.capacity, *rows.shape[1:]), np.float32)
            self.arrays[key][: len(rows)] = rows

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, th.Tensor]:
        """A uniform minibatch (with replacement, as the original), as tensors, with every agent's keys."""
        index = rng.integers(0, self.size, size=batch_size)
        batch = {key: th.as_tensor(array[index]) for key, array in self.arrays.items()}
        batch.update({alias: batch[key] for alias, key in self.aliases.items()})
        return batch


# --------------------------------------------------------------------------------------------
# The algorithm.
# --------------------------------------------------------------------------------------------


def _resolve_env(env: Any, subtask_time_limit: Any) -> ParallelEnv:
    if isinstance(env, ParallelEnv):
        if subtask_time_limit != "env":
            raise ValueError("subtask_time_limit applies to a multi-task env only, not to a PettingZoo env")
        return env
    if isinstance(env, str) or isinstance(env, gym.Env):
        return RobustOptionsParallelEnv(env, subtask_time_limit=subtask_time_limit)
    raise TypeError(
        "env must be a PettingZoo ParallelEnv, a robust-options multi-task env or its registered id, "
        f"got {type(env).__name__}"
    )


def _env_id(env: Any) -> str | None:
    if isinstance(env, str):
        return env.split(":")[-1]
    spec = getattr(env, "spec", None)
    return None if spec is None else spec.id


class MADDPG(GameAlgorithm):
    """MADDPG with SB3's outward API; see the module docstring.

    ``learning_rate``, ``batch_size``, ``gamma``, ``tau``, ``net_arch``, ``policy_regularization``,
    ``q_regularization``, ``learning_starts``, ``train_freq`` and ``max_grad_norm``: ``None`` takes
    the paper's value for the env (:data:`MADDPG_HYPERPARAMETERS`), else the original MADDPG's
    (:data:`MPE_HYPERPARAMETERS`).

    Args:
        env: a PettingZoo ``ParallelEnv`` (every agent acts on every step until the episode ends),
            or a robust-options multi-task env / its id, played as :class:`RobustOptionsParallelEnv`.
        gradient_steps: updates (each: every agent once) per ``train_freq`` steps.
        buffer_size: replay capacity (joint transitions).
        discrete_policy: ``"gumbel"`` or ``"softmax"`` for Discrete agents; default: ``"softmax"``
            for the robust-options adversary (the authors' choice), ``"gumbel"`` elsewhere.
        subtask_time_limit: for a multi-task env, see :class:`RobustOptionsParallelEnv`.
        seed: everything is drawn from it (networks, exploration, minibatches, env resets).
    """

    def __init__(
        self,
        env: Any,
        *,
        learning_rate: float | None = None,
        batch_size: int | None = None,
        gamma: float | None = None,
        tau: float | None = None,
        net_arch: Sequence[int] | None = None,
        policy_regularization: float | None = None,
        q_regularization: float | None = None,
        learning_starts: int | None = None,
        train_freq: int | None = None,
        max_grad_norm: float | None = None,
        gradient_steps: int = 1,
        buffer_size: int = 1_000_000,
        discrete_policy: str | None = None,
        subtask_time_limit: int | str | None = "env",
        seed: int | None = None,
        verbose: int = 0,
        device: str | th.device = "cpu",
        _saved: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(seed=seed, verbose=verbose, device=device)
        self.env_id = _env_id(env) if env is not None else None
        defaults = MADDPG_HYPERPARAMETERS.get(self.env_id or "", MADDPG_HYPERPARAMETERS["*"])
        given: dict[str, Any] = dict(
            learning_rate=learning_rate,
            batch_size=batch_size,
            gamma=gamma,
            tau=tau,
            net_arch=net_arch,
            policy_regularization=policy_regularization,
            q_regularization=q_regularization,
            learning_starts=learning_starts,
            train_freq=train_freq,
            max_grad_norm=max_grad_norm,
        )
        settings = {k: (defaults.get(k, MPE_HYPERPARAMETERS[k]) if v is None else v) for k, v in given.items()}
        self.learning_rate = positive(settings["learning_rate"], "learning_rate")
        self.batch_size = positive_int(settings["batch_size"], "batch_size")
        self.gamma = probability(settings["gamma"], "gamma", open_high=True)
        self.tau = probability(settings["tau"], "tau", open_low=True)
        self.net_arch = layer_sizes(settings["net_arch"], "net_arch")
        self.policy_regularization = non_negative(settings["policy_regularization"], "policy_regularization")
        self.q_regularization = non_negative(settings["q_regularization"], "q_regularization")
        self.learning_starts = positive_int(settings["learning_starts"], "learning_starts", minimum=0)
        self.train_freq = positive_int(settings["train_freq"], "train_freq")
        self.max_grad_norm = positive(settings["max_grad_norm"], "max_grad_norm")
        self.gradient_steps = positive_int(gradient_steps, "gradient_steps")
        self.buffer_size = positive_int(buffer_size, "buffer_size")
        if subtask_time_limit == "env" and "subtask_time_limit" in defaults and isinstance(env, (str, gym.Env)):
            subtask_time_limit = defaults["subtask_time_limit"]
        self.subtask_time_limit = subtask_time_limit

        self.env: ParallelEnv | None = None if env is None else _resolve_env(env, subtask_time_limit)
        if self.env is not None:
            agent_spaces = {
                a: (self.env.observation_space(a), self.env.action_space(a)) for a in self.env.possible_agents
            }
        elif _saved is not None:
            agent_spaces = dict(_saved["spaces"])
        else:
            raise ValueError("env: MADDPG needs an env (or, from load(), the saved spaces)")
        self.is_robust_options = isinstance(self.env, RobustOptionsParallelEnv) or set(agent_spaces) == {
            OPTIONS,
            ADVERSARY,
        }
        if discrete_policy is None:
            discrete_policy = "softmax" if self.is_robust_options else "gumbel"
        self.discrete_policy = discrete_policy
        self.agent_spaces = agent_spaces
        self.agents = [AgentSpec(name, *agent_spaces[name], discrete_policy) for name in agent_spaces]
        self._build_networks()
        self.episode_returns: list[dict[str, float]] = []
        self._episode_over = True
        # The multi-task structure behind predict() (saved, so a loaded model needs no env).
        self.inner_space: Any = None
        self.successors: Any = None
        if isinstance(self.env, RobustOptionsParallelEnv):
            self.inner_space, self.successors = self.env.inner_space, np.array(self.env.multitask.successors)
        elif _saved is not None:
            self.inner_space, self.successors = _saved.get("inner_space"), _saved.get("successors")
        if self.is_robust_options and self.inner_space is None:
            raise ValueError("env: agents named 'options' and 'adversary' must come from a RobustOptionsParallelEnv")

    def _build_networks(self) -> None:
        """Every agent's actor and centralised critic, their targets and optimisers, and the replay buffer."""
        critic_in = sum(a.observation_dim + a.action_dim for a in self.agents)
        self.actors = nn.ModuleDict({a.name: mlp(a.observation_dim, self.net_arch, a.output_dim) for a in self.agents})
        self.critics = nn.ModuleDict({a.name: mlp(critic_in, self.net_arch, 1) for a in self.agents})
        self.actor_targets = copy.deepcopy(self.actors).requires_grad_(False)
        self.critic_targets = copy.deepcopy(self.critics).requires_grad_(False)
        self.actor_optimizers = {
            a.name: th.optim.Adam(self.actors[a.name].parameters(), lr=self.learning_rate) for a in self.agents
        }
        self.critic_optimizers = {
            a.name: th.optim.Adam(self.critics[a.name].parameters(), lr=self.learning_rate) for a in self.agents
        }
        # RobustOptionsParallelEnv gives both players the same observation row.
        self.replay_buffer = _ReplayBuffer(
            min(self.buffer_size, 10_000_000),
            self.agents,
            shared_observation=isinstance(self.env, RobustOptionsParallelEnv),
        )

    # ------------------------------------------------------------------ acting
    def _observation_and_mask(self, agent: AgentSpec, observation: Any, info: Mapping[str, Any] | None):
        mask = None
        if isinstance(observation, Mapping):  # PettingZoo's Dict(observation=..., action_mask=...) form
            mask = observation.get("action_mask")
            observation = observation["observation"]
        if info is not None and info.get("action_mask") is not None:
            mask = info["action_mask"]
        flat = np.asarray(observation, dtype=np.float32).reshape(-1)
        if agent.kind != "box":
            mask = np.ones(agent.action_dim, np.float32) if mask is None else np.asarray(mask, np.float32)
            if not mask.any():
                raise ValueError(f"agent {agent.name!r}: its action_mask allows no action")
        return flat, mask

    def _act(
        self,
        agent: AgentSpec,
        observation: th.Tensor,
        mask: th.Tensor | None,
        deterministic: bool,
        target: bool = False,
    ) -> tuple[th.Tensor, th.Tensor]:
        """``(critic input, env action)`` for a batch: squashed Gaussian (Box) or one-hot / index (Discrete)."""
        network = (self.actor_targets if target else self.actors)[agent.name]
        output = run_mlp(network, observation)
        if agent.kind == "box":
            mean, log_std = agent.box_distribution(output)
            if deterministic:
                action = agent.squash(mean)
            else:
                noise = th.randn(mean.shape, generator=self.generator)
                action = agent.squash(mean + log_std.exp() * noise)
            return action, action
        logits = masked_logits(output, mask)
        if deterministic:
            index = logits.argmax(-1)
        else:
            index = (logits + gumbel(tuple(logits.shape), self.generator)).argmax(-1)  # Gumbel-max: a categorical draw
        return nn.functional.one_hot(index, agent.action_dim).float(), index

    def _env_action(self, agent: AgentSpec, action: th.Tensor) -> Any:
        if agent.kind == "box":
            return action.numpy().reshape(agent.action_space.shape).astype(agent.action_space.dtype)
        return np.int64(int(action) + agent.start)

    # ------------------------------------------------------------------ the update (top to bottom)
    def critic_target(self, agent: AgentSpec, batch: Mapping[str, th.Tensor]) -> th.Tensor:
        """``y = r_i + gamma (1 - terminated_i) Q'_i(o', a')`` with ``a'_j`` sampled from the target actors."""
        with th.no_grad():
            next_actions = [
                self._act(a, batch[f"{a.name}/next_obs"], batch.get(f"{a.name}/next_mask"), False, target=True)[0]
                for a in self.agents
            ]
            critic_input = th.cat([batch[f"{a.name}/next_obs"] for a in self.agents] + next_actions, dim=-1)
            next_q = self.critic_targets[agent.name](critic_input).squeeze(-1)
            n = agent.name
            return batch[f"{n}/reward"] + self.gamma * (1.0 - batch[f"{n}/terminated"]) * next_q

    def critic_loss(self, agent: AgentSpec, batch: Mapping[str, th.Tensor], target: th.Tensor) -> th.Tensor:
        """``mean (Q_i(o, a) - y)^2 + q_regularization * mean Q_i(o, a)^2``."""
        critic_input = th.cat(
            [batch[f"{a.name}/obs"] for a in self.agents] + [batch[f"{a.name}/action"] for a in self.agents], dim=-1
        )
        q = self.critics[agent.name](critic_input).squeeze(-1)
        return (q - target).pow(2).mean() + self.q_regularization * q.pow(2).mean()

    def actor_loss(self, agent: AgentSpec, batch: Mapping[str, th.Tensor]) -> th.Tensor:
        """``-mean Q_i(o, .., pi_i(o_i), ..) + policy_regularization * mean(outputs^2)``.

        The other agents' actions come from the batch.
        """
        observations = [batch[f"{a.name}/obs"] for a in self.agents]
        actions = [batch[f"{a.name}/action"] for a in self.agents]
        position = self.agents.index(agent)
        output = self.actors[agent.name](batch[f"{agent.name}/obs"])
        regularization = output.pow(2).mean()
        critic = self.critics[agent.name]
        if agent.kind == "box":
            mean, log_std = agent.box_distribution(output)
            noise = th.randn(mean.shape, generator=self.generator)
            actions[position] = agent.squash(mean + log_std.exp() * noise)
            q = critic(th.cat(observations + actions, dim=-1)).squeeze(-1)
        elif agent.kind == "gumbel":
            logits = masked_logits(output, batch.get(f"{agent.name}/mask"))
            actions[position] = th.softmax(logits + gumbel(tuple(logits.shape), self.generator), dim=-1)
            q = critic(th.cat(observations + actions, dim=-1)).squeeze(-1)
        else:  # "softmax": the exact expectation over the agent's own actions
            probabilities = th.softmax(masked_logits(output, batch.get(f"{agent.name}/mask")), dim=-1)
            n, k = probabilities.shape
            values = []
            for choice in range(k):
                actions[position] = nn.functional.one_hot(th.full((n,), choice), k).float()
                values.append(critic(th.cat(observations + actions, dim=-1)).squeeze(-1))
            q = (probabilities * th.stack(values, dim=-1)).sum(-1)
        return -q.mean() + self.policy_regularization * regularization

    def train(self) -> dict[str, float]:
        """One MADDPG update of every agent (critic, then actor), then the Polyak step of every target."""
        stats: dict[str, float] = {}
        for agent in self.agents:
            batch = self.replay_buffer.sample(self.batch_size, self.np_random)
            target = self.critic_target(agent, batch)
            loss = self.critic_loss(agent, batch, target)
            self._step(self.critic_optimizers[agent.name], self.critics[agent.name], loss)
            stats[f"{agent.name}/critic_loss"] = loss.item()
            loss = self.actor_loss(agent, batch)
            self._step(self.actor_optimizers[agent.name], self.actors[agent.name], loss)
            stats[f"{agent.name}/actor_loss"] = loss.item()
        with th.no_grad():
            for online, targets in ((self.actors, self.actor_targets), (self.critics, self.critic_targets)):
                for p, p_target in zip(online.parameters(), targets.parameters(), strict=True):
                    p_target.lerp_(p, self.tau)
        return stats

    @property
    def at_resumable_point(self) -> bool:
        """True between episodes (outside ``learn``, or on the step that ends one)."""
        return self._episode_over

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Pickle the replay buffer (its written rows) to ``path`` or an open binary file, as SB3's."""
        save_to_pkl(path, self.replay_buffer)

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Restore a buffer written by :meth:`save_replay_buffer`; it must match this model's agents."""
        buffer = load_from_pkl(path)
        if not isinstance(buffer, _ReplayBuffer) or set(buffer.arrays) | set(buffer.aliases) != set(
            self.replay_buffer.arrays
        ) | set(self.replay_buffer.aliases):
            raise ValueError(f"path: {path} does not hold a replay buffer of this MADDPG's agents")
        self.replay_buffer = buffer

    def _step(self, optimizer: th.optim.Optimizer, network: nn.Module, loss: th.Tensor) -> None:
        optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(network.parameters(), self.max_grad_norm)
        optimizer.step()

    # ------------------------------------------------------------------ training loop
    def learn(
        self,
        total_timesteps: int,
        callback: Any = None,
        log_interval: int = 100,
        progress_bar: bool = False,
        reset_num_timesteps: bool = True,
    ) -> MADDPG:
        """Play and learn until ``num_timesteps`` env steps (joint steps of all agents) have been taken.

        ``log_interval`` is in episodes. Episodes are reset with seeds drawn from the model's seed.
        """
        total_timesteps, callback = self._setup_learn(total_timesteps, callback, progress_bar, reset_num_timesteps)
        log_interval = positive_int(log_interval, "log_interval")
        env: Any = self.env
        callback.on_training_start(locals(), globals())
        observations, infos = env.reset(seed=int(self.np_random.integers(2**31)))
        returns = dict.fromkeys(env.possible_agents, 0.0)
        stats: dict[str, float] = {}
        while self.num_timesteps < total_timesteps:
            flat, masks, critic_actions, env_actions = {}, {}, {}, {}
            with th.inference_mode():
                for agent in self.agents:
                    flat[agent.name], masks[agent.name] = self._observation_and_mask(
                        agent, observations[agent.name], infos.get(agent.name)
                    )
                    mask = None if masks[agent.name] is None else th.as_tensor(masks[agent.name])[None]
                    critic_action, env_action = self._act(agent, th.as_tensor(flat[agent.name])[None], mask, False)
                    critic_actions[agent.name] = critic_action[0].numpy()
                    env_actions[agent.name] = self._env_action(agent, env_action[0])
            next_observations, rewards, terminations, truncations, next_infos = env.step(env_actions)
            if set(rewards) != set(env.possible_agents):
                raise ValueError("env: MADDPG needs every agent to act on every step until the episode ends")
            row: dict[str, Any] = {}
            for agent in self.agents:
                n = agent.name
                next_flat, next_mask = self._observation_and_mask(agent, next_observations[n], next_infos.get(n))
                row.update(
                    {
                        f"{n}/obs": flat[n],
                        f"{n}/next_obs": next_flat,
                        f"{n}/action": critic_actions[n],
                        f"{n}/reward": rewards[n],
                        f"{n}/terminated": float(terminations[n]),
                    }
                )
                if agent.kind != "box":
                    row[f"{n}/mask"], row[f"{n}/next_mask"] = masks[n], next_mask
                returns[n] += float(rewards[n])
            self.replay_buffer.add(row)
            self.num_timesteps += 1
            if self.num_timesteps % self.train_freq == 0 and self.replay_buffer.size >= max(
                self.learning_starts, self.batch_size
            ):
                for _ in range(self.gradient_steps):
                    stats = self.train()
            episode_over = any(terminations.values()) or any(truncations.values())
            # learn() starts with a reset drawn from np_random, as the loop does after an episode: a
            # checkpoint at an episode's end resumes exactly.
            self._episode_over = episode_over
            callback.update_locals(locals())
            if not callback.on_step():
                break
            if episode_over:
                self.episode_returns.append(dict(returns))
                if len(self.episode_returns) % log_interval == 0:
                    self._log(stats, log_interval)
                observations, infos = env.reset(seed=int(self.np_random.integers(2**31)))
                returns = dict.fromkeys(env.possible_agents, 0.0)
            else:
                observations, infos = next_observations, next_infos
        self._episode_over = True  # the next learn() starts a new episode
        callback.on_training_end()
        return self

    def _log(self, stats: Mapping[str, float], window: int) -> None:
        recent = self.episode_returns[-window:]
        for agent in self.agents:
            self.logger.record(f"rollout/{agent.name}_return", float(np.mean([r[agent.name] for r in recent])))
        for key, value in stats.items():
            self.logger.record(f"train/{key}", value)
        self.logger.record("time/episodes", len(self.episode_returns))
        self.logger.dump(step=self.num_timesteps)

    # ------------------------------------------------------------------ the options, for evaluation
    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """Actions of the options agent for multi-task Dict observations (batched or single).

        On a general PettingZoo env, ``observation`` is a dict agent -> observation (single step)
        and the result is a dict agent -> env action.
        """
        with th.no_grad():
            if not self.is_robust_options:
                actions = {}
                for agent in self.agents:
                    flat, mask = self._observation_and_mask(agent, observation[agent.name], None)
                    mask_t = None if mask is None else th.as_tensor(mask)[None]
                    actions[agent.name] = self._env_action(
                        agent, self._act(agent, th.as_tensor(flat)[None], mask_t, deterministic)[1][0]
                    )
                return actions, None  # type: ignore[return-value]
            single = np.ndim(observation["subtask"]) == 0
            rows = game_observations(observation, self.inner_space, len(self.successors))
            rows = rows[None] if single else rows
            agent = self.agents[[a.name for a in self.agents].index(OPTIONS)]
            action = self._act(agent, th.as_tensor(rows, dtype=th.float32), None, deterministic)[1].numpy()
        action = action.reshape(len(rows), *(agent.action_space.shape or ())).astype(agent.action_space.dtype)
        return (action[0] if single else action), None

    def subtask_probabilities(self, observation: Any) -> np.ndarray:
        """The adversary agent's masked softmax over next subtasks for multi-task Dict observations ``(N, K)``."""
        if not self.is_robust_options:
            raise ValueError("subtask_probabilities: this MADDPG does not play the robust-options game")
        rows = np.atleast_2d(game_observations(observation, self.inner_space, len(self.successors)))
        subtask = np.atleast_1d(np.asarray(observation["subtask"], dtype=np.int64))
        mask = self.successors[subtask].astype(np.float32)
        with th.no_grad():
            logits = self.actors[ADVERSARY](th.as_tensor(rows))
            return th.softmax(masked_logits(logits, th.as_tensor(mask, dtype=th.float32)), -1).numpy()

    # ------------------------------------------------------------------ saving
    def _save_data(self) -> dict[str, Any]:
        return {
            "algorithm": "MADDPG",
            "env_id": self.env_id,
            "spaces": self.agent_spaces,
            "inner_space": self.inner_space,
            "successors": None if self.successors is None else self.successors.tolist(),
            "hyperparameters": dict(
                learning_rate=self.learning_rate,
                batch_size=self.batch_size,
                gamma=self.gamma,
                tau=self.tau,
                net_arch=self.net_arch,
                policy_regularization=self.policy_regularization,
                q_regularization=self.q_regularization,
                learning_starts=self.learning_starts,
                train_freq=self.train_freq,
                max_grad_norm=self.max_grad_norm,
                gradient_steps=self.gradient_steps,
                buffer_size=self.buffer_size,
                discrete_policy=self.discrete_policy,
                subtask_time_limit=self.subtask_time_limit,
            ),
            "verbose": self.verbose,
        }

    def _modules(self) -> dict[str, Any]:
        modules: dict[str, Any] = {
            "actors": self.actors,
            "critics": self.critics,
            "actor_targets": self.actor_targets,
            "critic_targets": self.critic_targets,
        }
        for agent in self.agents:
            modules[f"actor_optimizer/{agent.name}"] = self.actor_optimizers[agent.name]
            modules[f"critic_optimizer/{agent.name}"] = self.critic_optimizers[agent.name]
        return modules

    @classmethod
    def _from_saved(cls, data: dict[str, Any], env: Any) -> MADDPG:
        hyperparameters = dict(data["hyperparameters"])
        if env is None:
            hyperparameters["subtask_time_limit"] = "env"
            saved = {**data, "successors": None if data["successors"] is None else np.asarray(data["successors"], bool)}
            model = cls(None, seed=data["seed"], verbose=data["verbose"], _saved=saved, **hyperparameters)
            model.env_id = data["env_id"]
            return model
        if isinstance(env, ParallelEnv):
            hyperparameters["subtask_time_limit"] = "env"
        model = cls(env, seed=data["seed"], verbose=data["verbose"], **hyperparameters)
        saved = {a: tuple(s) for a, s in data["spaces"].items()}
        if {a: tuple(s) for a, s in model.agent_spaces.items()} != saved:
            raise ValueError(f"env: its agents' spaces {model.agent_spaces} differ from the saved model's {saved}")
        return model

    def __repr__(self) -> str:
        return f"MADDPG(agents={[a.name for a in self.agents]}, num_timesteps={self.num_timesteps})"
