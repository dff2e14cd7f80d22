"""ROSAC: Robust Option Soft Actor-Critic (paper, Algorithm 2), and its ablation ROSAC_a.

ROSAC learns one option (an actor and twin critics) per subtask. It is SB3's ``SAC`` with two
changes, both in one place each:

* **The target** (:meth:`ROSAC.robust_target`, paper Section 4.2): for a step ``(s, a, s')`` used
  to train subtask ``sigma``,
  ``y = r + gamma * (1 - terminal) * next_v`` with ``next_v = V~(s', sigma)`` when the step did not
  complete ``sigma``, and ``next_v = min over allowed sigma' of V~(s''_sigma', sigma')`` when it
  did, where ``s''_sigma'`` is the post-jump state for candidate ``sigma'`` and
  ``V~(o, k) = min_i Q_targ_i(o, a~; k) - alpha_k log pi_k(a~ | o)`` with ``a~ ~ pi_k(. | o)``.
  Truncations bootstrap; crashes do not; the end of a fixed task bootstraps like any completion
  (the game goes on).
* **The exploration adversary** (:class:`EpsilonGreedyAdversary`): at a completion during
  training, the next subtask is ``argmin V~`` over the allowed candidates with probability
  ``1 - adversary_epsilon``, uniform otherwise. ``adversary_epsilon = 1`` is the paper's ROSAC_a.

Every gradient step updates every subtask on its own ``batch_size`` rows (balanced sampling; see
:mod:`robust_options.algos.rosac.buffers`), and where the env offers per-subtask functions (Rooms), each
stored step trains every subtask (relabelling). Everything else (``learn``, callbacks, logger,
``save``/``load``, ``progress_bar``) is SB3's.

Relabelling recomputes every training reward from the env's ``subtask_functions``, so it would
silently bypass a reward wrapper (or any change of the reward between the env and the model).
Each stored step is therefore checked: the reward the env returned must equal the recomputed
reward of the step's own subtask. On a mismatch, ``relabel=True`` raises; ``relabel="auto"``
turns relabelling off with a warning when the first step shows it (nothing relabelled is stored
yet), and raises when a later one does (pass ``relabel=False``).

Class structure: ROSAC subclasses ``OffPolicyAlgorithm``, as sb3-contrib's TQC does, not ``SAC``.
Its entropy coefficients (one per subtask), its policy (stacked per-subtask networks, no features
extractor and so no batch-norm statistics) and its ``train()`` share nothing with SAC's
``_setup_model`` and ``train``; inheriting them only to skip or override them made ``ROSAC`` an
``isinstance`` of ``SAC`` that behaves like none. What it does take from SAC, it names:
:meth:`ROSAC._create_aliases` and :meth:`ROSAC._get_torch_save_params` (the same saved objects
as SAC's, so a zip has the same layout).
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

from robust_options._validation import (
    check_finite_parameters,
    check_saved_model,
    discount,
    entropy_coefficient,
    finite_real,
    non_negative,
    positive,
    positive_int,
    probability,
)
from robust_options._validation import target_entropy as check_target_entropy
from robust_options.algos.common import _fast
from robust_options.algos.common.device import check_precision, resolve_precision
from robust_options.algos.common.optim import adam_step, clear_gradients
from robust_options.algos.common.schedules import CompletionGatedSchedule, schedule_from_data
from robust_options.algos.rosac.buffers import MultiTaskBatch, MultiTaskReplayBuffer
from robust_options.algos.rosac.policies import MultiTaskActor, MultiTaskCritic, MultiTaskPolicy, check_multitask_spaces
from robust_options.envs.core import Adversary, AdversaryContext, return_bounds
from robust_options.envs.game import OptionsView, StagewiseGame
from robust_options.envs.registry import EnvTable

__all__ = [
    "DEFAULT_HYPERPARAMETERS",
    "PAPER_HYPERPARAMETERS",
    "ROSAC",
    "UPDATE_SCHEDULES",
    "EpsilonGreedyAdversary",
    "PolicySnapshot",
    "ROSAC_a",
]

UPDATE_SCHEDULES = ("every_step", "per_subtask")
NEXT_VALUES = ("min", "uniform")
SUBTASK_TIMEOUTS = ("bootstrap", "pessimistic", "terminal", "fail")
# The statistics train() logs per subtask (the class docstring says what each is).
TRAIN_STATISTICS = (
    "critic_loss",
    "actor_loss",
    "ent_coef",
    "ent_coef_loss",
    "entropy",
    "q_abs_max",
    "q_abs_mean",
    "target_q_abs_max",
    "target_q_abs_mean",
    "robust_target_mean",
    "td_error",
    "critic_grad_norm",
    "actor_grad_norm",
    "minimiser",
)


def check_target_clip(value: Any, name: str = "target_clip") -> bool | tuple[float, float]:
    """``target_clip``: a bool, or finite ``(low, high)`` with ``low < high``."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (tuple, list)) and len(value) == 2:
        low, high = (finite_real(bound, name) for bound in value)
        if low < high:
            return low, high
    raise ValueError(f"{name} must be True, False or (low, high) with finite low < high, got {value!r}")


# The paper's settings (Section 5; keyshor/rosac, test/rooms/masac.py and test/f110_turn/masac.py) for
# the registered envs, a view of the env table (envs/registry.py, the "rosac" entry of each EnvInfo);
# batch_size is per subtask (F1/10th: the paper's 5 x 128; Rooms: 3 x 100, the paper's 300 in total).
PAPER_HYPERPARAMETERS: Mapping[str, dict[str, Any]] = EnvTable(lambda info: info.settings("rosac"))
#: The MultiTaskPolicy options a default table may hold (ROSAC puts them in ``policy_kwargs``).
POLICY_DEFAULTS = ("net_arch", "critic_layer_norm", "target_actor", "deterministic_target_actor")
# The averaged actor's options: defaulted together or not at all (a user's target_actor=False or
# acting_actor_tau must not meet a defaulted deterministic_target_actor=True).
_ACTOR_AVERAGING = ("target_actor", "deterministic_target_actor", "acting_actor_tau")


def _library_settings(info: Any) -> dict[str, Any] | None:
    paper = info.settings("rosac")
    return None if paper is None else {**paper, **(info.settings("rosac_library") or {})}


# ROSAC's defaults: the paper's settings, with the library's departures from them where the env's
# table has some (the "rosac_library" entry; RobustRooms-v0: the stabilisers of docs/rosac.md).
DEFAULT_HYPERPARAMETERS: Mapping[str, dict[str, Any]] = EnvTable(_library_settings)
# Other envs: SB3's SAC defaults.
GENERIC_HYPERPARAMETERS: dict[str, Any] = dict(
    learning_rate=3e-4, ent_coef="auto", batch_size=256, learning_starts=100, net_arch=[256, 256]
)


def env_id(env: Any) -> str | None:
    """The registered id of ``env`` (a string, a Gymnasium env or a VecEnv), if it has one."""
    if isinstance(env, str):
        return env.split(":")[-1]
    try:
        spec = env.get_attr("spec", indices=[0])[0] if isinstance(env, VecEnv) else getattr(env, "spec", None)
    except (AttributeError, IndexError):
        spec = None
    return None if spec is None else spec.id


