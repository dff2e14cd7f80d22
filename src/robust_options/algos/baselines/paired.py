"""PAIRED (Dennis et al., 2020, "Emergent Complexity and Zero-shot Transfer via Unsupervised Environment Design").

The robust-options version of the paper (Section 6, "Baselines"; the authors' code keyshor/rosac,
``hybrid_gym/rl/paired.py`` and ``hybrid_gym/rl/ppo/multi_agent.py``): the env designer is an
*adversary* that picks an open-loop task, a sequence of ``task_length`` subtasks, from a learnable
table of logits ``(task_length, K)`` (zero at the start). Each iteration:

1. the adversary samples one task (position ``i`` masked to the subtasks allowed after position
   ``i - 1``);
2. a **protagonist** and an **antagonist**, each with one actor and one critic per subtask
   (:class:`PerSubtaskActorCritic`, weights stacked over subtasks), each collect ``n_steps`` env
   steps on that task (episodes restart on the same task), with the authors' reward shaping:
   ``+2B`` on completing a subtask (in place of the env's bonus) and ``-B`` at a time-out;
3. the regret is ``max over the antagonist's complete episodes of its discounted return`` minus
   ``the mean discounted return of the protagonist's``;
4. both agents take a PPO update on their own batch (clipped surrogate, clipped value loss, GAE,
   normalised advantages, an entropy bonus, gradient-norm clipping);
5. every ``adversary_batch_size`` iterations the adversary takes ``adversary_updates`` Adam steps of
   REINFORCE without a baseline, ``loss = -sum_b regret_b log p(task_b)``.

Env steps (``num_timesteps``) count both agents' steps. The options are the protagonist's
(``predict``); ``fixed_task`` pins the adversary to one task (no adversary learning), which is how
the protagonist is checked to learn each subtask on its own.

PPO's per-subtask Adam (:class:`StackedAdam`) moves only the subtasks present in a minibatch, so
one subtask's data never moves another subtask's weights, as with one optimiser per network.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

from robust_options._validation import (
    boolean,
    discount,
    layer_sizes,
    non_negative,
    positive,
    positive_int,
    probability,
)
from robust_options.algos.baselines.base import GameAlgorithm
from robust_options.algos.common import _fast
from robust_options.algos.common.networks import LOG_STD_MAX, LOG_STD_MIN, StackedLinear, StackedMLP
from robust_options.envs.core import get_multitask_env, parse_task

__all__ = [
    "PAIRED",
    "PAIRED_HYPERPARAMETERS",
    "PerSubtaskActorCritic",
    "StackedAdam",
    "TaskAdversary",
    "compute_gae",
]

# The paper (Appendix, "Experimental Details") and the authors' code (keyshor/rosac,
# test/rooms/paired.py, test/f110_turn/paired.py). learning_rate: the paper's (the code used 1e-2 on
# Rooms); shaping_bonus: the code's B of the reward shaping; policy_coef: the code's weight 10 of the
# clipped surrogate.
#
# state_dependent_std: the authors' actors have a state-dependent log-std head. On Rooms it is off
# (one learnt log-std per subtask, as SB3's PPO): with the head PPO stops exploring before it finds
# the `left` exit (docs/baselines.md, Verification; benchmarks/investigations/bench_ppo_check.py).
PAIRED_HYPERPARAMETERS: dict[str, dict[str, Any]] = {
    "RobustRooms-v0": dict(
        net_arch=[64, 64],
        learning_rate=0.02,
        vf_coef=0.5,
        shaping_bonus=50.0,
        task_length=5,
        state_dependent_std=False,
    ),
    "RobustF110-v0": dict(net_arch=[128, 128], learning_rate=1e-3, vf_coef=0.05, shaping_bonus=100.0, task_length=25),
}
# Shared by every env (and the defaults on an env not in the table).
COMMON_HYPERPARAMETERS: dict[str, Any] = dict(
    net_arch=[64, 64],
    state_dependent_std=True,  # the authors' log-std head
    learning_rate=3e-4,
    vf_coef=0.5,
    shaping_bonus=None,  # None: the env's completion bonus
    timeout_penalty=None,  # None: the shaping bonus (the authors' -B)
    task_length=5,
    n_steps=512,
    batch_size=128,
    n_epochs=4,
    clip_range=0.1,
    gamma=0.99,
    gae_lambda=0.95,
    normalize_advantage=True,
    ent_coef=0.005,
    policy_coef=10.0,
    max_grad_norm=0.5,
    adversary_learning_rate=3e-3,
    adversary_batch_size=8,
    adversary_updates=8,
)


# --------------------------------------------------------------------------------------------
# PPO pieces.
# --------------------------------------------------------------------------------------------


def compute_gae(
    rewards: np.ndarray, values: np.ndarray, dones: np.ndarray, last_value: float, gamma: float, gae_lambda: float
) -> np.ndarray:
    """Generalised advantage estimates ``A_t = sum_l (gamma lambda)^l delta_{t+l}`` within each episode.

    ``delta_t = r_t + gamma V(s_{t+1}) (1 - done_t) - V(s_t)``; ``dones[t]`` ends the episode after
    step ``t`` (no bootstrap); ``last_value`` is ``V`` of the state after the last step.
    """
    rewards, values, dones = (np.asarray(a, dtype=np.float64) for a in (rewards, values, dones))
    advantages = np.zeros_like(rewards)
    next_value, next_advantage = float(last_value), 0.0
    for t in range(len(rewards) - 1, -1, -1):
        alive = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_value * alive - values[t]
        next_advantage = delta + gamma * gae_lambda * alive * next_advantage
        advantages[t] = next_advantage
        next_value = values[t]
    return advantages


class StackedAdam(th.optim.Optimizer):
    """Adam over parameters stacked along a leading subtask axis, stepping only the active subtasks.

    ``step(active)`` with ``active`` a ``(K,)`` bool tensor updates the moments, the step count and
    the weights of the active slices only: as K separate Adams, one per subtask network, of which
    only those that saw data step.
    """

    def __init__(self, params, lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        super().__init__(params, dict(lr=lr, betas=betas, eps=eps))

    @th.no_grad()
    def step(self, active: th.Tensor) -> None:  # type: ignore[override]
        """One Adam step of the ``active`` subtasks' slices.

        The arithmetic is Adam's, element by element, with the inactive slices kept by ``where``.
        ``torch.optim.Adam(foreach=True)`` cannot stand in: it keeps one step count per tensor,
        where each subtask's slice needs its own. On the fast path the element-wise operations run
        as multi-tensor operations over all parameters at once (:func:`_each`).
        """
        step_increment = active.float()
        for group in self.param_groups:
            beta1, beta2 = group["betas"]
            params = [p for p in group["params"] if p.grad is not None]
            if not params:
                continue
            for p in params:
                if not self.state[p]:
                    self.state[p].update(
                        step=th.zeros(p.shape[0]), exp_avg=th.zeros_like(p), exp_avg_sq=th.zeros_like(p)
                    )
            states = [self.state[p] for p in params]
            grads = [p.grad for p in params]
            exp_avg = [state["exp_avg"] for state in states]
            exp_avg_sq = [state["exp_avg_sq"] for state in states]
            shapes = [(-1,) + (1,) * (p.dim() - 1) for p in params]
            on = [active.view(shape) for shape in shapes]
            _each("add_", [state["step"] for state in states], [step_increment] * len(states))
            new_avg = _each("add", _each("mul", exp_avg, beta1), _each("mul", grads, 1 - beta1))
            new_avg_sq = _each(
                "add", _each("mul", exp_avg_sq, beta2), _each("mul", _each("mul", grads, 1 - beta2), grads)
            )
            for mask, old, new in zip(on + on, exp_avg + exp_avg_sq, new_avg + new_avg_sq, strict=True):
                old.copy_(th.where(mask, new, old))
            # Bias corrections per subtask, from each parameter's step count (shared by all in practice).
            corrections: dict[tuple[float, ...], tuple[th.Tensor, th.Tensor]] = {}
            first, second = [], []
            for state, shape in zip(states, shapes, strict=True):
                steps = state["step"].clamp(min=1.0)
                key = tuple(steps.tolist())
                if key not in corrections:
                    corrections[key] = (1 - beta1**steps, 1 - beta2**steps)
                first.append(corrections[key][0].view(shape))
                second.append(corrections[key][1].view(shape))
            m_hat = _each("div", exp_avg, first)
            v_hat = _each("div", exp_avg_sq, second)
            updates = _each("div", _each("mul", m_hat, group["lr"]), _each("add", _each("sqrt", v_hat), group["eps"]))
            for p, mask, update in zip(params, on, updates, strict=True):
                p.sub_(th.where(mask, update, th.zeros_like(p)))


def _each(name: str, tensors: list[th.Tensor], *others: Any) -> list[th.Tensor]:
    """``torch.<name>`` (``Tensor.<name>`` where it ends in ``_``: in place) on each of ``tensors``, with the matching
    element of each list in ``others`` or the same scalar; on the fast path one multi-tensor operation."""
    fast = _fast.foreach(name, tensors, *others)
    if fast is not None:
        return fast
    columns = [other if isinstance(other, (list, tuple)) else [other] * len(tensors) for other in others]
    if name.endswith("_"):
        for tensor, *arguments in zip(tensors, *columns, strict=True):
            getattr(tensor, name)(*arguments)
        return tensors
    return [getattr(th, name)(tensor, *arguments) for tensor, *arguments in zip(tensors, *columns, strict=True)]


class PerSubtaskActorCritic(nn.Module):
    """One Gaussian actor and one value network per subtask, weights stacked over subtasks.

    The actor's mean is ``center + half_range * tanh(.)`` (the authors': ``bound * tanh``), its
    log-std a state-dependent head (``state_dependent_std``, the authors') or one learnt vector per
    subtask (SB3's PPO; starting at 0), clamped to ``[LOG_STD_MIN, LOG_STD_MAX]`` = [-20, 2];
    samples are not squashed (the env clips them into its box).
    """

    center: th.Tensor
    half_range: th.Tensor

    def __init__(
        self,
        num_subtasks: int,
        features_dim: int,
        action_space: spaces.Box,
        hidden: Sequence[int],
        state_dependent_std: bool = True,
    ) -> None:
        super().__init__()
        self.num_subtasks = num_subtasks
        action_dim = int(np.prod(action_space.shape))
        self.latent = StackedMLP(num_subtasks, features_dim, list(hidden), None, nn.Tanh)
        width = self.latent.out_features
        self.mean = StackedLinear(num_subtasks, width, action_dim)
        # Either a head on the latent or a (K, 1, A) parameter: the leading subtask axis lets
        # StackedAdam step it per subtask like every stacked weight.
        self.log_std: StackedLinear | None = None
        self.free_log_std: nn.Parameter | None = None
        if state_dependent_std:
            self.log_std = StackedLinear(num_subtasks, width, action_dim)
        else:
            self.free_log_std = nn.Parameter(th.zeros(num_subtasks, 1, action_dim))
        self.value = StackedMLP(num_subtasks, features_dim, list(hidden), 1, nn.Tanh)
        low, high = action_space.low.reshape(-1), action_space.high.reshape(-1)
        self.register_buffer("center", th.as_tensor((high + low) / 2.0, dtype=th.float32))
        self.register_buffer("half_range", th.as_tensor((high - low) / 2.0, dtype=th.float32))

    def forward(self, features: th.Tensor, subtask: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Mean, std and value ``(N, A), (N, A), (N,)`` of rows ``features (N, d)``, each by its subtask's networks."""
        stacked = features.unsqueeze(0).expand(self.num_subtasks, *features.shape)
        rows = th.arange(len(subtask))
        latent = self.latent(stacked)
        mean = self.center + self.half_range * th.tanh(self.mean(latent))
        if self.log_std is not None:
            log_std = self.log_std(latent)
        else:
            assert self.free_log_std is not None  # built with one or the other
            log_std = self.free_log_std.expand_as(mean)
        log_std = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        value = self.value(stacked).squeeze(-1)
        return mean[subtask, rows], log_std[subtask, rows].exp(), value[subtask, rows]

    def forward_one(self, features: th.Tensor, subtask: int) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """:meth:`forward` of one row ``features (1, d)`` in ``subtask``: ``(1, A), (1, A), (1,)``.

        The rollouts' per-step inference. It runs the very tensor operations of :meth:`forward` on
        the same shapes (so it gives the same numbers, bit for bit), without the module calls and
        the advanced indexing, which cost more than the arithmetic on one row.
        """
        stacked = features.unsqueeze(0).expand(self.num_subtasks, *features.shape)
        latent = self.latent.forward(stacked)
        mean = self.center + self.half_range * th.tanh(self.mean.forward(latent))
        if self.log_std is not None:
            log_std = self.log_std.forward(latent)
        else:
            assert self.free_log_std is not None  # built with one or the other
            log_std = self.free_log_std.expand_as(mean)
        log_std = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        value = self.value.forward(stacked).squeeze(-1)
        return mean[subtask], log_std[subtask].exp(), value[subtask]


def _gaussian_log_prob(actions: th.Tensor, mean: th.Tensor, std: th.Tensor) -> th.Tensor:
    return (-0.5 * ((actions - mean) / std).pow(2) - std.log() - 0.5 * math.log(2 * math.pi)).sum(-1)


def _gaussian_entropy(std: th.Tensor) -> th.Tensor:
    return (0.5 + 0.5 * math.log(2 * math.pi) + std.log()).sum(-1)


class PPOAgent:
    """A protagonist or antagonist: per-subtask actor-critic, its optimiser and the PPO update."""

    def __init__(self, network: PerSubtaskActorCritic, settings: Mapping[str, Any]) -> None:
        self.network = network
        self.settings = dict(settings)
        self.optimizer = StackedAdam(network.parameters(), lr=settings["learning_rate"])

    def act(self, features: np.ndarray, subtask: int, generator: th.Generator) -> tuple[np.ndarray, float, float]:
        """A sampled action (unclipped), its log-probability and the value, for one observation."""
        with th.inference_mode():
            mean, std, value = self.network.forward_one(th.as_tensor(features)[None], int(subtask))
            action = mean + std * th.randn(mean.shape, generator=generator)
            return action[0].numpy(), float(_gaussian_log_prob(action, mean, std)[0]), float(value[0])

    def loss(self, batch: Mapping[str, th.Tensor]) -> th.Tensor:
        """``policy_coef * clipped surrogate + vf_coef * clipped value loss - ent_coef * entropy``."""
        s = self.settings
        mean, std, value = self.network(batch["features"], batch["subtask"])
        log_prob = _gaussian_log_prob(batch["actions"], mean, std)
        advantages = batch["advantages"]
        if s["normalize_advantage"] and len(advantages) > 1:
            advantages = (advantages - advantages.mean()) / (advantages.std(unbiased=False) + 1e-8)
        ratio = (log_prob - batch["log_probs"]).exp()
        clip = s["clip_range"]
        policy_loss = -th.min(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages).mean()
        returns = batch["values"] + batch["advantages"]
        clipped_value = batch["values"] + (value - batch["values"]).clamp(-clip, clip)
        value_loss = 0.5 * th.max((value - returns).pow(2), (clipped_value - returns).pow(2)).mean()
        entropy = _gaussian_entropy(std).mean()
        return s["policy_coef"] * policy_loss + s["vf_coef"] * value_loss - s["ent_coef"] * entropy

    def update(self, rollout: Mapping[str, np.ndarray], rng: np.random.Generator) -> float:
        """``n_epochs`` passes of shuffled minibatches over ``rollout``; returns the last minibatch's loss."""
        s = self.settings
        tensors = {k: th.as_tensor(v) for k, v in rollout.items()}
        n = len(tensors["subtask"])
        loss_value = 0.0
        for _ in range(s["n_epochs"]):
            order = rng.permutation(n)
            for start in range(0, n, s["batch_size"]):
                index = th.as_tensor(order[start : start + s["batch_size"]])
                batch = {k: v[index] for k, v in tensors.items()}
                loss = self.loss(batch)
                self.optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self.network.parameters(), s["max_grad_norm"])
                active = th.zeros(self.network.num_subtasks, dtype=th.bool)
                active[batch["subtask"]] = True
                self.optimizer.step(active)
                loss_value = loss.item()
        return loss_value


# --------------------------------------------------------------------------------------------
# The adversary.
# --------------------------------------------------------------------------------------------


class TaskAdversary(nn.Module):
    """An open-loop task designer: a ``(task_length, K)`` table of logits, trained by REINFORCE on regret."""

    def __init__(self, task_length: int, successors: np.ndarray, learning_rate: float) -> None:
        super().__init__()
        self.successors = th.as_tensor(np.asarray(successors, dtype=bool))
        k = self.successors.shape[0]
        self.logits = nn.Parameter(th.zeros(task_length, k))
        self.optimizer = th.optim.Adam([self.logits], lr=learning_rate)

    def masks(self, tasks: th.Tensor) -> th.Tensor:
        """``(B, L, K)`` allowed subtasks at each position of each task (position 0: all)."""
        b, length = tasks.shape
        first = th.ones(b, 1, self.successors.shape[0], dtype=th.bool)
        return th.cat([first, self.successors[tasks[:, :-1]]], dim=1) if length > 1 else first

    def log_prob(self, tasks: th.Tensor) -> th.Tensor:
        """``(B,)`` log-probability of each task ``(B, L)`` under the masked softmax of every position."""
        logits = self.logits.unsqueeze(0).expand(len(tasks), -1, -1).masked_fill(~self.masks(tasks), -math.inf)
        log_softmax = th.log_softmax(logits, dim=-1)
        return log_softmax.gather(-1, tasks.unsqueeze(-1)).squeeze(-1).sum(-1)

    def probabilities(self) -> th.Tensor:
        """``(L, K)`` softmax of the logits, before any successor masking."""
        return th.softmax(self.logits.detach(), dim=-1)

    def sample(self, generator: th.Generator) -> tuple[int, ...]:
        """One task, drawn position by position from the masked softmax."""
        task: list[int] = []
        with th.no_grad():
            for position in range(self.logits.shape[0]):
                logits = self.logits[position]
                if task:
                    logits = logits.masked_fill(~self.successors[task[-1]], -math.inf)
                task.append(int(th.multinomial(th.softmax(logits, -1), 1, generator=generator)))
        return tuple(task)

    def loss(self, tasks: th.Tensor, regrets: th.Tensor) -> th.Tensor:
        """REINFORCE without a baseline: ``-sum_b regret_b log p(task_b)``."""
        return -(regrets * self.log_prob(tasks)).sum()

    def update(self, tasks: Sequence[Sequence[int]], regrets: Sequence[float], steps: int) -> float:
        """``steps`` Adam steps on :meth:`loss` for this batch; returns the last loss."""
        task_tensor = th.as_tensor(np.asarray(tasks, dtype=np.int64))
        regret_tensor = th.as_tensor(np.asarray(regrets, dtype=np.float32))
        value = 0.0
        for _ in range(steps):
            loss = self.loss(task_tensor, regret_tensor)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            value = loss.item()
        return value


# --------------------------------------------------------------------------------------------
# The algorithm.
# --------------------------------------------------------------------------------------------


def _flat_features(observation: Any, inner: spaces.Space) -> np.ndarray:
    raw = np.asarray(observation)
    if isinstance(inner, spaces.Discrete):
        return np.eye(inner.n, dtype=np.float32)[raw.astype(np.int64) - inner.start]
    return raw.reshape(*raw.shape[: raw.ndim - len(inner.shape or ())], -1).astype(np.float32)


def _env_facts(env: Any, saved: Mapping[str, Any] | None) -> tuple[Any, Any, np.ndarray, tuple[str, ...], float]:
    """Spaces, successors, subtask names and completion bonus: from the env, or from a saved model's record."""
    if env is not None:
        multitask = get_multitask_env(env)
        return (
            env.observation_space,
            env.action_space,
            np.array(multitask.successors),
            tuple(multitask.subtasks),
            float(multitask.completion_bonus),
        )
    if saved is not None:
        return (
            saved["observation_space"],
            saved["action_space"],
            np.asarray(saved["successors"], dtype=bool),
            tuple(saved["subtasks"]),
            float(saved["env_bonus"]),
        )
    raise ValueError("env: PAIRED needs a multi-task env (or, from load(), the saved spaces)")


def _settings(given: Mapping[str, Any], env_id: str | None, env_bonus: float) -> dict[str, Any]:
    """The hyperparameters: each given one, else the env's default, else the common one; checked."""
    defaults = {**COMMON_HYPERPARAMETERS, **PAIRED_HYPERPARAMETERS.get(env_id or "", {})}
    s: dict[str, Any] = {key: defaults[key] if value is None else value for key, value in given.items()}
    if s["shaping_bonus"] is None:
        s["shaping_bonus"] = env_bonus
    if s["timeout_penalty"] is None:
        s["timeout_penalty"] = s["shaping_bonus"]
    for key in ("task_length", "n_steps", "batch_size", "n_epochs", "adversary_batch_size", "adversary_updates"):
        s[key] = positive_int(s[key], key)
    for key in ("learning_rate", "adversary_learning_rate", "max_grad_norm", "clip_range"):
        s[key] = positive(s[key], key)
    for key in ("vf_coef", "ent_coef", "policy_coef", "shaping_bonus", "timeout_penalty"):
        s[key] = non_negative(s[key], key)
    s["gamma"] = discount(s["gamma"], "gamma")
    s["gae_lambda"] = probability(s["gae_lambda"], "gae_lambda")
    for key in ("normalize_advantage", "state_dependent_std"):
        s[key] = boolean(s[key], key)
    s["net_arch"] = layer_sizes(s["net_arch"], "net_arch", allow_empty=False)
    return s


class PAIRED(GameAlgorithm):
    """PAIRED with per-subtask PPO agents and a logit-table adversary; see the module docstring.

    ``net_arch``, ``state_dependent_std``, ``learning_rate``, ``vf_coef`` and ``shaping_bonus``:
    ``None`` takes the value for the env (:data:`PAIRED_HYPERPARAMETERS`: the paper's, and on Rooms
    a state-independent log-std); ``shaping_bonus`` ``None`` there: the env's bonus. ``n_steps``,
    ``batch_size``, ``n_epochs``, ``clip_range``, ``gamma``, ``gae_lambda``, ``normalize_advantage``,
    ``ent_coef``, ``policy_coef`` and ``max_grad_norm`` are PPO's (per agent and iteration:
    ``n_steps`` env steps); ``adversary_learning_rate``, ``adversary_batch_size`` and
    ``adversary_updates`` the REINFORCE adversary's.

    Args:
        env: a multi-task env with a Box action space (instance or registered id).
        task_length: subtasks per adversary task (the evaluation length: 5 on Rooms, 25 on F1/10th).
        timeout_penalty: subtracted at a time-out (``None``: ``shaping_bonus``, the authors' ``-B``).
        fixed_task: a task (names or indices) the adversary always picks; it then does not learn.
        seed: everything is drawn from it.
    """

    def __init__(
        self,
        env: gym.Env | str | None,
        *,
        task_length: int | None = None,
        net_arch: Sequence[int] | None = None,
        state_dependent_std: bool | None = None,
        learning_rate: float | None = None,
        vf_coef: float | None = None,
        shaping_bonus: float | None = None,
        timeout_penalty: float | None = None,
        n_steps: int | None = None,
        batch_size: int | None = None,
        n_epochs: int | None = None,
        clip_range: float | None = None,
        gamma: float | None = None,
        gae_lambda: float | None = None,
        normalize_advantage: bool | None = None,
        ent_coef: float | None = None,
        policy_coef: float | None = None,
        max_grad_norm: float | None = None,
        adversary_learning_rate: float | None = None,
        adversary_batch_size: int | None = None,
        adversary_updates: int | None = None,
        fixed_task: Sequence[int | str] | None = None,
        seed: int | None = None,
        verbose: int = 0,
        device: str | th.device = "cpu",
        _saved: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__(seed=seed, verbose=verbose, device=device)
        if isinstance(env, str):
            import robust_options  # noqa: F401  (registers the envs)

            env = gym.make(env)
        self.env: Any = env
        spec = getattr(env, "spec", None)
        self.env_id = spec.id if spec is not None else (_saved or {}).get("env_id")
        observation_space, action_space, successors, subtasks, env_bonus = _env_facts(env, _saved)
        if not isinstance(action_space, spaces.Box):
            raise TypeError(f"env: PAIRED's Gaussian actors need a Box action space, got {action_space}")
        self.observation_space, self.action_space = observation_space, action_space
        self.inner_space: Any = observation_space["observation"]
        self.successors, self.subtasks, self.env_bonus = successors, subtasks, env_bonus
        k = len(subtasks)

        given: dict[str, Any] = dict(
            task_length=task_length,
            net_arch=net_arch,
            state_dependent_std=state_dependent_std,
            learning_rate=learning_rate,
            vf_coef=vf_coef,
            shaping_bonus=shaping_bonus,
            timeout_penalty=timeout_penalty,
            n_steps=n_steps,
            batch_size=batch_size,
            n_epochs=n_epochs,
            clip_range=clip_range,
            gamma=gamma,
            gae_lambda=gae_lambda,
            normalize_advantage=normalize_advantage,
            ent_coef=ent_coef,
            policy_coef=policy_coef,
            max_grad_norm=max_grad_norm,
            adversary_learning_rate=adversary_learning_rate,
            adversary_batch_size=adversary_batch_size,
            adversary_updates=adversary_updates,
        )
        s = _settings(given, self.env_id, env_bonus)
        self.settings = s
        self.fixed_task = None if fixed_task is None else parse_task(fixed_task, subtasks, successors)
        if self.fixed_task is not None and len(self.fixed_task) != s["task_length"]:
            if task_length is not None:
                raise ValueError(f"fixed_task has {len(self.fixed_task)} subtasks but task_length is {task_length}")
            s["task_length"] = len(self.fixed_task)

        self.features_dim = features_dim = (
            int(self.inner_space.n)
            if isinstance(self.inner_space, spaces.Discrete)
            else int(np.prod(self.inner_space.shape))
        )
        self.protagonist, self.antagonist = (
            PPOAgent(PerSubtaskActorCritic(k, features_dim, action_space, s["net_arch"], s["state_dependent_std"]), s)
            for _ in range(2)
        )
        self.adversary = TaskAdversary(s["task_length"], successors, s["adversary_learning_rate"])
        self._pending_tasks: list[tuple[int, ...]] = []
        self._pending_regrets: list[float] = []
        self.iteration = 0
        self.iteration_log: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ one iteration
    def collect(self, agent: PPOAgent, task: Sequence[int]) -> tuple[dict[str, np.ndarray], list[float], int]:
        """``n_steps`` steps of ``agent`` on ``task``.

        Returns the rollout (advantages computed), the discounted returns of its complete episodes
        and the number of subtasks completed.
        """
        s, env = self.settings, self.env
        n = s["n_steps"]
        features = np.zeros((n, self.features_dim), np.float32)
        subtask = np.zeros(n, np.int64)
        actions = np.zeros((n, int(np.prod(self.action_space.shape))), np.float32)
        log_probs, values, rewards, dones = (np.zeros(n, np.float32) for _ in range(4))
        returns: list[float] = []
        completions = 0
        episode_return, discount = 0.0, 1.0
        options = {"task": list(task)}
        observation, _ = env.reset(seed=int(self.np_random.integers(2**31)), options=options)
        for t in range(n):
            features[t] = _flat_features(observation["observation"], self.inner_space)
            subtask[t] = int(observation["subtask"])
            actions[t], log_probs[t], values[t] = agent.act(features[t], subtask[t], self.generator)
            observation, reward, terminated, truncated, info = env.step(actions[t])
            if info.get("subtask_completed"):
                reward += 2.0 * s["shaping_bonus"] - self.env_bonus
                completions += 1
            if truncated and not terminated:
                reward -= s["timeout_penalty"]
            rewards[t] = reward
            dones[t] = float(terminated or truncated)  # a time-out is a failure of the task (the authors')
            episode_return += discount * reward
            discount *= s["gamma"]
            if dones[t]:
                returns.append(episode_return)
                episode_return, discount = 0.0, 1.0
                observation, _ = env.reset(seed=int(self.np_random.integers(2**31)), options=options)
        last_value = 0.0
        if not dones[-1]:
            last_value = agent.act(
                _flat_features(observation["observation"], self.inner_space),
                int(observation["subtask"]),
                self.generator,
            )[2]
        if not returns:  # no episode ended within the batch: the partial one stands in
            returns.append(episode_return)
        advantages = compute_gae(rewards, values, dones, last_value, s["gamma"], s["gae_lambda"]).astype(np.float32)
        rollout = dict(
            features=features,
            subtask=subtask,
            actions=actions,
            log_probs=log_probs,
            values=values,
            advantages=advantages,
        )
        return rollout, returns, completions

    @staticmethod
    def regret(antagonist_returns: Sequence[float], protagonist_returns: Sequence[float]) -> float:
        """Best antagonist episode return minus the mean protagonist episode return."""
        return float(np.max(antagonist_returns) - np.mean(protagonist_returns))

    def _iterate(self) -> tuple[int, dict[str, Any]]:
        s = self.settings
        task = self.fixed_task if self.fixed_task is not None else self.adversary.sample(self.generator)
        protagonist_rollout, protagonist_returns, protagonist_completions = self.collect(self.protagonist, task)
        antagonist_rollout, antagonist_returns, _ = self.collect(self.antagonist, task)
        regret = self.regret(antagonist_returns, protagonist_returns)
        self.protagonist.update(protagonist_rollout, self.np_random)
        self.antagonist.update(antagonist_rollout, self.np_random)
        adversary_loss = None
        if self.fixed_task is None:
            self._pending_tasks.append(tuple(task))
            self._pending_regrets.append(regret)
            if len(self._pending_tasks) >= s["adversary_batch_size"]:
                adversary_loss = self.adversary.update(
                    self._pending_tasks, self._pending_regrets, s["adversary_updates"]
                )
                self._pending_tasks, self._pending_regrets = [], []
        self.iteration += 1
        record = dict(
            iteration=self.iteration,
            task=[self.subtasks[i] for i in task],
            regret=regret,
            protagonist_return=float(np.mean(protagonist_returns)),
            antagonist_best=float(np.max(antagonist_returns)),
            protagonist_episodes=len(protagonist_returns),
            protagonist_completions=protagonist_completions,
            adversary_loss=adversary_loss,
        )
        return 2 * s["n_steps"], record

    def learn(
        self,
        total_timesteps: int,
        callback: Any = None,
        log_interval: int = 1,
        progress_bar: bool = False,
        reset_num_timesteps: bool = True,
    ) -> PAIRED:
        """Run whole iterations (``2 * n_steps`` env steps each) until ``num_timesteps`` reaches ``total_timesteps``."""
        total_timesteps, callback = self._setup_learn(total_timesteps, callback, progress_bar, reset_num_timesteps)
        log_interval = positive_int(log_interval, "log_interval")
        callback.on_training_start(locals(), globals())
        proceed = True
        while proceed and self.num_timesteps < total_timesteps:
            steps, record = self._iterate()
            self.num_timesteps += steps
            record["num_timesteps"] = self.num_timesteps
            self.iteration_log.append(record)
            if self.iteration % log_interval == 0:
                for key in ("regret", "protagonist_return", "antagonist_best", "protagonist_completions"):
                    self.logger.record(f"paired/{key}", record[key])
                self.logger.record("paired/iteration", self.iteration)
                self.logger.dump(step=self.num_timesteps)
            callback.update_locals(locals())
            for _ in range(steps):
                if not callback.on_step():
                    proceed = False
                    break
        callback.on_training_end()
        return self

    # ------------------------------------------------------------------ the options
    def predict(
        self, observation: Mapping[str, Any], state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """The protagonist's actions (clipped into the action box) for Dict observations, batched or single."""
        single = np.ndim(observation["subtask"]) == 0
        subtask = np.atleast_1d(np.asarray(observation["subtask"], dtype=np.int64))
        features = _flat_features(observation["observation"], self.inner_space).reshape(len(subtask), -1)
        if subtask.min() < 0 or subtask.max() >= len(self.subtasks):
            raise ValueError(f"observation['subtask'] must lie in [0, {len(self.subtasks)}), got {subtask.tolist()}")
        with th.no_grad():
            mean, std, _ = self.protagonist.network(th.as_tensor(features), th.as_tensor(subtask))
            action = mean if deterministic else mean + std * th.randn(mean.shape, generator=self.generator)
        action = np.clip(action.numpy(), self.action_space.low.reshape(-1), self.action_space.high.reshape(-1))
        action = action.reshape(len(subtask), *self.action_space.shape).astype(self.action_space.dtype)
        return (action[0] if single else action), None

    # ------------------------------------------------------------------ saving
    def _save_data(self) -> dict[str, Any]:
        settings = {k: v for k, v in self.settings.items()}
        return {
            "algorithm": "PAIRED",
            "env_id": self.env_id,
            "observation_space": self.observation_space,
            "action_space": self.action_space,
            "successors": self.successors.tolist(),
            "subtasks": list(self.subtasks),
            "env_bonus": self.env_bonus,
            "settings": settings,
            "fixed_task": None if self.fixed_task is None else list(self.fixed_task),
            "iteration": self.iteration,
            "pending": [list(map(list, self._pending_tasks)), list(self._pending_regrets)],
            "verbose": self.verbose,
        }

    def _modules(self) -> dict[str, Any]:
        return {
            "protagonist": self.protagonist.network,
            "antagonist": self.antagonist.network,
            "protagonist_optimizer": self.protagonist.optimizer,
            "antagonist_optimizer": self.antagonist.optimizer,
            "adversary": self.adversary,
            "adversary_optimizer": self.adversary.optimizer,
        }

    @classmethod
    def _from_saved(cls, data: dict[str, Any], env: Any) -> PAIRED:
        # Models saved before the option had the authors' log-std head.
        data["settings"] = {"state_dependent_std": True, **data["settings"]}
        model = cls(
            env,
            seed=data["seed"],
            verbose=data["verbose"],
            fixed_task=data["fixed_task"],
            _saved=data,
            **data["settings"],
        )
        if env is not None and (
            model.observation_space != data["observation_space"] or model.action_space != data["action_space"]
        ):
            raise ValueError("env: its spaces differ from the saved model's")
        model.iteration = int(data["iteration"])
        model._pending_tasks = [tuple(t) for t in data["pending"][0]]
        model._pending_regrets = list(data["pending"][1])
        return model

    def __repr__(self) -> str:
        return f"PAIRED(iteration={self.iteration}, num_timesteps={self.num_timesteps})"
