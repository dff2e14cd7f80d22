"""The per-subtask trainer shared by AROSAC, DAGGER and NAIVE (paper, Algorithm 3, line 8).

Each subtask ``sigma`` is trained by its own Stable-Baselines3 ``SAC`` on the subtask MDP
``M_sigma^V`` (:class:`~robust_options.envs.wrappers.SubtaskMDP`). A :class:`SubtaskTrainer` holds
that SAC for the whole run, so its networks, target networks, optimiser state and replay buffer
carry over from one iteration to the next, as Algorithm 3 keeps ``psi, psi_targ, theta`` and one
replay buffer per subtask.

Pieces:

* :class:`SubtaskWeights`: one subtask's actor, critics and target critics as plain numpy arrays,
  in ``torch.nn.Linear`` layout (``weight (out, in)``, ``bias (out,)``). They move between an SB3
  ``SACPolicy`` (:func:`sac_weights`, :func:`load_sac_weights`) and slice ``sigma`` of the stacked
  :class:`~robust_options.algos.rosac.policies.MultiTaskPolicy` (:func:`multitask_weights`,
  :func:`load_multitask_weights`), whose stacked layers hold the same matrices transposed.
* :class:`FrozenValue`: the previous iteration's value estimate
  ``V~(o, k) = min_i Q_targ_i(o, a~; k) - alpha_k log pi_k(a~ | o)``, built from a
  :class:`MultiTaskPolicy` state (actors and target critics only) and the entropy coefficients.
* :class:`SubtaskReplayBuffer`: SB3's replay buffer that also keeps, for each stored completing
  step, the env's plain reward and the candidate observations, so that at the start of an
  iteration the completion rewards of old steps are recomputed with the new frozen value
  (:meth:`SubtaskReplayBuffer.relabel_completions`): the buffer then holds samples of the current
  ``M_sigma^V``, not of the MDPs of earlier iterations.

Determinism: :meth:`SubtaskTrainer.train_iteration` reseeds Python, numpy, torch, the action
space and the env from the iteration's seed before it trains, so what a trainer computes depends
only on its own history and the seeds, not on which process runs it or what else ran there.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.utils import ConstantSchedule, polyak_update
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn
from torch.nn import functional as F

from robust_options._validation import subtask_index
from robust_options.algos.common import _fast
from robust_options.algos.common._fast import fast_path_enabled
from robust_options.algos.common.buffers import FiniteRows, WrittenRowsPickle
from robust_options.algos.common.device import PRECISIONS, check_precision, resolve_precision
from robust_options.algos.common.networks import StackedLinear
from robust_options.algos.common.optim import clear_gradients
from robust_options.algos.rosac.policies import MultiTaskPolicy
from robust_options.envs.core import get_multitask_env
from robust_options.envs.wrappers import SubtaskMDP

__all__ = [
    "FrozenValue",
    "IterationSteps",
    "MixedPrecisionLinear",
    "SubtaskReplayBuffer",
    "SubtaskSAC",
    "SubtaskTrainer",
    "SubtaskWeights",
    "TrainerConfig",
    "load_multitask_weights",
    "load_sac_weights",
    "multitask_weights",
    "sac_weights",
    "value_payload",
]

Layer = tuple[np.ndarray, np.ndarray]


# --------------------------------------------------------------------------------------------
# Each subtask's learner: SB3's SAC, with less work per update and the same numbers.
# --------------------------------------------------------------------------------------------


class MixedPrecisionLinear(nn.Linear):
    """``nn.Linear`` whose product may run in bfloat16: float32 weight, bias, gradients and output.

    ``compute_dtype`` ``None`` (the default) is ``nn.Linear`` exactly; ``torch.bfloat16`` multiplies
    a bfloat16 cast of the input by a bfloat16 cast of the weight, and adds the float32 bias to
    the product brought back to float32. Autograd carries the gradients back through the casts, so
    the weight's gradient (and the optimiser's state) stay float32.
    """

    compute_dtype: th.dtype | None = None

    @classmethod
    def sharing(cls, layer: nn.Linear) -> MixedPrecisionLinear:
        """A ``MixedPrecisionLinear`` holding ``layer``'s own parameters (the optimisers keep them)."""
        mixed = cls(layer.in_features, layer.out_features, bias=layer.bias is not None, device="meta")
        mixed.weight, mixed.bias = layer.weight, layer.bias
        return mixed

    def forward(self, input: th.Tensor) -> th.Tensor:
        dtype = self.compute_dtype
        if dtype is None:
            return F.linear(input, self.weight, self.bias)
        product = F.linear(input.to(dtype), self.weight.to(dtype)).to(input.dtype)
        return product if self.bias is None else product + self.bias