class PolicySnapshot:
    """A CPU copy of a :class:`MultiTaskPolicy`'s values, picklable, for adversaries in subprocess envs."""

    def __init__(self, policy: MultiTaskPolicy, ent_coef: th.Tensor) -> None:
        params = policy._get_constructor_parameters()
        self.policy = type(policy)(**params)
        self.policy.load_state_dict({k: v.detach().cpu() for k, v in policy.state_dict().items()})
        self.policy.set_training_mode(False)
        self.ent_coef = ent_coef.detach().cpu().clone()

    def candidate_values(self, candidate_observations: np.ndarray, generator: th.Generator) -> np.ndarray:
        """``(K,)`` values of the candidates, as :meth:`MultiTaskPolicy.candidate_values`."""
        return self.policy.candidate_values(candidate_observations, self.ent_coef, generator=generator)


class _LiveValues:
    """The training model's current values (same process: no copy)."""

    def __init__(self, model: ROSAC) -> None:
        self.model = model

    def candidate_values(self, candidate_observations: np.ndarray, generator: th.Generator) -> np.ndarray:
        return self.model.policy.candidate_values(candidate_observations, self.model.ent_coef_values(), generator)

    def __getstate__(self):
        raise TypeError("the live-value adversary holds the training model; use a PolicySnapshot to pickle")


class EpsilonGreedyAdversary(Adversary):
    """ROSAC's exploration adversary: ``argmin V~`` over allowed candidates w.p. ``1 - epsilon``, else uniform.

    The sampled actions inside V~ draw their noise from a torch generator seeded from the env's own
    generator, so the choices are deterministic given the env's seed, in-process or in a subprocess.

    Args:
        values: an object with ``candidate_values(candidates, generator) -> (K,)`` (a :class:`PolicySnapshot`).
        epsilon: probability of a uniform choice, in ``[0, 1]``.
    """

    def __init__(self, values: Any, epsilon: float) -> None:
        self.values = values
        self.epsilon = probability(epsilon, "epsilon")

    def choose(self, context: AdversaryContext) -> int:
        """Pick the next subtask; see the class docstring."""
        allowed = np.flatnonzero(context.allowed)
        if context.np_random.random() < self.epsilon:
            return int(allowed[context.np_random.integers(len(allowed))])
        if len(allowed) == 1:
            return int(allowed[0])
        generator = th.Generator().manual_seed(int(context.np_random.integers(2**63 - 1)))
        values = np.asarray(self.values.candidate_values(context.candidate_observations, generator), dtype=np.float64)
        values[~np.asarray(context.allowed, dtype=bool)] = np.inf
        return int(np.argmin(values))

    def __repr__(self) -> str:
        return f"EpsilonGreedyAdversary(epsilon={self.epsilon})"


#: The layout of the files ROSAC and ROSAC_a save (recorded in each as ``format_version``); ``load``
#: refuses a file of another. Raise it whenever a saved attribute or a pickled class path changes
#: (2: the classes moved into ``robust_options.algos.rosac``; files before it record none).
FORMAT_VERSION = 2


class _FileMarker:
    """An entry in ROSAC's zips: SB3's own ``SAC.load`` finds no such attribute on a SAC and refuses the file.

    It holds one tensor (the file format's version), so that every entry of ``get_parameters()``
    is a non-empty state dict, as SB3's tools expect; loading ignores it.
    """

    def state_dict(self) -> dict[str, Any]:
        return {"format_version": th.tensor([float(FORMAT_VERSION)])}

    def load_state_dict(self, state: dict[str, Any], strict: bool = True) -> None:
        return None


def _refuse_unsupported(sde: bool, optimize_memory_usage: bool, n_steps: int) -> None:
    """Refuse the SAC arguments ROSAC has no use for: gSDE, the memory-saving buffer, n-step returns."""
    if sde:
        raise ValueError("use_sde: ROSAC does not support gSDE exploration")
    if optimize_memory_usage:
        raise ValueError("optimize_memory_usage is not supported by ROSAC's replay buffer")
    if n_steps != 1:
        raise ValueError(f"n_steps must be 1 (ROSAC's target is one-step), got {n_steps}")


def _own_schedule(learning_rate: Any) -> Any:
    """``learning_rate`` as ROSAC keeps it: data as its schedule, and a completion-gated schedule as a
    copy of its own (its state follows this model's completions, not another's)."""
    learning_rate = schedule_from_data(learning_rate)
    return copy.deepcopy(learning_rate) if isinstance(learning_rate, CompletionGatedSchedule) else learning_rate


def _check_ent_coef(ent_coef: Any) -> None:
    """Refuse a bad ``ent_coef`` before the networks are built (``_setup_model`` reads it)."""
    if isinstance(ent_coef, dict):
        schedule_from_data(ent_coef, "ent_coef")
    elif ent_coef is not None:
        entropy_coefficient(ent_coef, "ent_coef", allow_sequence=True)


def _with_policy_defaults(policy_kwargs: dict[str, Any] | None, defaults: Mapping[str, Any]) -> dict[str, Any]:
    """``policy_kwargs`` with the env's defaults (:data:`POLICY_DEFAULTS`) where it leaves them out.

    The averaged actor's options (:data:`_ACTOR_AVERAGING`) are defaulted only if none is given.
    """
    policy_kwargs = dict(policy_kwargs or {})
    averaging_given = bool(policy_kwargs.keys() & set(_ACTOR_AVERAGING))
    for key in POLICY_DEFAULTS:
        if key in defaults and not (key in _ACTOR_AVERAGING and averaging_given):
            policy_kwargs.setdefault(key, copy.deepcopy(defaults[key]))
    return policy_kwargs


def _check_replay_buffer_class(replay_buffer_class: Any) -> type[MultiTaskReplayBuffer]:
    """``replay_buffer_class`` (``None``: :class:`MultiTaskReplayBuffer`), which must be that class or a subclass."""
    replay_buffer_class = replay_buffer_class or MultiTaskReplayBuffer
    if not (isinstance(replay_buffer_class, type) and issubclass(replay_buffer_class, MultiTaskReplayBuffer)):
        raise ValueError("replay_buffer_class must be MultiTaskReplayBuffer or a subclass of it")
    return replay_buffer_class


