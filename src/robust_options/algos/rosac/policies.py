"""``MultiTaskPolicy``: one squashed-Gaussian actor and twin critics per subtask, evaluated batched.

The weights of the K subtasks' networks are stacked along a leading axis and evaluated with one
``baddbmm`` per layer, never a Python loop over subtasks or samples. Two layouts are used:

* **stacked**: inputs ``(K, N, d)``, row block ``k`` evaluated by subtask ``k``'s network; the
  training batches (``batch_size`` rows per subtask) and the candidate next subtasks of the ROSAC
  target are laid out this way;
* **routed**: inputs ``(N, d)`` with a subtask index per row (``predict``); every subtask's network
  is evaluated on all rows and the right one is picked, which for the few rows of acting is cheaper
  than gathering weights.

Throughput (measured in ``benchmarks/bench_throughput.py``; docs/rosac.md has the table):

* the critics' first layer is split into its observation and action parts,
  ``[s, a] W + b = s W_s + a W_a + b``: on the fast path (:mod:`~robust_options.algos.common._fast`)
  the K observation blocks are multiplied by the weights in place (no ``n_critics``-fold copy of
  the inputs, which the plain path makes), and the actor's loss, which needs the
  gradient with respect to the action only, never back-propagates through the (1,081-wide)
  observation part. Up to ``MultiTaskCritic.narrow_features`` observation features (Rooms' 2)
  the critics multiply ``[s, a]``, copied per critic, in one product instead: there the copy is
  cheap and the split's extra calls are the cost;
* **precision**: while training, the first layers (the wide ones, where the arithmetic is) may
  multiply in bfloat16 (:meth:`MultiTaskPolicy.set_precision`); weights, gradients, optimiser
  state and every other layer stay float32, and acting is always float32.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_flattened_obs_dim, preprocess_obs
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from robust_options._validation import (
    boolean,
    finite_real,
    layer_sizes,
    non_negative,
    positive,
    positive_int,
    probability,
)
from robust_options.algos.common import _fast
from robust_options.algos.common._fast import fast_path_enabled
from robust_options.algos.common.device import PRECISIONS, check_precision
from robust_options.algos.common.networks import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    StackedLinear,
    StackedMLP,
    gaussian_sample,
    standard_normal,
    wide_linear,
)

__all__ = ["MultiTaskActor", "MultiTaskCritic", "MultiTaskPolicy", "ObservationNormalizer", "check_multitask_spaces"]


_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


class ObservationNormalizer(nn.Module):
    """Running mean and variance of the inner observations' features, and the normalisation they give.

    ``forward`` maps features ``x`` to ``clip((x - mean) / sqrt(var + epsilon), -clip, clip)``, as SB3's
    ``VecNormalize`` does to observations; :meth:`update` folds a batch into the statistics (the
    parallel-variance formula of SB3's ``RunningMeanStd``, in float64). Living in the policy, the
    statistics reach every place that evaluates it on raw observations (acting, the critic target,
    the post-jump candidates, the exploration adversary, evaluation and its copies in subprocesses)
    and are saved in the model's zip with the weights.
    """

    mean: th.Tensor
    var: th.Tensor
    count: th.Tensor
    shift: th.Tensor
    scale: th.Tensor

    def __init__(self, features_dim: int, clip: float = 10.0, epsilon: float = 1e-8) -> None:
        super().__init__()
        self.features_dim = positive_int(features_dim, "features_dim")
        self.clip = positive(clip, "clip")
        self.epsilon = positive(epsilon, "epsilon")
        self.register_buffer("mean", th.zeros(self.features_dim, dtype=th.float64))
        self.register_buffer("var", th.ones(self.features_dim, dtype=th.float64))
        self.register_buffer("count", th.tensor(1e-4, dtype=th.float64))  # RunningMeanStd's prior weight
        # float32 copies for forward, recomputed on update and load rather than on every call
        self.register_buffer("shift", th.zeros(self.features_dim), persistent=False)
        self.register_buffer("scale", th.ones(self.features_dim), persistent=False)
        self.register_load_state_dict_post_hook(lambda module, _keys: module._refresh())
        self._refresh()

    def _refresh(self) -> None:
        self.shift.copy_(self.mean)
        self.scale.copy_(th.rsqrt(self.var + self.epsilon))

    @th.no_grad()
    def update(self, features: th.Tensor | np.ndarray) -> None:
        """Fold a batch of features (``(N, d)``, or ``N`` observations of ``d`` numbers each) into the statistics."""
        batch = th.as_tensor(features).detach().reshape(-1, self.features_dim).to(self.mean.device, th.float64)
        if batch.shape[0] == 0:
            return
        batch_mean = batch.mean(dim=0)
        batch_var = batch.var(dim=0, unbiased=False)
        batch_count = batch.shape[0]
        delta = batch_mean - self.mean
        total = self.count + batch_count
        self.mean += delta * batch_count / total
        m2 = self.var * self.count + batch_var * batch_count + delta.square() * self.count * batch_count / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)
        self._refresh()

    def forward(self, features: th.Tensor) -> th.Tensor:
        """The normalised, clipped features."""
        return ((features - self.shift) * self.scale).clamp(-self.clip, self.clip)

    def extra_repr(self) -> str:
        return f"features_dim={self.features_dim}, clip={self.clip}, epsilon={self.epsilon}"


class MultiTaskActor(BasePolicy):
    """One squashed-Gaussian policy per subtask (SAC's actor, stacked over K subtasks).

    An SB3 ``BasePolicy`` like SAC's ``Actor``: ``predict``, ``save`` and ``load`` work on it alone
    (``model.actor.predict(obs)`` equals ``model.predict(obs)``; ``model.actor.save(path)``).

    Args:
        observation_space: ``Dict(observation=<Box or Discrete>, subtask=Discrete(K))``.
        action_space: a ``Box``.
        net_arch: the hidden layer sizes.
        activation_fn: activation between layers.
        normalize_observations: normalise the (Box) inner observations by their running mean and
            variance (:class:`ObservationNormalizer`, ``observation_normalizer``) before any layer.
        log_std_min: the floor of the pre-squash log standard deviation (SB3's -20 by default; a
            higher floor keeps every option sampling some noise, e.g. -2: a standard deviation of 0.14).
    """

    observation_normalizer: ObservationNormalizer | None

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_observations: bool = False,
        log_std_min: float = LOG_STD_MIN,
    ) -> None:
        check_multitask_spaces(observation_space, action_space)
        super().__init__(observation_space, action_space, squash_output=True, normalize_images=False)
        self.log_std_min = finite_real(log_std_min, "log_std_min")
        if not LOG_STD_MIN <= self.log_std_min < LOG_STD_MAX:
            raise ValueError(f"log_std_min must lie in [{LOG_STD_MIN}, {LOG_STD_MAX}), got {log_std_min!r}")
        self.net_arch = [int(size) for size in net_arch]
        self.activation_fn = activation_fn
        self.num_subtasks = int(cast(spaces.Discrete, observation_space["subtask"]).n)
        self.inner_space = observation_space["observation"]
        self.features_dim = get_flattened_obs_dim(self.inner_space)
        self.normalize_observations = boolean(normalize_observations, "normalize_observations")
        if self.normalize_observations and not isinstance(self.inner_space, spaces.Box):
            raise ValueError(
                "normalize_observations: only Box inner observations are normalised, got "
                f"{type(self.inner_space).__name__} (its one-hot features need none)"
            )
        self.observation_normalizer = ObservationNormalizer(self.features_dim) if self.normalize_observations else None
        action_dim = int(np.prod(action_space.shape))
        self.latent = StackedMLP(self.num_subtasks, self.features_dim, self.net_arch, None, activation_fn)
        width = self.latent.out_features
        self.mu = StackedLinear(self.num_subtasks, width, action_dim)
        self.log_std = StackedLinear(self.num_subtasks, width, action_dim)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.pop("normalize_images", None)  # fixed to False: inner observations are not images
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            normalize_observations=self.normalize_observations,
            log_std_min=self.log_std_min,
        )
        return data

    def features(self, observation: th.Tensor) -> th.Tensor:
        """Float features ``(..., d)`` from raw inner observations (Discrete ones one-hot encoded; normalised
        with ``normalize_observations``)."""
        # A flattenable inner space (Box, Discrete, ...): it has a shape and preprocesses to one tensor.
        inner_shape = cast("tuple[int, ...]", self.inner_space.shape)
        lead = observation.shape[: observation.dim() - len(inner_shape)]
        flat = observation.reshape(-1, *inner_shape)
        features = cast(th.Tensor, preprocess_obs(flat, self.inner_space, normalize_images=False))
        features = features.float().reshape(-1, self.features_dim)
        if self.observation_normalizer is not None:
            features = self.observation_normalizer(features)
        return features.reshape(*lead, self.features_dim)

    def route(self, observation: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """Stacked features ``(K, N, d)`` of a batch of Dict observations and their subtask indices ``(N,)``."""
        observation = cast("dict[str, th.Tensor]", observation)  # a Dict observation space
        features = self.features(observation["observation"])
        subtask = observation["subtask"].reshape(-1).long()
        if subtask.numel() and (subtask.min() < 0 or subtask.max() >= self.num_subtasks):
            raise ValueError(f"observation['subtask'] must lie in [0, {self.num_subtasks}), got {subtask.tolist()}")
        return self.stack(features), subtask

    def stack(self, features: th.Tensor) -> th.Tensor:
        """``(N, d)`` features as the ``(K, N, d)`` input of the K stacked networks (a view, no copy)."""
        return features.unsqueeze(0).expand(self.num_subtasks, *features.shape)

    def distribution(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and clamped log standard deviation of the pre-squash Gaussians, ``(K, N, A)`` each."""
        return self._heads(self.latent(features))

    def _heads(self, latent: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.mu(latent), self.log_std(latent).clamp(self.log_std_min, LOG_STD_MAX)

    def action_log_prob(
        self, features: th.Tensor, generator: th.Generator | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """A reparametrised sample in ``[-1, 1]`` and its log-probability: ``(K, N, A)``, ``(K, N)``."""
        mean, log_std = self.distribution(features)
        noise, gaussian = gaussian_sample(mean, log_std, generator)
        log_prob = (-0.5 * noise.pow(2) - log_std - _LOG_SQRT_2PI).sum(-1)
        # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), stable for large |u|.
        log_prob = log_prob - (2.0 * (math.log(2.0) - gaussian - nn.functional.softplus(-2.0 * gaussian))).sum(-1)
        return th.tanh(gaussian), log_prob

    def forward(self, features: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """Actions in ``[-1, 1]``, ``(K, N, A)``: the squashed mean, or a sample."""
        latent = self.latent(features)
        if deterministic:
            return th.tanh(self.mu(latent))
        # The sample of action_log_prob (the same draw) without its log-probability, which acting
        # does not use: on Rooms' small networks every operation counts.
        return th.tanh(gaussian_sample(*self._heads(latent))[1])

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        stacked, subtask = self.route(observation)
        actions = self(stacked, deterministic=deterministic)  # (K, N, A)
        return actions[subtask, th.arange(len(subtask), device=actions.device)]


class MultiTaskCritic(nn.Module):
    """``n_critics`` Q-networks per subtask, all ``n_critics * K`` evaluated in one stacked MLP.

    Stack ``c * K + k`` is critic ``c`` of subtask ``k``; ``layer_norm`` as :class:`StackedMLP`'s.
    """

    optimizer: th.optim.Optimizer  # set by MultiTaskPolicy
    #: Up to this many observation features the first layer multiplies ``[s, a]``, copied per
    #: critic, in one product instead of the split (``benchmarks/investigations/bench_critic_widths.py``:
    #: on Rooms' 2 features the split's extra calls cost more than the copy; it pays on wide inputs).
    narrow_features: int = 64

    def __init__(
        self,
        num_subtasks: int,
        features_dim: int,
        action_dim: int,
        hidden: list[int],
        activation_fn: type[nn.Module],
        n_critics: int = 2,
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        self.num_subtasks, self.n_critics = num_subtasks, n_critics
        self.q_networks = StackedMLP(
            n_critics * num_subtasks, features_dim + action_dim, hidden, 1, activation_fn, layer_norm=layer_norm
        )

    def forward(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """Q-values ``(n_critics, K, N)`` for stacked ``features (K, N, d)`` and ``actions (K, N, A)``.

        The first layer is ``features W_s + actions W_a + b`` (see the module docstring): the
        features are multiplied by each critic's ``W_s`` where they lie, and where neither the
        features nor the weights need a gradient (the actor's loss) nothing flows back through it.
        """
        k, n, d = features.shape
        first: StackedLinear = self.q_networks.first_layer()  # type: ignore[assignment]
        if d <= self.narrow_features and first.compute_dtype is None:
            # A narrow observation (Rooms' 2 coordinates): copying [s, a] per critic is cheap, and one
            # product over it costs fewer calls than the split's (the cost on small networks).
            x = th.cat([features, actions], dim=-1)
            x = x.unsqueeze(0).expand(self.n_critics, k, n, x.shape[-1]).reshape(self.n_critics * k, n, -1)
            return self.q_networks(x).view(self.n_critics, k, n)
        hidden = wide_linear(first, features, actions, repeats=self.n_critics)
        return self.q_networks(hidden, start=1).view(self.n_critics, k, n)


def _parse_net_arch(net_arch: list[int] | dict[str, list[int]] | None) -> tuple[list[int], list[int]]:
    if net_arch is None:
        return [256, 256], [256, 256]
    if isinstance(net_arch, dict):
        unknown = set(net_arch) - {"pi", "qf"}
        if unknown or not {"pi", "qf"} <= set(net_arch):
            raise ValueError(f"net_arch as a dict needs exactly the keys 'pi' and 'qf', got {sorted(net_arch)}")
        pi, qf = list(net_arch["pi"]), list(net_arch["qf"])
    else:
        pi = qf = list(net_arch)
    return layer_sizes(pi, "net_arch['pi']"), layer_sizes(qf, "net_arch['qf']")


class MultiTaskPolicy(BasePolicy):
    """SB3 policy of ROSAC: per-subtask actors and twin critics (and target critics), routed by ``obs["subtask"]``.

    Args:
        observation_space: ``Dict(observation=<Box or Discrete>, subtask=Discrete(K))``.
        action_space: a ``Box``.
        lr_schedule: SB3 learning-rate schedule.
        net_arch: hidden sizes shared by actor and critics (``[64, 64]``), or ``dict(pi=[...], qf=[...])``.
        activation_fn: activation between layers (SAC's default ``ReLU``).
        n_critics: critics per subtask (twin: 2).
        optimizer_class: the optimiser of actor and critic (Adam, fused unless ``optimizer_kwargs``
            says ``fused`` or ``foreach``).
        optimizer_kwargs: its keyword arguments.
        use_sde: must be False (SB3 passes it to every SAC policy).
        critic_layer_norm: a parameter-free ``LayerNorm`` after every hidden layer of the critics
            and target critics (:class:`StackedMLP`).
        critic_weight_decay: decoupled weight decay of the critics' optimiser (``AdamW``; 0: none).
            It replaces ``optimizer_class`` for the critics where it is not 0.
        target_actor: keep a Polyak-averaged copy of the actors (``actor_target``, averaged with
            the critics' ``tau``), which then gives the values after a jump in the critic target
            and the exploration adversary's values (:attr:`value_actor`), as in the authors' code.
        deterministic_target_actor: deterministic actions (``predict(..., deterministic=True)``:
            evaluation, deployment) come from ``actor_target`` (needs ``target_actor``); sampled
            ones, and so exploration, stay with the online actors. At Rooms' learning rate the
            online actor's deterministic policy can turn from completing to failing and back
            within a thousand updates; its Polyak average does so less often (docs/rosac.md,
            "Stability").
        acting_actor_tau: keep a further Polyak average of the actors (``actor_acting``), with
            this rate per target update instead of ``tau``, to give the deterministic actions
            (``None``: none). It averages over about ``1 / acting_actor_tau`` updates without
            slowing the averaged actor that values jumps (``target_actor``); training is
            unchanged, since it is a copy of the actors (no draw from torch's generator) that
            only acts deterministically. Refused with ``deterministic_target_actor``: one actor
            gives the deterministic actions.
        normalize_observations: normalise the (Box) inner observations by their running mean and
            variance before every network (one :class:`ObservationNormalizer`, shared by the actors
            and so by the critics, which read the actor's features). ROSAC updates it from every
            observation it collects; candidates after a jump are normalised like any observation.
            The statistics are part of ``state_dict`` and so of the saved model.
        log_std_min: the floor of every actor's pre-squash log standard deviation (SB3's -20: no
            floor in practice). A higher floor keeps each option exploring where its noise would
            otherwise collapse (docs/rosac.md, "Stability": the stalls of seed 3).
    """

    actor: MultiTaskActor
    critic: MultiTaskCritic
    critic_target: MultiTaskCritic
    actor_target: MultiTaskActor | None
    actor_acting: MultiTaskActor | None

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        n_critics: int = 2,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        use_sde: bool = False,
        critic_layer_norm: bool = False,
        critic_weight_decay: float = 0.0,
        target_actor: bool = False,
        deterministic_target_actor: bool = False,
        acting_actor_tau: float | None = None,
        normalize_observations: bool = False,
        log_std_min: float = LOG_STD_MIN,
    ) -> None:
        check_multitask_spaces(observation_space, action_space)
        if use_sde:
            raise ValueError("use_sde: MultiTaskPolicy does not support gSDE")
        self._set_stabilisers(
            critic_layer_norm, critic_weight_decay, target_actor, deterministic_target_actor, acting_actor_tau
        )
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
            normalize_images=False,
        )
        n_critics = positive_int(n_critics, "n_critics")
        pi, qf = _parse_net_arch(net_arch)
        # What the networks are built with (SB3's SAC policy also replaces None by its default).
        self.net_arch: list[int] | dict[str, list[int]] = pi if pi == qf else {"pi": pi, "qf": qf}
        self.activation_fn = activation_fn
        self.n_critics = int(n_critics)
        self.precision = "fp32"  # of the first layers while training; ROSAC sets it (set_precision)
        self.num_subtasks = int(cast(spaces.Discrete, observation_space["subtask"]).n)
        self.inner_space = observation_space["observation"]
        self.features_dim = get_flattened_obs_dim(self.inner_space)
        self.action_dim = int(np.prod(action_space.shape))
        # The mode switch's memory: the (mode, precision) last applied, and the modules whose flags it sets.
        self._mode_applied: tuple[bool, str] | None = None
        self._flag_modules: tuple[nn.Module, ...] | None = None
        # Built in this order, which fixes the draws of the initial weights from torch's generator.
        self.actor = MultiTaskActor(
            observation_space, action_space, pi, activation_fn, normalize_observations, log_std_min
        )
        self.normalize_observations = self.actor.normalize_observations
        self.log_std_min = self.actor.log_std_min
        self._build_critics(qf)
        self._build_averaged_actors(observation_space, action_space, pi)
        self._build_optimizers(lr_schedule)
        self.set_training_mode(False)

    def _set_stabilisers(
        self,
        critic_layer_norm: bool,
        critic_weight_decay: float,
        target_actor: bool,
        deterministic_target_actor: bool,
        acting_actor_tau: float | None,
    ) -> None:
        """Check and keep the critics' stabilisers and the averaged actors' options (the class docstring)."""
        self.critic_layer_norm = boolean(critic_layer_norm, "critic_layer_norm")
        self.critic_weight_decay = non_negative(critic_weight_decay, "critic_weight_decay")
        self.target_actor = boolean(target_actor, "target_actor")
        self.deterministic_target_actor = boolean(deterministic_target_actor, "deterministic_target_actor")
        if self.deterministic_target_actor and not self.target_actor:
            raise ValueError("deterministic_target_actor: acting with the averaged actor needs target_actor=True")
        self.acting_actor_tau = (
            None if acting_actor_tau is None else probability(acting_actor_tau, "acting_actor_tau", open_low=True)
        )
        if self.acting_actor_tau is not None and self.deterministic_target_actor:
            raise ValueError(
                "acting_actor_tau: the deterministic actions come from one actor; "
                "set acting_actor_tau or deterministic_target_actor, not both"
            )

    def _build_critics(self, hidden: list[int]) -> None:
        """The critics and their target (a copy, only ever evaluated, as SB3's SAC's)."""
        critics = [
            MultiTaskCritic(
                self.num_subtasks,
                self.features_dim,
                self.action_dim,
                hidden,
                self.activation_fn,
                self.n_critics,
                layer_norm=self.critic_layer_norm,
            )
            for _ in range(2)
        ]
        self.critic, self.critic_target = critics
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.critic_target.train(False)

    def _build_averaged_actors(
        self, observation_space: spaces.Dict, action_space: spaces.Box, hidden: list[int]
    ) -> None:
        """The frozen copies of the actor: ``actor_target`` and ``actor_acting`` (``acting_actor_tau``)."""
        self.actor_target = None
        if self.target_actor:
            self.actor_target = MultiTaskActor(
                observation_space,
                action_space,
                hidden,
                self.activation_fn,
                self.normalize_observations,
                self.log_std_min,
            )
            self.actor_target.load_state_dict(self.actor.state_dict())
        self.actor_acting = None
        if self.acting_actor_tau is not None:
            # A copy, not a new build: building would draw initial weights from torch's
            # generator and so change every later draw of the training.
            self.actor_acting = copy.deepcopy(self.actor)
        for averaged in (self.actor_target, self.actor_acting):
            if averaged is not None:
                averaged.observation_normalizer = self.actor.observation_normalizer
                averaged.requires_grad_(False)
                averaged.set_training_mode(False)

    def _build_optimizers(self, lr_schedule: Schedule) -> None:
        """The actor's and the critics' optimisers (AdamW for the critics with ``critic_weight_decay``)."""
        if self.optimizer_class is th.optim.Adam and not {"fused", "foreach"} & set(self.optimizer_kwargs):
            # One fused kernel per step instead of a loop over the (few, large) stacked tensors.
            self.optimizer_kwargs = {**self.optimizer_kwargs, "fused": True}
        # torch's Optimizer base declares no lr; every optimizer class SB3 takes has one.
        make_optimizer: Callable[..., th.optim.Optimizer] = self.optimizer_class
        self.actor.optimizer = make_optimizer(self.actor.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)
        if self.critic_weight_decay:
            self.critic.optimizer = th.optim.AdamW(
                self.critic.parameters(), lr=lr_schedule(1), weight_decay=self.critic_weight_decay, fused=True
            )
        else:
            self.critic.optimizer = make_optimizer(self.critic.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)
        for optimizer in (self.actor.optimizer, self.critic.optimizer):
            # Fused Adam's kernel leaves the version counters the fast path's bf16 casts are keyed on.
            optimizer.register_step_post_hook(_fast.optimizer_stepped)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.pop("normalize_images", None)  # fixed to False: inner observations are not images
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            n_critics=self.n_critics,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            lr_schedule=self._dummy_schedule,
            critic_layer_norm=self.critic_layer_norm,
            critic_weight_decay=self.critic_weight_decay,
            target_actor=self.target_actor,
            deterministic_target_actor=self.deterministic_target_actor,
            acting_actor_tau=self.acting_actor_tau,
            normalize_observations=self.normalize_observations,
            log_std_min=self.log_std_min,
        )
        return data

    @property
    def observation_normalizer(self) -> ObservationNormalizer | None:
        """The running observation statistics every network reads through (``normalize_observations``)."""
        return self.actor.observation_normalizer

    @property
    def value_actor(self) -> MultiTaskActor:
        """The actors whose samples value a post-jump state: ``actor_target`` if kept, else ``actor``."""
        return self.actor if self.actor_target is None else self.actor_target

    def acting_actor(self, deterministic: bool) -> MultiTaskActor:
        """The actors that act: for deterministic actions ``actor_acting`` where kept, ``actor_target``
        where ``deterministic_target_actor``; the online ``actor`` otherwise."""
        if deterministic and self.actor_acting is not None:
            return self.actor_acting
        if deterministic and self.actor_target is not None and self.deterministic_target_actor:
            return self.actor_target
        return self.actor

    def acting_pairs(self) -> tuple[list[th.Tensor], list[th.Tensor]] | None:
        """``(online, averaged)`` tensors of ``actor_acting`` (averaged with ``acting_actor_tau``), if kept."""
        if self.actor_acting is None:
            return None
        return list(self.actor.parameters()), list(self.actor_acting.parameters())

    def target_pairs(self) -> tuple[list[th.Tensor], list[th.Tensor]]:
        """``(online, averaged)`` tensors of every Polyak-averaged copy: critics, and actors if kept."""
        online: list[th.Tensor] = list(self.critic.parameters())
        averaged: list[th.Tensor] = list(self.critic_target.parameters())
        if self.actor_target is not None:
            online += list(self.actor.parameters())
            averaged += list(self.actor_target.parameters())
        return online, averaged

    @property
    def device(self) -> th.device:
        """The device of the parameters (read off one layer; SB3's walks every parameter, twice an env step)."""
        return self.actor.mu.weight.device

    def set_training_mode(self, mode: bool) -> None:
        """Put actor and critic in training or evaluation mode (the target stays in evaluation).

        In training mode the first layers multiply in the training precision
        (:meth:`set_precision`); in evaluation mode (acting, the adversary's values) in float32.
        """
        precision = getattr(self, "precision", "fp32")
        applied = (mode, precision)
        if fast_path_enabled() and self._mode_applied == applied and self._in_mode(mode):
            return  # SB3 asks two or three times per env step, mostly for the mode already set
        if not self._switch_flags(mode):
            self.actor.set_training_mode(mode)
            self.critic.train(mode)
            self.critic_target.train(False)
            self.training = mode
        dtype = PRECISIONS[precision] if mode else None
        for layer in self.first_layers():
            layer.compute_dtype = None if dtype == th.float32 else dtype
        self._mode_applied = applied

    def _in_mode(self, mode: bool) -> bool:
        """Whether the policy, actor and critic are in ``mode`` and the target in evaluation mode."""
        return (
            self.training is mode
            and self.actor.training is mode
            and self.critic.training is mode
            and not self.critic_target.training
        )

    def _switch_flags(self, mode: bool) -> bool:
        """On the fast path, set ``training`` on the policy, actor and critic modules from a list made once,
        where that is all ``nn.Module.train`` would do: no module overrides ``train`` and the target
        is in evaluation mode. Returns False otherwise (``train`` must walk the modules)."""
        if self._flag_modules is None:
            modules = (self, *self.actor.modules(), *self.critic.modules())
            plain = all(type(module).train is nn.Module.train for module in modules)
            self._flag_modules = modules if plain else ()
        return not self.critic_target.training and _fast.set_training_flags(self._flag_modules, mode)

    def set_precision(self, precision: str) -> None:
        """The matmul precision of the first layers while training: ``"fp32"`` or ``"bf16"``."""
        check_precision(precision, resolved=True)
        if precision != "fp32" and len(self.first_layers()) != len(self._value_networks()):
            raise ValueError("precision='bf16' needs hidden layers in actor and critics (net_arch must not be empty)")
        self.precision = precision
        self.set_training_mode(self.training)

    def _value_networks(self) -> list[StackedMLP]:
        networks = [self.actor.latent, self.critic.q_networks, self.critic_target.q_networks]
        return networks if self.actor_target is None else [*networks, self.actor_target.latent]

    def first_layers(self) -> list[StackedLinear]:
        """The layers that read the (wide) observation: first of the actors, the critics and the targets."""
        layers = (network.first_layer() for network in self._value_networks())
        return [layer for layer in layers if isinstance(layer, StackedLinear)]

    # ------------------------------------------------------------------ features
    def features(self, observation: th.Tensor) -> th.Tensor:
        """Float features ``(..., d)`` from raw inner observations (:meth:`MultiTaskActor.features`).

        float32, except while training in bfloat16, where they are cast once here for every first
        layer that reads them (only first layers do).
        """
        features = self.actor.features(observation)
        dtype = PRECISIONS[self.precision] if self.training else th.float32
        return features if dtype == th.float32 else features.to(dtype)

    def soft_value(
        self,
        features: th.Tensor,
        ent_coef: th.Tensor,
        target: bool = True,
        generator: th.Generator | None = None,
        actor: MultiTaskActor | None = None,
    ) -> th.Tensor:
        """V~(o, k) = min_i Q_i(o, a~; k) - alpha_k log pi_k(a~ | o), a~ ~ pi_k, for stacked ``(K, N, d)`` features.

        ``actor`` samples ``a~`` (default: the current actors).
        """
        actions, log_prob = (self.actor if actor is None else actor).action_log_prob(features, generator=generator)
        critic = self.critic_target if target else self.critic
        return critic(features, actions).min(dim=0).values - ent_coef.view(-1, 1) * log_prob

    def candidate_values(
        self, candidate_observations: np.ndarray, ent_coef: th.Tensor, generator: th.Generator | None = None
    ) -> np.ndarray:
        """``(K,)`` values V~(s''_k, k) of the post-jump observation of each candidate next subtask k."""
        return self.batch_candidate_values(np.asarray(candidate_observations)[None], ent_coef, generator)[0]

    def batch_candidate_values(
        self, candidate_observations: np.ndarray, ent_coef: th.Tensor, generator: th.Generator | None = None
    ) -> np.ndarray:
        """``(M, K)``: :meth:`candidate_values` for ``M`` completions at once (candidates ``(M, K, *obs_shape)``)."""
        with th.no_grad():
            candidates = th.as_tensor(np.asarray(candidate_observations), device=self.device)
            features = self.features(candidates).transpose(0, 1)  # (K, M, d): candidate k for subtask k
            values = self.soft_value(features, ent_coef.to(self.device), generator=generator, actor=self.value_actor)
            return values.T.cpu().numpy()

    # ------------------------------------------------------------------ acting
    def route(self, observation: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """Stacked features and subtask indices of Dict observations (:meth:`MultiTaskActor.route`)."""
        return self.actor.route(observation)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self.acting_actor(deterministic)._predict(observation, deterministic=deterministic)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """SB3's ``predict``; a VecEnv's batch of observations takes a shorter path to the same actions.

        Training acts once per env step: on Rooms' small networks SB3's generic conversions (a deep
        copy of the observation, shape checks per key, a tensor index to pick each row's subtask)
        cost as much as the actor itself. A batch ``{"observation": (N, *shape), "subtask": (N,)}``
        of numpy arrays with a Box inner space goes straight to the actor (the same operations and
        random draws as SB3's path, so the same actions); anything else takes SB3's path.
        """
        batch = self._vectorized_batch(observation)
        if batch is None:
            return super().predict(observation, state, episode_start, deterministic)
        inner, subtask = batch
        self.set_training_mode(False)
        with th.no_grad():
            stacked = self.actor.stack(self.actor.features(th.as_tensor(inner, device=self.device)))
            actions = self.acting_actor(deterministic)(stacked, deterministic=deterministic).cpu().numpy()
        return self.unscale_action(actions[subtask, np.arange(len(subtask))]), state

    def sample_with_generators(self, observation: Any, generators: Sequence[th.Generator]) -> np.ndarray:
        """Sampled actions (``predict``'s, ``deterministic=False``) for a batch of observations, row
        ``i``'s noise drawn from ``generators[i]``, in the env's action bounds.

        Evaluation gives each episode its own generator, so that an episode's actions do not depend
        on the batch it ran in; the whole batch is still one forward pass.
        """
        self.set_training_mode(False)
        with th.no_grad():
            tensor, _ = self.obs_to_tensor(observation)
            stacked, subtask = self.route(tensor)
            mean, log_std = self.actor.distribution(stacked)
            rows = th.arange(len(subtask), device=mean.device)
            mean, log_std = mean[subtask, rows], log_std[subtask, rows]
            noise = th.stack([standard_normal(mean.shape[1:], mean, generator) for generator in generators])
            actions = th.tanh(mean + log_std.exp() * noise).cpu().numpy()
        return self.unscale_action(actions)

    def _vectorized_batch(self, observation: Any) -> tuple[np.ndarray, np.ndarray] | None:
        """``(observations, subtasks)`` of a valid vectorized numpy batch, else ``None`` (SB3's path decides)."""
        if not isinstance(observation, dict) or len(observation) != 2:
            return None
        inner, subtask = observation.get("observation"), observation.get("subtask")
        space = self.actor.inner_space
        if not (isinstance(inner, np.ndarray) and isinstance(subtask, np.ndarray) and isinstance(space, spaces.Box)):
            return None
        n = len(inner) if inner.ndim else 0
        if n == 0 or inner.shape != (n, *space.shape) or subtask.shape != (n,) or subtask.dtype.kind not in "iu":
            return None
        if subtask.min() < 0 or subtask.max() >= self.actor.num_subtasks:
            return None  # SB3's path raises the error
        return inner, subtask

    def forward(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """Actions in ``[-1, 1]`` for a batch of Dict observations, each from its subtask's actor."""
        return self._predict(observation, deterministic=deterministic)


def check_multitask_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """Raise ``ValueError`` unless the spaces follow the multi-task contract with a Box action space."""
    if not (
        isinstance(observation_space, spaces.Dict)
        and set(observation_space.spaces) == {"observation", "subtask"}
        and isinstance(observation_space["subtask"], spaces.Discrete)
    ):
        raise ValueError(
            "env: a multi-task env is required, with observation space Dict(observation=..., subtask=Discrete(K)) "
            f"(see robust_options.envs.core); got {observation_space}"
        )
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"env: ROSAC needs a continuous (Box) action space, got {action_space}")