def _first_linear(network: nn.Module) -> tuple[nn.Sequential, int, nn.Linear] | None:
    """The first ``nn.Linear`` of an ``nn.Sequential`` and where it sits: ``(sequential, index, layer)``."""
    if isinstance(network, nn.Sequential):
        for index, layer in enumerate(network):
            if isinstance(layer, nn.Linear):
                return network, index, layer
    return None


class SubtaskSAC(SAC):
    """SB3's ``SAC`` whose updates compute the same numbers, bit for bit, with less work (each subtask's learner).

    :meth:`train` is SB3's ``SAC.train``, called as it is on the plain path
    (:func:`~robust_options.algos.set_fast_path`). On the fast path (the default) it runs
    :meth:`_train`, a copy of SB3's (stable-baselines3 2.x) but for three things that change no
    number (in float32):

    * the critics' parameters do not require gradients while the actor's loss is differentiated.
      SB3 computes the critics' weight gradients there too, and the critic's next ``zero_grad``
      throws them away; on F1/10th they are two products over the 1,083 inputs of the critics'
      first layers;
    * gradients are cleared by :func:`~robust_options.algos.common.optim.clear_gradients`, which sets
      them to ``None`` as ``zero_grad()`` does, without its bookkeeping;
    * the Polyak average is two multi-tensor operations over all target tensors, the per-element
      multiply and add of SB3's ``polyak_update``
      (:func:`~robust_options.algos.common._fast.polyak_mul_add`).

    ``tests/test_arosac.py`` checks that it trains to the same parameters and logs as SB3's ``SAC``,
    and ``tests/test_fast_path.py`` that both paths do.

    Args:
        precision: of the first layers' products while :meth:`train` runs (the ones with the
            observation: F1/10th's 1,081 LiDAR ranges): ``"fp32"`` (default) or ``"bf16"``
            (:class:`MixedPrecisionLinear`; weights, gradients, Adam's state, the other layers,
            losses and targets stay float32). Acting and evaluation are always float32. Resolve
            ``"auto"`` first (:func:`~robust_options.algos.common.device.resolve_precision`).
        random_steps: act uniformly at random for the first this many steps, while training from
            ``learning_starts`` on (``None``: SB3's rule, random until ``learning_starts``). The
            authors' SAC acts at random for its first ``start_steps`` and updates from
            ``update_after`` (keyshor/rosac, ``hybrid_gym/rl/sac/sac.py``); SB3 ties both to one count.
            Every other argument is SB3 ``SAC``'s.
    """

    def __init__(self, *args: Any, precision: str = "fp32", random_steps: int | None = None, **kwargs: Any) -> None:
        self.precision = check_precision(precision, resolved=True)
        self.random_steps = random_steps
        super().__init__(*args, **kwargs)

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1) -> Any:
        """SB3's, acting at random until ``random_steps`` where that is later than ``learning_starts``."""
        return super()._sample_action(max(learning_starts, self.random_steps or 0), action_noise, n_envs)

    def _setup_model(self) -> None:
        super()._setup_model()
        # The first layer of the actor's latent network, of each critic and of each target critic:
        # each replaced by a MixedPrecisionLinear holding the same parameters.
        networks = [self.actor.latent_pi, *self.critic.q_networks, *self.critic_target.q_networks]
        self.first_layers: list[MixedPrecisionLinear] = []
        for found in filter(None, map(_first_linear, networks)):
            sequential, index, layer = found
            if not isinstance(layer, MixedPrecisionLinear):
                layer = sequential[index] = MixedPrecisionLinear.sharing(layer)
            self.first_layers.append(layer)

    def set_precision(self, precision: str) -> None:
        """The first layers' product precision while training: ``"fp32"`` or ``"bf16"``."""
        self.precision = check_precision(precision, resolved=True)

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """``gradient_steps`` updates of the critics, the actor and the entropy coefficient (SB3's order)."""
        dtype = PRECISIONS[self.precision]
        for layer in self.first_layers:
            layer.compute_dtype = None if dtype == th.float32 else dtype
        try:
            if fast_path_enabled():
                self._train(gradient_steps, batch_size)
            else:
                super().train(gradient_steps, batch_size)
        finally:  # acting, the values the robust bonus reads and evaluation stay float32
            for layer in self.first_layers:
                layer.compute_dtype = None

    def _train(self, gradient_steps: int, batch_size: int) -> None:
        """SB3's ``SAC.train`` with less work and the same numbers (the class docstring)."""
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        self._update_learning_rate(optimizers)
        critic_params: list[th.Tensor] = list(self.critic.parameters())
        target_params: list[th.Tensor] = list(self.critic_target.parameters())
        # What the critic's optimiser steps: a features extractor shared with the actor is not in it,
        # and the actor's loss must still reach that one through the critics.
        critic_own = [param for group in self.critic.optimizer.param_groups for param in group["params"]]
        ent_coef_losses: list[float] = []
        ent_coefs: list[float] = []
        actor_losses: list[float] = []
        critic_losses: list[float] = []
        for gradient_step in range(gradient_steps):
            assert self.replay_buffer is not None  # made by _setup_model
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            if self.use_sde:
                self.actor.reset_noise()
            actions_pi, log_prob = self.actor.action_log_prob(replay_data.observations)
            log_prob = log_prob.reshape(-1, 1)

            if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                ent_coef = th.exp(self.log_ent_coef.detach())
                target_entropy = cast(float, self.target_entropy)  # _setup_model resolved "auto"
                ent_coef_loss = -(self.log_ent_coef * (log_prob + target_entropy).detach()).mean()
                ent_coef_losses.append(ent_coef_loss.item())
                clear_gradients(self.ent_coef_optimizer)
                ent_coef_loss.backward()
                self.ent_coef_optimizer.step()
            else:
                ent_coef = self.ent_coef_tensor
            ent_coefs.append(ent_coef.item())

            with th.no_grad():
                next_actions, next_log_prob = self.actor.action_log_prob(replay_data.next_observations)
                next_q_values = th.cat(self.critic_target(replay_data.next_observations, next_actions), dim=1)
                next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
                next_q_values = next_q_values - ent_coef * next_log_prob.reshape(-1, 1)
                target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values

            current_q_values = self.critic(replay_data.observations, replay_data.actions)
            critic_loss = 0.5 * sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
            assert isinstance(critic_loss, th.Tensor)
            critic_losses.append(critic_loss.item())
            clear_gradients(self.critic.optimizer)
            critic_loss.backward()
            self.critic.optimizer.step()

            # The actor's loss flows through the critics to the actions, never into their weights.
            for param in critic_own:
                param.requires_grad_(False)
            try:
                q_values_pi = th.cat(self.critic(replay_data.observations, actions_pi), dim=1)
                min_qf_pi, _ = th.min(q_values_pi, dim=1, keepdim=True)
                actor_loss = (ent_coef * log_prob - min_qf_pi).mean()
                actor_losses.append(actor_loss.item())
                clear_gradients(self.actor.optimizer)
                actor_loss.backward()
                self.actor.optimizer.step()
            finally:
                for param in critic_own:
                    param.requires_grad_(True)

            if gradient_step % self.target_update_interval == 0:
                if not _fast.polyak_mul_add(critic_params, target_params, self.tau):
                    polyak_update(critic_params, target_params, self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", np.mean(ent_coefs))
        self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        if ent_coef_losses:
            self.logger.record("train/ent_coef_loss", np.mean(ent_coef_losses))


# --------------------------------------------------------------------------------------------
# Weights of one subtask, between SB3's SAC policy and the stacked MultiTaskPolicy.
# --------------------------------------------------------------------------------------------


@dataclass
class SubtaskWeights:
    """One subtask's networks as numpy arrays in ``nn.Linear`` layout (``weight (out, in)``, ``bias (out,)``).

    Attributes:
        actor: the latent layers, then ``mu``, then ``log_std``.
        critic: per critic, its layers from input to output.
        critic_target: the target critics, likewise.
    """

    actor: list[Layer]
    critic: list[list[Layer]]
    critic_target: list[list[Layer]]

    def allclose(self, other: SubtaskWeights, atol: float = 0.0) -> bool:
        """Whether every array equals ``other``'s (to ``atol``)."""
        mine, theirs = self._flat(), other._flat()
        return len(mine) == len(theirs) and all(
            a.shape == b.shape and np.allclose(a, b, rtol=0.0, atol=atol) for a, b in zip(mine, theirs)
        )

    def _flat(self) -> list[np.ndarray]:
        critics = [*self.critic, *self.critic_target]
        layers = [*self.actor, *(layer for critic in critics for layer in critic)]
        return [array for layer in layers for array in layer]


def _linears(module: nn.Module) -> list[nn.Linear]:
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


def _sac_actor_layers(policy: Any) -> list[nn.Linear]:
    return [*_linears(policy.actor.latent_pi), policy.actor.mu, policy.actor.log_std]


def sac_weights(policy: Any) -> SubtaskWeights:
    """The actor, critics and target critics of an SB3 ``SACPolicy`` (``MlpPolicy``)."""

    def layers(modules: Iterable[nn.Linear]) -> list[Layer]:
        return [(m.weight.detach().cpu().numpy().copy(), m.bias.detach().cpu().numpy().copy()) for m in modules]

    return SubtaskWeights(
        actor=layers(_sac_actor_layers(policy)),
        critic=[layers(_linears(q)) for q in policy.critic.q_networks],
        critic_target=[layers(_linears(q)) for q in policy.critic_target.q_networks],
    )


def _copy_into_linear(module: nn.Linear, layer: Layer, name: str) -> None:
    weight, bias = layer
    if tuple(module.weight.shape) != np.shape(weight) or tuple(module.bias.shape) != np.shape(bias):
        raise ValueError(
            f"weights: {name} has shape {tuple(module.weight.shape)}/{tuple(module.bias.shape)}, "
            f"got {np.shape(weight)}/{np.shape(bias)} (were the networks built with the same net_arch?)"
        )
    with th.no_grad():
        module.weight.copy_(th.tensor(np.asarray(weight)))
        module.bias.copy_(th.tensor(np.asarray(bias)))


def _check_count(given: Sequence[Any], expected: int, name: str) -> None:
    if len(given) != expected:
        raise ValueError(f"weights: {name} needs {expected} layers or critics, got {len(given)}")


def load_sac_weights(policy: Any, weights: SubtaskWeights) -> None:
    """Copy ``weights`` into an SB3 ``SACPolicy`` in place (its optimisers keep their parameters)."""
    actor_layers = _sac_actor_layers(policy)
    _check_count(weights.actor, len(actor_layers), "actor")
    for i, (module, layer) in enumerate(zip(actor_layers, weights.actor)):
        _copy_into_linear(module, layer, f"actor layer {i}")
    for name, critic in (("critic", policy.critic), ("critic_target", policy.critic_target)):
        given = getattr(weights, name)
        _check_count(given, len(critic.q_networks), name)
        for c, (q_network, layers) in enumerate(zip(critic.q_networks, given)):
            modules = _linears(q_network)
            _check_count(layers, len(modules), f"{name}[{c}]")
            for i, (module, layer) in enumerate(zip(modules, layers)):
                _copy_into_linear(module, layer, f"{name}[{c}] layer {i}")


def _stacked(module: nn.Module) -> list[StackedLinear]:
    return [m for m in module.modules() if isinstance(m, StackedLinear)]


def _multitask_actor_layers(policy: MultiTaskPolicy) -> list[StackedLinear]:
    return [*_stacked(policy.actor.latent), policy.actor.mu, policy.actor.log_std]


def _critic_layers(policy: MultiTaskPolicy, name: str) -> list[StackedLinear]:
    return _stacked(getattr(policy, name).q_networks)


def _check_subtask(policy: MultiTaskPolicy, subtask: int) -> int:
    return subtask_index(subtask, "subtask", policy.num_subtasks)


def multitask_weights(policy: MultiTaskPolicy, subtask: int) -> SubtaskWeights:
    """Slice ``subtask`` of a :class:`MultiTaskPolicy`, in ``nn.Linear`` layout."""
    k = _check_subtask(policy, subtask)
    num = policy.num_subtasks

    def layer(module: StackedLinear, stack: int) -> Layer:
        return (
            module.weight[stack].detach().cpu().numpy().T.copy(),
            module.bias[stack, 0].detach().cpu().numpy().copy(),
        )

    def critics(name: str) -> list[list[Layer]]:
        layers = _critic_layers(policy, name)
        # Critic i of subtask k is stack i * K + k (MultiTaskCritic's layout).
        return [[layer(m, i * num + k) for m in layers] for i in range(policy.n_critics)]

    return SubtaskWeights(
        actor=[layer(m, k) for m in _multitask_actor_layers(policy)],
        critic=critics("critic"),
        critic_target=critics("critic_target"),
    )


def load_multitask_weights(policy: MultiTaskPolicy, subtask: int, weights: SubtaskWeights) -> None:
    """Copy one subtask's ``weights`` into slice ``subtask`` of a :class:`MultiTaskPolicy` in place."""
    k = _check_subtask(policy, subtask)
    num = policy.num_subtasks

    def put(module: StackedLinear, stack: int, layer: Layer, name: str) -> None:
        weight, bias = layer
        expected = (module.out_features, module.in_features)
        if np.shape(weight) != expected or np.shape(bias) != (module.out_features,):
            raise ValueError(
                f"weights: {name} must have shape {expected}/({module.out_features},), got "
                f"{np.shape(weight)}/{np.shape(bias)} (were the networks built with the same net_arch?)"
            )
        with th.no_grad():
            # th.tensor copies: arrays that arrive from Ray are read-only views.
            module.weight[stack].copy_(th.tensor(np.asarray(weight).T))
            module.bias[stack, 0].copy_(th.tensor(np.asarray(bias)))

    actor_layers = _multitask_actor_layers(policy)
    _check_count(weights.actor, len(actor_layers), "actor")
    for i, (module, layer) in enumerate(zip(actor_layers, weights.actor)):
        put(module, k, layer, f"actor layer {i}")
    for name in ("critic", "critic_target"):
        given = getattr(weights, name)
        _check_count(given, policy.n_critics, name)
        modules = _critic_layers(policy, name)
        for c, layers in enumerate(given):
            _check_count(layers, len(modules), f"{name}[{c}]")
            for i, (module, layer) in enumerate(zip(modules, layers)):
                put(module, c * num + k, layer, f"{name}[{c}] layer {i}")


# --------------------------------------------------------------------------------------------
# The frozen value estimate of the previous iteration.
# --------------------------------------------------------------------------------------------

_VALUE_PREFIXES = ("actor.", "critic_target.")


def value_payload(policy: MultiTaskPolicy, ent_coef: Sequence[float] | np.ndarray) -> dict[str, Any]:
    """What a worker needs to rebuild V~: the actors' and target critics' arrays, and alpha per subtask."""
    state = {
        k: v.detach().cpu().numpy().copy() for k, v in policy.state_dict().items() if k.startswith(_VALUE_PREFIXES)
    }
    ent = np.asarray(ent_coef, dtype=np.float32).reshape(-1)
    if ent.shape != (policy.num_subtasks,):
        raise ValueError(f"ent_coef must hold one coefficient per subtask ({policy.num_subtasks}), got {ent.shape}")
    return {"state": state, "ent_coef": ent}


@dataclass(frozen=True)
class PolicySpec:
    """How to build a :class:`MultiTaskPolicy` (spaces and network shape), picklable and small."""

    observation_space: spaces.Dict
    action_space: spaces.Box
    net_arch: Any
    activation_fn: type[nn.Module] = nn.ReLU
    n_critics: int = 2

    def build(self) -> MultiTaskPolicy:
        """A fresh policy of this shape on the CPU."""
        return MultiTaskPolicy(
            self.observation_space,
            self.action_space,
            lambda _: 0.0,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            n_critics=self.n_critics,
        )


class FrozenValue:
    """The previous iteration's V~ (actors and target critics of every subtask), for the robust bonus.

    Args:
        spec: the policy's shape.
        payload: :func:`value_payload` of the policy, or ``None`` to fill in later with :meth:`load`.
    """

    def __init__(self, spec: PolicySpec, payload: Mapping[str, Any] | None = None) -> None:
        self.policy = spec.build()
        self.policy.set_training_mode(False)
        self.ent_coef = th.zeros(self.policy.num_subtasks)
        if payload is not None:
            self.load(payload)

    def load(self, payload: Mapping[str, Any]) -> None:
        """Install new frozen values (a :func:`value_payload`)."""
        state = {k: th.tensor(np.asarray(v)) for k, v in payload["state"].items()}
        missing = [k for k in self.policy.state_dict() if k.startswith(_VALUE_PREFIXES) and k not in state]
        if missing:
            raise ValueError(f"payload: the value estimate lacks {missing[:3]}...")
        self.policy.load_state_dict(state, strict=False)
        self.ent_coef = th.tensor(np.asarray(payload["ent_coef"], dtype=np.float32))

    def candidate_values(self, candidate_observations: np.ndarray, generator: th.Generator) -> np.ndarray:
        """``(K,)``: V~(s''_k, k) for the post-jump observation of each candidate next subtask k."""
        return self.policy.candidate_values(candidate_observations, self.ent_coef, generator=generator)

    def batch_candidate_values(self, candidate_observations: np.ndarray, generator: th.Generator) -> np.ndarray:
        """``(M, K)``: the same for ``M`` completions at once (candidates ``(M, K, *obs_shape)``)."""
        return self.policy.batch_candidate_values(candidate_observations, self.ent_coef, generator=generator)


# --------------------------------------------------------------------------------------------
# The replay buffer that can recompute completion rewards.
# --------------------------------------------------------------------------------------------


class SubtaskReplayBuffer(FiniteRows, WrittenRowsPickle, ReplayBuffer):
    """SB3's ``ReplayBuffer`` that remembers each stored completion's plain reward and candidates.

    With ``store_completions`` (AROSAC), :meth:`relabel_completions` recomputes the reward of every
    stored completing step as ``plain reward + gamma * min over allowed V(candidates)`` for a new
    value estimate. Entries overwritten by the circular buffer are forgotten with them.
    """

    def __init__(self, *args: Any, store_completions: bool = False, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if self.n_envs != 1:
            raise ValueError(f"n_envs: SubtaskReplayBuffer serves one env, got {self.n_envs}")
        self.store_completions = bool(store_completions)
        self.completions: dict[int, tuple[float, np.ndarray, np.ndarray]] = {}

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        """Store a step (SB3's ``add``), remembering a completion's plain reward and candidates."""
        self.completions.pop(self.pos, None)
        info = infos[0] if infos else {}
        if self.store_completions and info.get("subtask_completed") and "plain_reward" in info:
            self.completions[self.pos] = (
                float(info["plain_reward"]),
                np.asarray(info["candidate_observations"]).copy(),
                np.asarray(info["allowed_next_subtasks"], dtype=bool).copy(),
            )
        super().add(obs, next_obs, action, reward, done, infos)

    def relabel_completions(self, value: FrozenValue, gamma: float, generator: th.Generator) -> int:
        """Recompute the stored completion rewards with ``value``; return how many were rewritten."""
        if not self.completions:
            return 0
        positions = np.fromiter(sorted(self.completions), dtype=np.int64)
        plain = np.array([self.completions[p][0] for p in positions])
        candidates = np.stack([self.completions[p][1] for p in positions])
        allowed = np.stack([self.completions[p][2] for p in positions])
        values = np.where(allowed, value.batch_candidate_values(candidates, generator), np.inf).min(axis=1)
        self.rewards[positions, 0] = (plain + gamma * values).astype(np.float32)
        return len(positions)


# --------------------------------------------------------------------------------------------
# The trainer.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainerConfig:
    """Settings of every subtask's SAC and subtask MDP (the same for all subtasks).

    Attributes:
        bonus: ``"robust"`` (AROSAC) or ``"plain"`` (DAGGER, NAIVE).
        start: ``"env"`` (D mixed with the env's start distribution) or ``"naive"``.
        mix: probability that a reset draws from D.
        learning_rate: SB3 ``SAC``'s, as are ``batch_size``, ``ent_coef``, ``buffer_size``,
            ``learning_starts``, ``tau``, ``gamma``, ``train_freq``, ``gradient_steps`` and
            ``target_entropy``.
        net_arch: the networks' hidden sizes, as the MultiTaskPolicy's (so are ``activation_fn``
            and ``n_critics``).
        optimizer_class: each SAC's optimiser and ``optimizer_kwargs`` its arguments (SB3's
            ``policy_kwargs``; ``None``: Adam).
        relabel_completions: recompute stored completion rewards with each new frozen value.
        env_completion_bonus: keep the env's completion bonus B in the rewards (``False``: B = 0
            in the subtask MDPs, as the authors' DAGGER and NAIVE).
        random_steps: each SAC acts at random for its first this many steps (``None``:
            ``learning_starts``; :class:`SubtaskSAC`).
        precision: of the SACs' first layers while training, as asked (``"auto"``, ``"fp32"`` or
            ``"bf16"``); each :class:`SubtaskTrainer` resolves it on the CPU it trains on
            (:func:`~robust_options.algos.common.device.resolve_precision`).
    """

    bonus: str
    start: str
    mix: float
    learning_rate: float
    batch_size: int
    ent_coef: float | str
    buffer_size: int
    learning_starts: int
    tau: float
    gamma: float
    train_freq: int | tuple[int, str]
    gradient_steps: int
    target_entropy: float | str
    net_arch: Any
    activation_fn: type[nn.Module] = nn.ReLU
    n_critics: int = 2
    relabel_completions: bool = True
    optimizer_class: type[th.optim.Optimizer] | None = None
    optimizer_kwargs: dict[str, Any] | None = None
    env_completion_bonus: bool = True
    precision: str = "fp32"
    random_steps: int | None = None

    @staticmethod
    def network_fields(policy_kwargs: Mapping[str, Any]) -> dict[str, Any]:
        """The network fields (``net_arch`` ... ``optimizer_kwargs``) from SB3's ``policy_kwargs``, their one source.

        ``policy_kwargs`` needs ``net_arch``; the others default as SB3's and :class:`MultiTaskPolicy`'s do.
        """
        return {
            "net_arch": policy_kwargs["net_arch"],
            "activation_fn": policy_kwargs.get("activation_fn", nn.ReLU),
            "n_critics": policy_kwargs.get("n_critics", 2),
            "optimizer_class": policy_kwargs.get("optimizer_class"),
            "optimizer_kwargs": policy_kwargs.get("optimizer_kwargs"),
        }

    def sac_policy_kwargs(self) -> dict[str, Any]:
        """The ``policy_kwargs`` of every subtask's SB3 ``SAC`` (no optimiser entries when left to SB3's Adam)."""
        return {
            "net_arch": self.net_arch,
            "activation_fn": self.activation_fn,
            "n_critics": self.n_critics,
            **({"optimizer_class": self.optimizer_class} if self.optimizer_class is not None else {}),
            **({"optimizer_kwargs": self.optimizer_kwargs} if self.optimizer_kwargs is not None else {}),
        }

    def policy_spec(self, observation_space: spaces.Dict, action_space: spaces.Box) -> PolicySpec:
        """The shape of the :class:`MultiTaskPolicy` these SACs are slices of (for the frozen value)."""
        return PolicySpec(
            observation_space,
            action_space,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            n_critics=self.n_critics,
        )


@dataclass
class IterationSteps:
    """One subtask's env steps of an iteration, in order, as SB3 callbacks see steps (``callback.locals``).

    Attributes:
        new_observations: ``(steps, *obs_shape)`` the observation after each step (the final one at an episode end).
        rewards: ``(steps,)`` the subtask MDP's reward of each step.
        dones: ``(steps,)`` whether the step ended its episode (completion, crash or time limit).
        truncated: ``(steps,)`` whether that end was a time limit.
    """

    new_observations: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    truncated: np.ndarray


@dataclass
class TrainResult:
    """What one subtask's training in one iteration sends back: weights, alpha, counts, wall and CPU time."""

    subtask: int
    weights: SubtaskWeights
    ent_coef: float
    steps: int
    statistics: dict[str, float] = field(default_factory=dict)
    relabelled: int = 0
    wall_time_s: float = 0.0
    cpu_time_s: float = 0.0
    training_state: dict[str, Any] | None = None
    transitions: IterationSteps | None = None


# The SB3 SAC counters that persist across iterations (what a resumed trainer takes back).
_COUNTERS = ("num_timesteps", "_n_updates", "_episode_num")


class SubtaskTrainer:
    """One subtask's SAC on its subtask MDP, kept for the whole run (networks, optimisers, buffer).

    Args:
        env_factory: builds the multi-task env (called once).
        subtask: the subtask index.
        config: the shared settings.
        weights: the initial networks (slice ``subtask`` of the main policy).
        value: the :class:`FrozenValue` the robust bonus reads (shared by a worker's trainers).
        seed: seeds the SAC's construction (its random initial networks are then overwritten).
        ent_coef: the entropy coefficient to resume from (a tuned one, ``ent_coef="auto"``); ``None``: SAC's start.
        training_state: a :meth:`training_state` to resume from (the optimisers' states, the step counters).
    """

    def __init__(
        self,
        env_factory: Callable[[], gym.Env],
        subtask: int,
        config: TrainerConfig,
        weights: SubtaskWeights,
        value: FrozenValue | None,
        seed: int,
        ent_coef: float | None = None,
        training_state: Mapping[str, Any] | None = None,
    ) -> None:
        self.subtask = int(subtask)
        self.config = config
        robust = config.bonus == "robust"
        if robust and value is None:
            raise ValueError("value: the robust bonus needs a FrozenValue")
        self.value = value
        env = env_factory()
        if not config.env_completion_bonus:
            get_multitask_env(env).completion_bonus = 0.0
        self.mdp = SubtaskMDP(
            env, self.subtask, bonus=config.bonus, mix=config.mix, start=config.start, gamma=config.gamma
        )
        if robust:
            self.mdp.set_value(value)
        vec_env = DummyVecEnv([lambda: Monitor(self.mdp)])
        self.model = SubtaskSAC(
            "MlpPolicy",
            vec_env,
            learning_rate=config.learning_rate,
            buffer_size=config.buffer_size,
            learning_starts=config.learning_starts,
            batch_size=config.batch_size,
            tau=config.tau,
            gamma=config.gamma,
            train_freq=config.train_freq,
            gradient_steps=config.gradient_steps,
            ent_coef=config.ent_coef,
            target_entropy=config.target_entropy,
            replay_buffer_class=SubtaskReplayBuffer,
            replay_buffer_kwargs={"store_completions": robust and config.relabel_completions},
            policy_kwargs=config.sac_policy_kwargs(),
            seed=int(seed),
            device="cpu",
            verbose=0,
            precision=resolve_precision(config.precision, "cpu", get_flattened_obs_dim(self.mdp.observation_space)),
            random_steps=config.random_steps,
        )
        load_sac_weights(self.model.policy, weights)
        self._resume(ent_coef, training_state)
        # A logger of its own, writing nowhere: left to SB3, every learn() call (one per iteration)
        # would configure a fresh logger and create an empty SB3-<date> folder in the temp dir.
        self.model.set_logger(Logger(folder=None, output_formats=[]))

    def _resume(self, ent_coef: float | None, training_state: Mapping[str, Any] | None) -> None:
        """Continue from a saved run: the tuned entropy coefficient and the optimisers' states."""
        model = self.model
        if ent_coef is not None:
            self.set_ent_coef(ent_coef)
        if not training_state:
            return
        model.actor.optimizer.load_state_dict(training_state["actor"])
        model.critic.optimizer.load_state_dict(training_state["critic"])
        if model.ent_coef_optimizer is not None and training_state.get("ent_coef") is not None:
            model.ent_coef_optimizer.load_state_dict(training_state["ent_coef"])
        # learning_starts and train_freq count the SAC's own steps across iterations: a rebuilt SAC
        # at 0 would act at random and not train for learning_starts more steps.
        for name in _COUNTERS:
            if name in training_state:
                setattr(model, name, int(training_state[name]))

    def set_ent_coef(self, ent_coef: float) -> None:
        """Set the SAC's entropy coefficient (the start of a tuned one, or a fixed one)."""
        model = self.model
        if model.log_ent_coef is not None:
            with th.no_grad():
                model.log_ent_coef.fill_(float(np.log(ent_coef)))
        else:
            model.ent_coef_tensor = th.tensor(float(ent_coef), device=model.device)

    def training_state(self) -> dict[str, Any]:
        """The optimisers' states (actor, critic, entropy coefficient) and the SAC's step counters, to resume from."""
        model = self.model
        return {
            "actor": model.actor.optimizer.state_dict(),
            "critic": model.critic.optimizer.state_dict(),
            "ent_coef": None if model.ent_coef_optimizer is None else model.ent_coef_optimizer.state_dict(),
            **{name: int(getattr(model, name)) for name in _COUNTERS},
        }

    def _iteration_steps(self, steps: int) -> IterationSteps:
        """The last ``steps`` stored transitions (this iteration's), in the order they happened."""
        buffer = self.model.replay_buffer
        assert buffer is not None
        rows = (buffer.pos - steps + np.arange(steps)) % buffer.buffer_size
        return IterationSteps(
            new_observations=buffer.next_observations[rows, 0].copy(),
            rewards=buffer.rewards[rows, 0].copy(),
            dones=buffer.dones[rows, 0].astype(bool),
            truncated=buffer.timeouts[rows, 0].astype(bool),
        )

    def ent_coef_value(self) -> float:
        """The SAC's current entropy coefficient alpha."""
        if self.model.log_ent_coef is not None:
            return float(self.model.log_ent_coef.detach().exp().item())
        return float(self.model.ent_coef_tensor.item())

    def _start_fresh_episodes(self) -> None:
        """Make the next ``learn`` call reset the env instead of continuing the episode in flight.

        SB3's ``_setup_learn`` resets the env only when ``reset_num_timesteps`` is true or
        ``_last_obs`` is ``None``. ``reset_num_timesteps=True`` would also restart ``num_timesteps``,
        which ``learning_starts`` and ``train_freq`` count across iterations, so the trainer clears
        ``_last_obs``, the one SB3 attribute that decides the reset, here and nowhere else.
        """
        self.model._last_obs = None

    def train_iteration(
        self,
        steps: int,
        seed: int,
        new_initial_states: Iterable[Any] = (),
        learning_rate: float | None = None,
        ent_coef: float | None = None,
    ) -> TrainResult:
        """Grow D, relabel old completions with the current frozen value, then run ``steps`` SAC steps.

        ``learning_rate`` (``None``: the config's) holds for the whole iteration: AROSAC samples
        its schedule once per iteration. ``ent_coef`` (``None``: unchanged) sets a fixed entropy
        coefficient for this iteration on (AROSAC's ``ent_coef_decay``).
        """
        started, cpu_started = time.perf_counter(), time.process_time()
        if ent_coef is not None:
            self.set_ent_coef(ent_coef)
        if learning_rate is not None:
            self.model.learning_rate = float(learning_rate)
            self.model.lr_schedule = ConstantSchedule(float(learning_rate))
        new_initial_states = list(new_initial_states)
        if new_initial_states:
            self.mdp.add_initial_states(new_initial_states)
        relabelled = 0
        if self.config.bonus == "robust" and self.config.relabel_completions:
            buffer: SubtaskReplayBuffer = self.model.replay_buffer  # type: ignore[assignment]
            assert self.value is not None  # __init__ refuses the robust bonus without one
            relabelled = buffer.relabel_completions(self.value, self.config.gamma, th.Generator().manual_seed(seed))
        # Every iteration is a function of (history, seed): reseed everything, and start fresh
        # episodes (the frozen value changed, so an episode in flight belongs to the old MDP).
        self.model.set_random_seed(seed)
        self._start_fresh_episodes()
        self.mdp.reset_statistics()
        before = self.model.num_timesteps
        self.model.learn(steps, reset_num_timesteps=False)
        taken = int(self.model.num_timesteps - before)
        return TrainResult(
            subtask=self.subtask,
            weights=sac_weights(self.model.policy),
            ent_coef=self.ent_coef_value(),
            steps=taken,
            statistics=self.mdp.reset_statistics(),
            relabelled=relabelled,
            wall_time_s=time.perf_counter() - started,
            cpu_time_s=time.process_time() - cpu_started,
            training_state=self.training_state(),
            transitions=self._iteration_steps(taken),
        )

    def close(self) -> None:
        """Close the env."""
        assert self.model.env is not None  # the SAC was built on this trainer's env
        self.model.env.close()