class ROSAC(OffPolicyAlgorithm):
    """Robust Option SAC (paper, Algorithm 2) as an SB3 algorithm; see the module docstring.

    Arguments are SB3 ``SAC``'s, in the same order, with these differences:

    Args:
        policy: ``"MultiTaskPolicy"`` (or a subclass of :class:`MultiTaskPolicy`).
        env: a multi-task env (``Dict(observation, subtask)`` observations; see
            :mod:`robust_options.envs.core`), an env id, or a VecEnv of them; or a
            :class:`~robust_options.envs.game.StagewiseGame`, on which ROSAC plays the options
            agent and answers the adversary agent's turns with its epsilon-greedy rule.
        learning_rate: ``None`` takes the library's default for the registered benchmark envs
            (:data:`DEFAULT_HYPERPARAMETERS`: the paper's values, :data:`PAPER_HYPERPARAMETERS`,
            with the stability study's departures; on Rooms 1e-2 decayed linearly to 1e-3 over the
            first half of each ``learn`` call's steps), else SB3's SAC default (so do
            ``batch_size``, ``learning_starts``, ``ent_coef`` and ``subtask_timeouts``). A
            schedule may be written as data (:mod:`robust_options.algos.common.schedules`).
        batch_size: **per subtask**: a gradient step uses ``K * batch_size`` rows.
        learning_starts: SB3's; ``None`` as ``learning_rate``.
        ent_coef: a float, ``"auto"``/``"auto_<init>"`` (tuned per subtask, towards
            ``target_entropy``), a sequence of K floats, or a schedule written as data
            (``{"schedule": "linear", "start": 0.05, "end": 0.005, "end_fraction": 0.5}``: every
            subtask's coefficient follows it over ``learn``'s progress, as the learning rate does).
        adversary_epsilon: exploration of the training adversary (0.15; 1.0 is ROSAC_a).
        relabel: ``"auto"`` (on where the env offers ``subtask_functions`` and its rewards agree
            with them; see the module docstring), ``True`` or ``False``.
        adversary_sync_freq: with envs in other processes (``SubprocVecEnv``), the adversary uses a
            snapshot of the values, refreshed every this many env steps.
        precision: matmul precision of the first layers while training: ``"auto"`` (default):
            bf16 where the device multiplies bfloat16 natively and the observation has at least
            256 features (F1/10th), else fp32 (see
            :func:`~robust_options.algos.common.device.resolve_precision`); ``"fp32"``; or ``"bf16"``
            (float32 weights, gradients, optimiser state, losses and targets; only the products
            with the wide observation are bfloat16). Acting is always float32. On F1/10th bf16
            learns as float32 does, and faster (``docs/rosac.md``, Precision, has the figures).
        update_schedule: ``"every_step"``: every gradient step updates every subtask (each on
            its own ``batch_size`` rows) once SB3's ``learning_starts`` env steps have passed.
            ``"per_subtask"``: the authors' schedule (keyshor/rosac, ``hybrid_gym/rl/sac/masac.py``,
            ``MaSAC.train``): each subtask is updated once per K env steps (a gradient step is
            taken every K-th time SB3 asks for one, and updates every ready subtask), and each
            subtask keeps its own warm-up: it acts at random until the buffer holds
            ``learning_starts`` rows collected in it, and is updated only from then on. K times
            less arithmetic per env step.
        target_clip: clip the critic target to the range every discounted return lies in:
            ``False`` (default), ``True`` (the range the env's ``reward_bounds``, completion bonus and
            ``gamma`` imply: :func:`~robust_options.envs.core.return_bounds`), or ``(low, high)``.
        subtask_timeouts: what the critic target does at a step the per-subtask time limit truncated
            (``info["subtask_timed_out"]``; evaluation counts such a timeout as a failure):
            ``"bootstrap"`` (as every truncation, and as the authors' code; the default where the
            env's table sets none): the value of the next state, as if the game went on;
            ``"pessimistic"`` (Rooms' default): the worse of the game
            going on and the game ending there, ``min(V(s'), 0)``: while values are negative (early
            on) as ``"bootstrap"``, so timing out escapes no step cost, and once they are positive
            a timeout forfeits them, so stalling short of an exit is no longer nearly free (with
            bootstrapping it loses only about ``(1 - gamma) V`` per step, which the critic's
            errors hide); ``"terminal"``: no bootstrap, the game ends (measured: the options learn
            to time out while values are negative); ``"fail"``: no bootstrap and the lowest step
            reward the env declares (``reward_bounds``: on Rooms and F1/10th, a crash; measured:
            an option that has not yet completed learns to crash early). docs/rosac.md,
            "Stability", has the measurements. The episode's own step cap always bootstraps.
        max_grad_norm: clip each subtask's gradient (its critics', and its actor's) to this norm
            before each optimiser step (``None``: no clipping). Subtasks are clipped separately, as
            separate networks would be.
        deterministic_rollouts: the probability that a whole-task training episode is acted with
            the deterministic actions (``predict(..., deterministic=True)``, no noise: the actions
            that evaluation scores), drawn per env at each episode's start, after the warm-up
            (0: every episode samples, as SAC and the authors' code). The buffer then holds the
            states the evaluated chain of options visits, where the training adversary also acts.
        mean_action_weight: weight ``lambda`` of a second actor term,
            ``-lambda * min_i Q_i(s, tanh(mu(s)))``: the squashed mean, which the deterministic
            actions are, is pushed up the critics as DDPG's actor is (0: SAC's actor loss only).
            Training otherwise improves only the sampled policy, whose mean action nothing tests.
        policy_kwargs: ``net_arch`` defaults to the paper's hidden sizes for the env. The critics'
            stabilisers are :class:`MultiTaskPolicy` options: ``critic_layer_norm``,
            ``critic_weight_decay`` (AdamW) and ``target_actor`` (a Polyak-averaged actor for the
            values after a jump and the exploration adversary, as the authors' code), with
            ``deterministic_target_actor`` (that actor gives the deterministic actions) or
            ``acting_actor_tau`` (a slower average of the actor gives them). Those the env's
            defaults set (:data:`POLICY_DEFAULTS`; Rooms: LayerNorm and the averaged actor, acting)
            fill what ``policy_kwargs`` leaves out; the averaged actor's three options are filled
            only if none is given. ``normalize_observations=True`` normalises observations by
            running statistics kept in the policy (updated from every collected step, saved with
            the model); this is ROSAC's ``VecNormalize``, which it refuses since candidate
            observations and relabelling bypass a VecEnv wrapper.

    Training statistics, per subtask (``train/<key>/<subtask>``) and averaged (``train/<key>``):
    ``critic_loss``, ``actor_loss``, ``ent_coef`` (and ``ent_coef_loss``), ``q_abs_max`` and
    ``q_abs_mean`` (the critics' |Q| on the batch), ``target_q_abs_max`` and ``target_q_abs_mean``
    (the target networks' next values V~, jump values included), ``robust_target_mean``,
    ``td_error`` (mean |Q - y|), ``critic_grad_norm`` and ``actor_grad_norm`` (before clipping),
    and ``minimiser/<subtask>``: the share of the batch's completing rows whose min over next
    subtasks ``<subtask>`` attained.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MultiTaskPolicy": MultiTaskPolicy}
    next_value: str = "min"  # the value after a jump: min over next subtasks (ROSAC_a may take "uniform")
    policy: MultiTaskPolicy
    actor: MultiTaskActor
    critic: MultiTaskCritic
    critic_target: MultiTaskCritic
    replay_buffer: MultiTaskReplayBuffer
    # SB3's SAC.load of a ROSAC file then fails instead of building a SAC around ROSAC's networks: with
    # a ValueError naming this key, which SB3 2.4 and later mask with a KeyError ('policy.optimizer')
    # from the DQN compatibility patch in BaseAlgorithm.load (the ValueError shows as its cause).
    ROSAC_file__load_it_with_ROSAC_load: ClassVar[_FileMarker] = _FileMarker()
    #: train() reports the options' completions to a completion-gated learning rate (``CompletionGatedSchedule``).
    reports_completions: ClassVar[bool] = True

    def __init__(
        self,
        policy: str | type[MultiTaskPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule | None = None,
        buffer_size: int = 1_000_000,
        learning_starts: int | None = None,
        batch_size: int | None = None,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: Any = None,
        replay_buffer_class: type[MultiTaskReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float | Sequence[float] | None = None,
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        adversary_epsilon: float = 0.15,
        relabel: bool | str = "auto",
        adversary_sync_freq: int = 1_000,
        precision: str = "auto",
        update_schedule: str = "every_step",
        target_clip: bool | tuple[float, float] = False,
        subtask_timeouts: str | None = None,
        max_grad_norm: float | None = None,
        deterministic_rollouts: float = 0.0,
        mean_action_weight: float = 0.0,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        _refuse_unsupported(use_sde or use_sde_at_warmup, optimize_memory_usage, n_steps)
        if env is None and _init_setup_model:
            raise ValueError(f"env: {type(self).__name__} needs an env to build its networks (None is for load only)")
        gamma = discount(gamma, "gamma")
        tau = probability(tau, "tau", open_low=True)
        target_update_interval = positive_int(target_update_interval, "target_update_interval")
        _check_ent_coef(ent_coef)
        target_entropy = check_target_entropy(target_entropy, "target_entropy")
        self._set_exploration(adversary_epsilon, relabel, adversary_sync_freq, precision, update_schedule, target_clip)
        if isinstance(getattr(env, "unwrapped", None), StagewiseGame):
            env = OptionsView(env)  # play the options agent; answer the adversary's turns ourselves
        defaults = DEFAULT_HYPERPARAMETERS.get(env_id(env) or "", GENERIC_HYPERPARAMETERS)
        self._set_target_options(defaults, subtask_timeouts, max_grad_norm, deterministic_rollouts, mean_action_weight)
        policy_kwargs = _with_policy_defaults(policy_kwargs, defaults)
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate=_own_schedule(defaults["learning_rate"] if learning_rate is None else learning_rate),
            buffer_size=buffer_size,
            learning_starts=defaults["learning_starts"] if learning_starts is None else learning_starts,
            batch_size=defaults["batch_size"] if batch_size is None else batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=_check_replay_buffer_class(replay_buffer_class),
            replay_buffer_kwargs=replay_buffer_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            supported_action_spaces=(spaces.Box,),
            support_multi_env=True,
        )
        self._set_sac_attributes(defaults["ent_coef"] if ent_coef is None else ent_coef, target_entropy)
        self.target_update_interval = target_update_interval
        if self.env is not None:
            self._read_env_structure(self.env)
        if _init_setup_model:
            self._setup_model()

    def _set_exploration(
        self,
        adversary_epsilon: float,
        relabel: bool | str,
        adversary_sync_freq: int,
        precision: str,
        update_schedule: str,
        target_clip: bool | tuple[float, float],
    ) -> None:
        """Check and keep the training adversary's, relabelling's, precision's and the update schedule's arguments."""
        if relabel not in ("auto", True, False):
            raise ValueError(f"relabel must be 'auto', True or False, got {relabel!r}")
        adversary_sync_freq = positive_int(adversary_sync_freq, "adversary_sync_freq")
        self.adversary_epsilon = probability(adversary_epsilon, "adversary_epsilon")
        self.relabel = relabel
        self.adversary_sync_freq = int(adversary_sync_freq)
        if update_schedule not in UPDATE_SCHEDULES:
            raise ValueError(f"update_schedule must be one of {UPDATE_SCHEDULES}, got {update_schedule!r}")
        self.precision = check_precision(precision)
        self.update_schedule = update_schedule
        self.target_clip = check_target_clip(target_clip)

    def _set_target_options(
        self,
        defaults: Mapping[str, Any],
        subtask_timeouts: str | None,
        max_grad_norm: float | None,
        deterministic_rollouts: float,
        mean_action_weight: float,
    ) -> None:
        """Check and keep the options of the critic target, the gradients and the rollouts (``None``: ``defaults``)."""
        if subtask_timeouts is None:
            subtask_timeouts = defaults.get("subtask_timeouts", "bootstrap")
        if subtask_timeouts not in SUBTASK_TIMEOUTS:
            raise ValueError(f"subtask_timeouts must be one of {SUBTASK_TIMEOUTS}, got {subtask_timeouts!r}")
        self.subtask_timeouts = subtask_timeouts
        self.max_grad_norm = None if max_grad_norm is None else positive(max_grad_norm, "max_grad_norm")
        self.deterministic_rollouts = probability(deterministic_rollouts, "deterministic_rollouts")
        self.mean_action_weight = non_negative(mean_action_weight, "mean_action_weight")
        # Per env: whether its current whole-task episode acts deterministically (deterministic_rollouts).
        self._deterministic_episodes: np.ndarray | None = None
        self.target_bounds: tuple[float, float] | None = None
        self.failure_reward: float | None = None  # subtask_timeouts="fail": the env's lowest step reward

    def _set_sac_attributes(self, ent_coef: Any, target_entropy: str | float) -> None:
        """SAC's attributes, under SAC's names (callers and saved zips read them), and the adversary's state."""
        self.ent_coef = ent_coef
        self.target_entropy = target_entropy
        self.log_ent_coef: th.Tensor | None = None
        self.ent_coef_optimizer: th.optim.Adam | None = None
        positive_int(self.batch_size, "batch_size")  # rows per subtask
        self._exploration_adversary: EpsilonGreedyAdversary | None = None
        self._adversary_is_snapshot = False
        self._last_adversary_sync = 0

    # ------------------------------------------------------------------ env structure
    def _read_env_structure(self, env: VecEnv) -> None:
        """Take K, subtask names, successors and the relabelling functions from the env."""
        check_multitask_spaces(self.observation_space, self.action_space)
        if self._vec_normalize_env is not None:
            raise ValueError(
                "env: ROSAC does not take VecNormalize (it would leave the candidate observations after "
                "a jump and the replay buffer's relabelling unnormalised); pass "
                "policy_kwargs={'normalize_observations': True} for running statistics kept in the "
                "policy, or wrap the Gymnasium env in robust_options.envs.TransformMultiTaskObservation "
                "for a fixed transform"
            )
        try:
            self.subtask_names = tuple(env.get_attr("subtasks", indices=[0])[0])
            self.successors = np.asarray(env.get_attr("successors", indices=[0])[0], dtype=bool)
            functions = env.get_attr("subtask_functions", indices=[0])[0]
        except AttributeError as error:
            raise ValueError(
                "env: ROSAC needs an env obeying the multi-task contract (subtasks, successors, "
                "subtask_functions attributes; see robust_options.envs.core)"
            ) from error
        if self.relabel is True and functions is None:
            raise ValueError("relabel=True, but the env offers no subtask_functions to relabel with")
        self.subtask_functions = functions if self.relabel in ("auto", True) else None
        self.target_bounds = self._resolve_target_bounds(env)
        self.failure_reward = self._resolve_failure_reward(env)
        self.replay_buffer_kwargs = {
            **self.replay_buffer_kwargs,
            "successors": self.successors,
            "subtask_functions": self.subtask_functions,
        }

    def _declared_reward_bounds(self, env: VecEnv, argument: str) -> tuple[float, float]:
        reward_bounds = env.get_attr("reward_bounds", indices=[0])[0]
        if reward_bounds is None:
            raise ValueError(
                f"{argument} needs an env that declares reward_bounds (robust_options.envs.core's contract)"
            )
        return cast("tuple[float, float]", tuple(float(bound) for bound in reward_bounds))

    def _resolve_failure_reward(self, env: VecEnv) -> float | None:
        """The target of a timed-out step under ``subtask_timeouts="fail"``: the lowest one-step reward."""
        if self.subtask_timeouts != "fail":
            return None
        return self._declared_reward_bounds(env, 'subtask_timeouts="fail"')[0]

    def _resolve_target_bounds(self, env: VecEnv) -> tuple[float, float] | None:
        """The clip range of the critic target that ``target_clip`` asks for (``None``: no clip)."""
        if self.target_clip is False:
            return None
        if self.target_clip is not True:
            return cast("tuple[float, float]", self.target_clip)
        reward_bounds = self._declared_reward_bounds(env, "target_clip=True (or pass target_clip=(low, high))")
        return return_bounds(reward_bounds, env.get_attr("completion_bonus", indices=[0])[0], self.gamma)

    @property
    def num_subtasks(self) -> int:
        """K, the number of subtasks (options)."""
        return int(self.observation_space["subtask"].n)  # type: ignore[index]

    def _setup_model(self) -> None:
        self.subtask_names = tuple(self.subtask_names)  # a saved model stores it as a list
        super()._setup_model()
        self._create_aliases()
        if self.target_entropy == "auto":
            self.target_entropy = float(-np.prod(self.action_space.shape or ()))
        else:
            self.target_entropy = float(self.target_entropy)
        k = self.num_subtasks
        self.log_ent_coef = None
        self.ent_coef_optimizer = None
        # The one parse of ent_coef's forms ("auto", "auto_<init>", a number, K numbers) is the shared rule's;
        # a schedule written as data starts at its start value and is followed in train().
        self._ent_coef_schedule = (
            schedule_from_data(self.ent_coef, "ent_coef") if isinstance(self.ent_coef, dict) else None
        )
        initial = (
            self._ent_coef_schedule(1.0)
            if self._ent_coef_schedule is not None
            else entropy_coefficient(self.ent_coef, "ent_coef", allow_sequence=True)
        )
        if isinstance(self.ent_coef, str):  # tuned per subtask, from the initial value
            self.log_ent_coef = th.full((k,), float(np.log(initial)), device=self.device).requires_grad_(True)
            self.ent_coef_optimizer = th.optim.Adam([self.log_ent_coef], lr=self.lr_schedule(1))
        else:
            values = np.broadcast_to(
                np.asarray(initial, dtype=np.float64), (k,) if np.ndim(initial) == 0 else (len(initial),)
            )
            if values.shape != (k,):
                raise ValueError(f"ent_coef must be a non-negative float or {k} of them, got {self.ent_coef!r}")
            self.ent_coef_tensor = th.as_tensor(values.copy(), dtype=th.float32, device=self.device)
        # Kept by a loaded model (SB3's load restores attributes before calling _setup_model): a
        # resumed run's completion counts continue, as a completion-gated learning rate needs.
        if getattr(self, "_completion_counts", None) is None:
            self._completion_counts = np.zeros(k, dtype=np.int64)  # each option's completions in training
            self._choice_counts = np.zeros(k, dtype=np.int64)  # how often the training adversary chose each
        if getattr(self, "subtask_updates", None) is None:
            self.subtask_updates = np.zeros(k, dtype=np.int64)  # gradient steps each subtask took
        self._update_credit = getattr(self, "_update_credit", 0)
        self.policy.set_precision(resolve_precision(self.precision, self.device, self.policy.features_dim))

    def _create_aliases(self) -> None:
        self.actor = self.policy.actor
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target

    def ent_coef_values(self) -> th.Tensor:
        """The current entropy coefficient of each subtask, ``(K,)`` (no gradient)."""
        if self.log_ent_coef is not None:
            return self.log_ent_coef.detach().exp()
        return self.ent_coef_tensor

    # ------------------------------------------------------------------ the target
    def robust_target(self, batch: MultiTaskBatch, ent_coef: th.Tensor) -> th.Tensor:
        """ROSAC's critic target ``(K, B)`` (paper Section 4.2; the module docstring), clipped by ``target_clip``."""
        return self._robust_target(batch, ent_coef)[0]

    def _robust_target(
        self, batch: MultiTaskBatch, ent_coef: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """The target, the next values ``(K, B)`` it bootstraps, and each completing row's minimiser ``(M,)``.

        The minimiser is the next subtask whose value the min took (``None`` without completing
        rows, or with ``next_value="uniform"``).
        """
        with th.no_grad():
            policy = self.policy
            features = policy.features(batch.next_observations)  # (K, B, d)
            b = features.shape[1]
            minimiser = None
            if batch.completed_index.numel():
                # Candidate k of every completing row goes through subtask k's networks, in the same
                # pass as the next states (or, with a target actor, in a pass of their own): (K, B + M, d).
                candidates = policy.features(batch.candidate_observations).transpose(0, 1)
                if policy.actor_target is None:
                    values = policy.soft_value(th.cat([features, candidates], dim=1), ent_coef)
                    next_v, candidate_v = values[:, :b], values[:, b:]
                else:
                    next_v = policy.soft_value(features, ent_coef)
                    candidate_v = policy.soft_value(candidates, ent_coef, actor=policy.actor_target)
                if self.next_value == "uniform":  # ROSAC_a as in the authors' code: a random allowed next subtask
                    chosen = th.multinomial(batch.candidate_allowed.float(), 1).squeeze(1)
                    jump_v = candidate_v[chosen, th.arange(len(chosen), device=chosen.device)]
                else:
                    jump_v, minimiser = candidate_v.masked_fill(~batch.candidate_allowed.T, float("inf")).min(dim=0)
                next_v = next_v.reshape(-1).index_copy(0, batch.completed_index, jump_v)
                next_v = next_v.view_as(batch.rewards)
            else:
                next_v = policy.soft_value(features, ent_coef)
            rewards, terminals = batch.rewards, batch.terminals
            if self.subtask_timeouts != "bootstrap" and batch.subtask_timeouts is not None:
                timed_out = batch.subtask_timeouts > 0
                if self.subtask_timeouts == "pessimistic":
                    next_v = th.where(timed_out, next_v.clamp(max=0.0), next_v)
                else:
                    terminals = th.maximum(terminals, batch.subtask_timeouts)
                if self.failure_reward is not None:
                    rewards = th.where(timed_out, th.full_like(rewards, self.failure_reward), rewards)
            target = rewards + self.gamma * (1.0 - terminals) * next_v
            if self.target_bounds is not None:
                target = target.clamp(*self.target_bounds)
            return target, next_v, minimiser

    # ------------------------------------------------------------------ training
    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """``gradient_steps`` updates of every subtask's critics, actor (and entropy coefficient)."""
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        if isinstance(self.learning_rate, CompletionGatedSchedule):
            self.learning_rate.observe(self.num_timesteps, self._completion_counts)
        self._update_learning_rate(optimizers)
        if self._ent_coef_schedule is not None:
            self.ent_coef_tensor.fill_(float(self._ent_coef_schedule(self._current_progress_remaining)))

        stats: dict[str, list[th.Tensor]] = {key: [] for key in TRAIN_STATISTICS}
        critic_params = list(self.critic.parameters())
        actor_params = list(self.actor.parameters())
        online_params, target_params = self.policy.target_pairs()
        acting_pairs = self.policy.acting_pairs()
        target_entropy = cast(float, self.target_entropy)  # _setup_model resolved "auto" to a float
        ready = None
        if self.update_schedule == "per_subtask":
            # One update of every ready subtask per K calls' worth of gradient steps.
            self._update_credit += gradient_steps
            gradient_steps, self._update_credit = divmod(self._update_credit, self.num_subtasks)
            ready = self.replay_buffer.rows_collected() >= max(self.learning_starts, 1)
            if not ready.any():
                gradient_steps = 0
        for gradient_step in range(gradient_steps):
            batch = self.replay_buffer.sample_subtasks(batch_size)
            weights = batch.weights
            if ready is not None:
                weights = weights * th.as_tensor(ready, dtype=weights.dtype, device=weights.device)
            self.subtask_updates += (weights > 0).cpu().numpy()
            features = self.policy.features(batch.observations)
            actions_pi, log_prob = self.actor.action_log_prob(features)

            if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                ent_coef = self.log_ent_coef.detach().exp()
                per_subtask = -(self.log_ent_coef.view(-1, 1) * (log_prob + target_entropy).detach()).mean(1)
                ent_coef_loss = (per_subtask * weights).sum()
                clear_gradients(self.ent_coef_optimizer)
                ent_coef_loss.backward()
                self.ent_coef_optimizer.step()
                stats["ent_coef_loss"].append(per_subtask.detach())
            else:
                ent_coef = self.ent_coef_tensor
            stats["ent_coef"].append(ent_coef)
            stats["entropy"].append(-log_prob.detach().mean(dim=1))  # the sampled policy's, on the batch

            target, next_v, minimiser = self._robust_target(batch, ent_coef)
            q_values = self.critic(features, batch.actions)  # (n_critics, K, B)
            td = q_values - target.unsqueeze(0)
            critic_per_subtask = 0.5 * td.pow(2).mean(dim=2).sum(dim=0)
            clear_gradients(self.critic.optimizer)
            (critic_per_subtask * weights).sum().backward()
            stats["critic_grad_norm"].append(self._clip_gradients(critic_params))
            adam_step(self.critic.optimizer)
            stats["critic_loss"].append(critic_per_subtask.detach())
            q_abs = q_values.detach().abs()
            stats["q_abs_max"].append(q_abs.amax(dim=(0, 2)))
            stats["q_abs_mean"].append(q_abs.mean(dim=(0, 2)))
            stats["target_q_abs_max"].append(next_v.abs().amax(dim=1))
            stats["target_q_abs_mean"].append(next_v.abs().mean(dim=1))
            stats["robust_target_mean"].append(target.mean(dim=1))
            stats["td_error"].append(td.detach().abs().mean(dim=(0, 2)))
            if minimiser is not None:
                stats["minimiser"].append(th.bincount(minimiser, minlength=self.num_subtasks) / len(minimiser))

            # The actor's loss needs no gradient with respect to the critic's weights.
            for param in critic_params:
                param.requires_grad_(False)
            q_pi = self.critic(features, actions_pi).min(dim=0).values
            actor_per_subtask = (ent_coef.view(-1, 1) * log_prob - q_pi).mean(dim=1)
            if self.mean_action_weight:
                mean_actions = th.tanh(self.actor.distribution(features)[0])
                q_mean = self.critic(features, mean_actions).min(dim=0).values
                actor_per_subtask = actor_per_subtask - self.mean_action_weight * q_mean.mean(dim=1)
            clear_gradients(self.actor.optimizer)
            (actor_per_subtask * weights).sum().backward()
            stats["actor_grad_norm"].append(self._clip_gradients(actor_params))
            adam_step(self.actor.optimizer)
            for param in critic_params:
                param.requires_grad_(True)
            stats["actor_loss"].append(actor_per_subtask.detach())

            if gradient_step % self.target_update_interval == 0:
                self._update_target(online_params, target_params)
                if acting_pairs is not None:
                    self._update_target(*acting_pairs, cast(float, self.policy.acting_actor_tau))

        self._n_updates += gradient_steps
        if gradient_steps:
            self._log_train_stats(stats)

    def _clip_gradients(self, params: Sequence[th.Tensor]) -> th.Tensor:
        """Each subtask's gradient norm ``(K,)`` over ``params`` (stacked ``(S, ...)``, S a multiple of K),
        before it is clipped to ``max_grad_norm`` (where set)."""
        grads = [param.grad for param in params if param.grad is not None]
        k = self.num_subtasks
        if not grads:
            return th.zeros(k, device=self.device)
        squares = th.cat([grad.flatten(1) for grad in grads], dim=1).pow(2).sum(dim=1)  # (S,)
        norms = squares.view(-1, k).sum(dim=0).sqrt()  # stack c * K + k belongs to subtask k
        if self.max_grad_norm is not None:
            scale = (self.max_grad_norm / (norms + 1e-6)).clamp(max=1.0).repeat(len(squares) // k)
            for grad in grads:
                grad.mul_(scale.view(-1, *([1] * (grad.dim() - 1))))
        return norms

    def _update_target(
        self, params: Sequence[th.Tensor], target_params: Sequence[th.Tensor], tau: float | None = None
    ) -> None:
        """Polyak averaging ``target <- (1 - tau) target + tau params`` (``tau``: ``self.tau`` unless given).

        SB3's ``polyak_update``; on the fast path one multi-tensor lerp over all tensors
        (:func:`~robust_options.algos.common._fast.polyak_lerp`), equal to rounding.
        """
        tau = self.tau if tau is None else tau
        if not _fast.polyak_lerp(params, target_params, tau):
            polyak_update(params, target_params, tau)
            _fast.weights_written(target_params)  # polyak_update writes through .data

    def _log_train_stats(self, stats: dict[str, list[th.Tensor]]) -> None:
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        keys = [key for key, values in stats.items() if values]
        # One (keys, K) table and one copy to the host for all of them: per call, not per key.
        means = [stats[key][0] if len(stats[key]) == 1 else th.stack(stats[key]).mean(dim=0) for key in keys]
        table = th.stack([mean.float() for mean in means]).cpu().numpy()
        if not np.isfinite(table).all():
            # On the copy the logger makes anyway: found the update it happened, at no extra cost.
            broken = sorted({key for key, row in zip(keys, table) if not np.isfinite(row).all()})
            raise FloatingPointError(
                f"ROSAC: non-finite training statistics ({', '.join(broken)}) at update {self._n_updates}, "
                f"{self.num_timesteps} env steps: the networks diverged (lower learning_rate, or try the "
                "stabilisers in docs/rosac.md); the last checkpoint is intact"
            )
        for key, per_subtask in zip(keys, table):
            if key == "minimiser":  # shares over next subtasks: no mean over them
                for name, value in zip(self.subtask_names, per_subtask.tolist()):
                    self.logger.record(f"train/minimiser/{name}", value)
                continue
            self.logger.record(f"train/{key}", float(per_subtask.max() if key.endswith("_max") else per_subtask.mean()))
            for name, value in zip(self.subtask_names, per_subtask.tolist()):
                self.logger.record(f"train/{key}/{name}", value)
        for name, completions, choices in zip(self.subtask_names, self._completion_counts, self._choice_counts):
            self.logger.record(f"rollout/completions/{name}", int(completions))
            self.logger.record(f"rollout/adversary_choices/{name}", int(choices))

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1):
        """SB3's exploration, with the per-subtask warm-up of ``update_schedule="per_subtask"`` and
        the episodes ``deterministic_rollouts`` acts deterministically.

        With ``"per_subtask"``, an env whose current subtask has fewer than ``learning_starts`` rows
        of its own in the buffer acts uniformly at random; the others act with the policy. Past its
        warm-up, an env whose episode drew a deterministic rollout acts as ``predict(...,
        deterministic=True)`` does.
        """
        assert self._last_obs is not None
        if self.update_schedule != "per_subtask":
            action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)
            warm = np.full(n_envs, self.num_timesteps < learning_starts)
        else:
            subtask = np.asarray(self._last_obs["subtask"]).reshape(n_envs)
            warm = self.replay_buffer.rows_collected()[subtask] < learning_starts
            all_random = np.iinfo(np.int64).max
            action, buffer_action = super()._sample_action(all_random if warm.all() else 0, action_noise, n_envs)
            if warm.any() and not warm.all():
                random = np.array([self.action_space.sample() for _ in range(n_envs)])
                buffer_action = np.where(warm[:, None], self.policy.scale_action(random), buffer_action)
                action = self.policy.unscale_action(buffer_action)
        if self.deterministic_rollouts:
            chosen = self._deterministic_episode_flags(n_envs) & ~warm
            if chosen.any():
                deterministic, _ = self.predict(self._last_obs, deterministic=True)
                buffer_action = np.where(chosen[:, None], self.policy.scale_action(deterministic), buffer_action)
                action = self.policy.unscale_action(buffer_action)
        return action, buffer_action

    def _deterministic_episode_flags(self, n_envs: int) -> np.ndarray:
        """Which envs' current episodes act deterministically (drawn for all when unknown)."""
        if self._deterministic_episodes is None or len(self._deterministic_episodes) != n_envs:
            self._deterministic_episodes = self._draw_deterministic_episodes(n_envs)
        return self._deterministic_episodes

    def _draw_deterministic_episodes(self, n: int) -> np.ndarray:
        # From torch's generator, which SB3's seeding sets and a run's checkpoint restores.
        return (th.rand(n) < self.deterministic_rollouts).numpy()

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        super()._update_info_buffer(infos, dones)
        flags = self._deterministic_episodes
        if self.deterministic_rollouts and flags is not None and dones is not None and np.any(dones):
            ended = np.flatnonzero(dones)
            flags[ended] = self._draw_deterministic_episodes(len(ended))
        for info in infos:
            if info.get("subtask_completed"):
                self._completion_counts[info["completed_subtask"]] += 1
                if info.get("next_subtask") is not None:
                    self._choice_counts[info["next_subtask"]] += 1

    # ------------------------------------------------------------------ relabelling vs the env's rewards
    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        if self.subtask_functions is not None:
            self._check_relabelled_rewards(buffer_action, new_obs, reward, dones, infos)
        normalizer = self.policy.observation_normalizer
        if normalizer is not None:
            # The buffer keeps raw observations (relabelling reads them); the policy normalises.
            normalizer.update(np.asarray(cast("dict[str, np.ndarray]", new_obs)["observation"], dtype=np.float64))
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    def _check_relabelled_rewards(
        self,
        buffer_action: np.ndarray,
        new_obs: Any,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Stop relabelling (or refuse) when the env's rewards are not those ``subtask_functions`` recompute."""
        last = self._last_obs if self._vec_normalize_env is None else self._last_original_obs
        assert isinstance(last, dict) and self.subtask_functions is not None
        next_observation = np.array(new_obs["observation"], copy=True)
        crashed = np.zeros(len(infos), dtype=bool)
        for i, info in enumerate(infos):
            completed = bool(info.get("subtask_completed", False))
            if completed:
                next_observation[i] = info["completion_observation"]
            elif dones[i] and "terminal_observation" in info:
                next_observation[i] = info["terminal_observation"]["observation"]
            crashed[i] = bool(dones[i]) and not info.get("TimeLimit.truncated", False) and not completed
        recomputed = np.asarray(
            self.subtask_functions.reward(
                np.asarray(last["observation"]),
                buffer_action,
                next_observation,
                crashed,
                np.asarray(last["subtask"]).reshape(-1),
            ),
            dtype=np.float32,
        )
        stored = np.asarray(reward, dtype=np.float32).reshape(-1)
        if not np.isfinite(stored).all():
            return  # the replay buffer refuses it, saying so (an infinite one matched any tolerance here)
        # np.allclose's test (equal infinities too), without its per-call overhead: once per env step.
        if recomputed.shape == stored.shape and bool(
            np.all((recomputed == stored) | (np.abs(recomputed - stored) <= 1e-5 + 1e-5 * np.abs(stored)))
        ):
            return
        message = (
            f"the env's rewards {stored.tolist()} differ from those its subtask_functions give "
            f"{recomputed.tolist()} (a reward wrapper?), so relabelled training rewards would ignore them"
        )
        if self.relabel is True or self.replay_buffer is None or self.replay_buffer.size() > 0:
            raise ValueError(f"relabel: {message}; pass relabel=False to train on the env's own rewards")
        warnings.warn(f"relabel='auto': {message}; relabelling is turned off", UserWarning, stacklevel=3)
        self.subtask_functions = None
        self.replay_buffer.subtask_functions = None
        self.replay_buffer_kwargs = {**self.replay_buffer_kwargs, "subtask_functions": None}

    # ------------------------------------------------------------------ the exploration adversary
    def exploration_adversary(self, snapshot: bool = False) -> EpsilonGreedyAdversary:
        """The epsilon-greedy adversary on the current values (a picklable snapshot if ``snapshot``)."""
        values = PolicySnapshot(self.policy, self.ent_coef_values()) if snapshot else _LiveValues(self)
        return EpsilonGreedyAdversary(values, self.adversary_epsilon)

    def _install_adversary(self) -> None:
        assert self.env is not None
        base = self.env
        while isinstance(base, VecEnvWrapper):
            base = base.venv
        self._adversary_is_snapshot = not isinstance(base, DummyVecEnv)
        self._exploration_adversary = self.exploration_adversary(snapshot=self._adversary_is_snapshot)
        self.env.env_method("set_adversary", self._exploration_adversary)
        self._last_adversary_sync = self.num_timesteps

    def _setup_learn(self, *args: Any, **kwargs: Any):
        reset = self._last_obs is None or kwargs.get("reset_num_timesteps", args[2] if len(args) > 2 else True)
        total_timesteps, callback = super()._setup_learn(*args, **kwargs)
        if reset:  # the envs start new episodes: their deterministic_rollouts draws are made anew
            self._deterministic_episodes = None
        self._install_adversary()
        return total_timesteps, callback

    def _on_step(self) -> None:
        super()._on_step()
        if self._adversary_is_snapshot and self.num_timesteps - self._last_adversary_sync >= self.adversary_sync_freq:
            self._install_adversary()

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """Replace the training env (same spaces), re-reading its multi-task structure."""
        super().set_env(env, force_reset=force_reset)
        self._read_env_structure(self.env)  # type: ignore[arg-type]
        self.replay_buffer.successors = self.successors
        self.replay_buffer.subtask_functions = self.subtask_functions

    # ------------------------------------------------------------------ SB3 plumbing
    def learn(
        self,
        total_timesteps: int,
        callback=None,
        log_interval: int = 4,
        tb_log_name: str = "ROSAC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ):
        """Train for ``total_timesteps`` env steps (SB3's ``learn``)."""
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        # _ent_coef_schedule: _setup_model rebuilds it from ent_coef (data) on load.
        excluded = ["actor", "critic", "critic_target", "_exploration_adversary", "_ent_coef_schedule"]
        return [*super()._excluded_save_params(), *excluded]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        # SAC's layout: the policy, both optimisers and the entropy coefficient(s) (tuned or fixed).
        # The marker entry makes SB3's own SAC.load refuse a ROSAC file (see _FileMarker).
        state_dicts = ["ROSAC_file__load_it_with_ROSAC_load", "policy", "actor.optimizer", "critic.optimizer"]
        if self.ent_coef_optimizer is not None:
            return [*state_dicts, "ent_coef_optimizer"], ["log_ent_coef"]
        return state_dicts, ["ent_coef_tensor"]

    def set_parameters(self, load_path_or_dict: Any, exact_match: bool = True, device: Any = "auto") -> None:
        """SB3's ``set_parameters``; files saved before ROSAC's zips held their marker entry load too."""
        if isinstance(load_path_or_dict, dict):
            load_path_or_dict = {"ROSAC_file__load_it_with_ROSAC_load": {}, **load_path_or_dict}
        super().set_parameters(load_path_or_dict, exact_match=exact_match, device=device)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False):
        """SB3's ``predict``, on Dict observations with ``observation`` and ``subtask`` (the multi-task contract)."""
        if isinstance(observation, tuple):
            # Passed on as it is, for SB3's "mixing Gym API" error.
            return super().predict(cast(Any, observation), state, episode_start, deterministic)
        if not isinstance(observation, dict) or "subtask" not in observation or "observation" not in observation:
            keys = sorted(observation) if isinstance(observation, dict) else type(observation).__name__
            raise ValueError(
                f"observation must be a dict with 'observation' and 'subtask' entries (the multi-task contract), "
                f"got {keys}"
            )
        return super().predict(observation, state, episode_start, deterministic)

    def save(self, path: Any, exclude: Any = None, include: Any = None) -> None:
        """SB3's ``save``, recording the class so that ``load`` refuses another algorithm's file."""
        self.robust_options_class = type(self).__name__
        self.format_version = FORMAT_VERSION
        super().save(path, exclude=exclude, include=include)

    @classmethod
    def load(cls, path: Any, env: GymEnv | None = None, device: th.device | str = "auto", **kwargs: Any):  # type: ignore[override]
        """SB3's ``load``, refusing another algorithm's file or format; with ``env``, its structure is re-read.

        SB3's ``load`` restores the saved env's successors and relabelling functions over what the
        constructor read from ``env``; training on ``env`` needs its own.
        """
        check_saved_model(path, cls.__name__, format_version=FORMAT_VERSION)
        model = super().load(path, env=env, device=device, **kwargs)
        check_finite_parameters(model.policy, path)
        if model.env is not None:
            model._read_env_structure(model.env)
            model.replay_buffer.successors = model.successors
            model.replay_buffer.subtask_functions = model.subtask_functions
        return model

    def load_replay_buffer(self, path: Any, truncate_last_traj: bool = True) -> None:
        """Load a replay buffer saved by a ROSAC model on the same env (refused otherwise, naming ``path``)."""
        from stable_baselines3.common.save_util import load_from_pkl

        buffer = load_from_pkl(path, self.verbose)
        if not isinstance(buffer, MultiTaskReplayBuffer):
            raise ValueError(f"path: {path} holds a {type(buffer).__name__}; ROSAC needs a MultiTaskReplayBuffer")
        if buffer.observation_space != self.observation_space or buffer.action_space != self.action_space:
            raise ValueError(
                f"path: the replay buffer in {path} was filled on another env (observation space "
                f"{buffer.observation_space}, action space {buffer.action_space}; this model's: "
                f"{self.observation_space}, {self.action_space})"
            )
        buffer.device = self.device
        buffer.successors = self.successors
        buffer.subtask_functions = self.subtask_functions
        self.replay_buffer = buffer


class ROSAC_a(ROSAC):
    """The paper's ablation ROSAC_a: ROSAC with a uniformly random training adversary (``adversary_epsilon=1``).

    Args:
        next_value: the value of the next subtask in the critic target of a completing step.
            ``"min"`` (default, the paper's text: Section 5, the ablation of Figure 5): the minimum
            over the allowed next subtasks, as ROSAC. ``"uniform"``: the value of one allowed next subtask drawn
            uniformly at random (afresh each time the row is sampled), as the authors' code ran
            its ablation (keyshor/rosac, ``hybrid_gym/train/reward_funcs.py``,
            ``ValueBasedReward.compute_value`` with ``adversary=False``, i.e. without the ``-z``
            flag of ``hybrid_gym/util/io.py``).

    Other arguments are :class:`ROSAC`'s.
    """

    def __init__(
        self,
        policy: str | type[MultiTaskPolicy],
        env: GymEnv | str | None,
        adversary_epsilon: float = 1.0,
        next_value: str = "min",
        **kwargs: Any,
    ) -> None:
        if next_value not in NEXT_VALUES:
            raise ValueError(f"next_value must be one of {NEXT_VALUES}, got {next_value!r}")
        self.next_value = next_value
        super().__init__(policy, env, adversary_epsilon=adversary_epsilon, **kwargs)
