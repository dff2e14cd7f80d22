"""AROSAC (paper, Algorithm 3) and its baselines DAGGER and NAIVE: one SAC per subtask, trained in parallel.

Each iteration of :class:`AROSAC`:

1. freezes a value estimate V~ from the current actors and target critics of every subtask
   (``V~(o, k) = min_i Q_targ_i(o, a~; k) - alpha_k log pi_k(a~ | o)``, ``a~ ~ pi_k``);
2. trains every subtask's SAC for ``steps_per_iteration`` steps on its subtask MDP ``M_sigma^V~``
   (:class:`~robust_options.envs.wrappers.SubtaskMDP`), all subtasks in parallel
   (:mod:`robust_options.algos.arosac.parallel`): an episode ends at completion, paying the env's reward
   (completion bonus B included) plus ``gamma * min over allowed sigma' of V~(s''_sigma', sigma')``,
   or at a crash, and is truncated at the subtask time limit;
3. copies the trained weights into the stacked :class:`~robust_options.algos.rosac.policies.MultiTaskPolicy`
   (so ``predict``, V~, save/load and the evaluation code work as for ROSAC), then runs
   ``n_rollouts`` whole-task rollouts of the options against a uniformly random adversary and
   adds the state where each subtask started to that subtask's initial-state set D (DAgger
   aggregation); resets of the subtask MDPs draw from D with probability ``initial_state_mix``,
   else from the env's start distribution.

:class:`DAGGER` is the same with the plain completion reward; :class:`NAIVE` has the plain reward,
no D and no rollouts, and starts every episode from the env's hand-chosen distribution
(``env.unwrapped.sample_naive_initial_state``).

Design decisions:

* **One SAC per subtask for the whole run.** Algorithm 3 initialises the networks and one replay
  buffer per subtask once and keeps them across iterations; so does this code: each subtask's SB3
  ``SAC`` (networks, target networks, Adam state, replay buffer) lives in a long-lived worker
  (subtask ``k`` on worker ``k % n_workers``) and is never shipped. At the start of an iteration
  the stored completing steps are relabelled with the new frozen V~
  (``relabel_completions=True``), so the buffer holds samples of the current subtask MDP.
* **Determinism.** The training of subtask ``k`` in iteration ``i`` is seeded from
  ``(seed, i, k)`` and runs on one thread, and the rollouts from ``(seed, i)``; the result is the
  same for 1 or more workers and for every backend.
* **Env steps** (``num_timesteps``) count every environment transition used for training: the
  SAC steps of all subtasks plus the whole-task rollout steps that feed D.
* **Callbacks** get what SB3's ``collect_rollouts`` gives them, once the iteration has finished:
  ``callback.on_step()`` once per env step, with ``num_timesteps`` counted up to that step and
  that step's ``new_obs``, ``rewards``, ``dones``, ``infos`` in ``callback.locals`` (every
  subtask's steps in turn, then the D rollouts'). The networks they see are the iteration's final
  ones, trained on all of its steps: :attr:`trained_timesteps` says how many, and
  :attr:`at_resumable_point` is True only on the iteration's last step. So the library's
  evaluation callback and the run layer's checkpoints wait for that step and are stamped with it
  (a learning curve never shows networks at fewer env steps than they learnt from, and an
  evaluation that fell due twice in one iteration is made once). A callback returning ``False``
  stops training there; ``num_timesteps`` still counts the whole iteration.
* **Saving.** ``save`` stores every subtask's networks (the MultiTaskPolicy), D, the entropy
  coefficients, every subtask SAC's optimiser states, the counters and the file format
  (:data:`FORMAT_VERSION`: ``load`` refuses a file of another); a loaded (or ``close()``d, or
  ``set_env``) model resumes from them. Like SB3 it leaves the replay buffers out
  (``save_replay_buffer``/``load_replay_buffer`` carry them through the workers).
"""

from __future__ import annotations

import copy
import dataclasses
import io
import os
import pathlib
import pickle
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, TypeVar, cast

import cloudpickle
import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

from robust_options._validation import (
    check_finite_parameters,
    check_saved_model,
    discount,
    entropy_coefficient,
    non_negative,
    positive,
    positive_int,
    probability,
)
from robust_options._validation import seed as seed_check
from robust_options._validation import target_entropy as target_entropy_check
from robust_options.algos.arosac.parallel import BACKENDS, Backend, RayBackend, make_backend
from robust_options.algos.arosac.subtask_training import (
    PolicySpec,
    TrainerConfig,
    load_multitask_weights,
    multitask_weights,
    value_payload,
)
from robust_options.algos.common.device import check_precision
from robust_options.algos.rosac.policies import MultiTaskPolicy, check_multitask_spaces
from robust_options.algos.rosac.rosac import GENERIC_HYPERPARAMETERS as ROSAC_GENERIC_HYPERPARAMETERS
from robust_options.algos.rosac.rosac import PAPER_HYPERPARAMETERS, env_id
from robust_options.envs.core import get_multitask_env, require_naive_start
from robust_options.eval.rollouts import EnvPool, EpisodeRequest, run_episodes

__all__ = ["AROSAC", "AROSAC_HYPERPARAMETERS", "DAGGER", "NAIVE", "EnvFactory", "WorkerReplayBuffers"]

SelfAROSAC = TypeVar("SelfAROSAC", bound="AROSAC")

# The paper's SAC settings for AROSAC, DAGGER and NAIVE are ROSAC's (one table, in rosac.py):
# ROSAC's batch is per subtask too, so it is each subtask SAC's batch. ``learning_starts`` is left
# out: here it counts each subtask's own steps, and AROSAC's default is its own.
_SETTINGS = ("learning_rate", "ent_coef", "batch_size", "net_arch")
AROSAC_HYPERPARAMETERS: dict[str, dict[str, Any]] = {
    env: {key: settings[key] for key in _SETTINGS} for env, settings in PAPER_HYPERPARAMETERS.items()
}
# Other envs: SB3's SAC defaults.
GENERIC_HYPERPARAMETERS: dict[str, Any] = {key: ROSAC_GENERIC_HYPERPARAMETERS[key] for key in _SETTINGS}

#: The layout of the files AROSAC, DAGGER and NAIVE save (recorded in each as ``format_version``);
#: ``load`` refuses a file of another. Raise it whenever a saved attribute changes meaning or goes, or a
#: pickled class path changes (2: the classes moved into ``robust_options.algos.arosac`` and ``rosac``).
FORMAT_VERSION = 2

# Roles in the seed derivation, so no two uses of the base seed share a stream.
_SEED_SAC_INIT, _SEED_TRAIN, _SEED_ROLLOUT = 0, 1, 2


def derived_seed(seed: int, *key: int) -> int:
    """A 32-bit seed for one use of the base ``seed`` (e.g. ``(role, iteration, subtask)``)."""
    return int(np.random.SeedSequence(entropy=int(seed), spawn_key=tuple(int(k) for k in key)).generate_state(1)[0])


class EnvFactory:
    """Builds fresh copies of the multi-task env, in this process or a worker's; picklable.

    Made from an env id (``gym.make(env_id, **kwargs)`` in each process) or from an env instance
    (a pickled copy of the env with its Gymnasium wrappers, so wrappers, constructor arguments and
    later attribute changes all carry over).
    """

    def __init__(self, env_id: str | None = None, kwargs: dict[str, Any] | None = None, prototype: bytes | None = None):
        if (env_id is None) == (prototype is None):
            raise ValueError("EnvFactory needs exactly one of env_id and prototype")
        self.env_id = env_id
        self.kwargs = dict(kwargs or {})
        self.prototype = prototype

    @classmethod
    def from_env(cls, env: GymEnv | str) -> EnvFactory:
        """A factory for ``env``: an env id, a multi-task env (wrapped or not), or a ``DummyVecEnv`` of one."""
        if isinstance(env, str):
            return cls(env_id=env)
        if isinstance(env, DummyVecEnv):
            return cls.from_env(env.envs[0])
        if isinstance(env, VecEnv):
            spec = env.get_attr("spec", indices=[0])[0]
            if spec is None:
                raise TypeError("env: a VecEnv other than DummyVecEnv needs registered envs (made by gym.make)")
            # gym.make(id, max_episode_steps=N) keeps N out of spec.kwargs: the copies take the
            # env's own cap (-1: lifted, as make(id, max_episode_steps=-1) did).
            kwargs = dict(spec.kwargs)
            if "max_episode_steps" not in kwargs:
                cap = env.get_attr("max_episode_steps", indices=[0])[0]
                kwargs["max_episode_steps"] = -1 if cap is None else int(cap)
            return cls(env_id=spec.id, kwargs=kwargs)
        if not isinstance(env, gym.Env):
            raise TypeError(f"env must be an env id, a gymnasium env or a VecEnv, got {type(env).__name__}")
        get_multitask_env(env)
        try:
            # The env with its wrappers (cloudpickle: wrappers often hold lambdas), so the workers
            # train on what the user passed: a reward wrapper reaches every subtask's SAC.
            prototype = cloudpickle.dumps(env)
        except Exception as error:
            raise TypeError(
                f"env: could not copy {type(env).__name__} for the workers ({error}); pass an env id instead"
            ) from error
        return cls(prototype=prototype)

    def __call__(self) -> gym.Env:
        """A new env."""
        if self.env_id is not None:
            import robust_options  # noqa: F401  (registers the envs in a fresh process)

            return gym.make(self.env_id, **self.kwargs)
        assert self.prototype is not None  # __init__ takes exactly one of env_id and prototype
        return pickle.loads(self.prototype)

    def __repr__(self) -> str:
        return f"EnvFactory(env_id={self.env_id!r})" if self.env_id else "EnvFactory(<copy of an env>)"


def _default_workers(num_subtasks: int) -> int:
    """Local processes by default: one per subtask, unless there is a single CPU.

    Not ``min(K, CPUs)``: with more subtasks than cores, a worker per core leaves cores idle while
    some train their last subtask, whereas a process per subtask keeps every core busy
    (``docs/arosac.md``, Benchmarks).
    """
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return 1 if cpus <= 1 else max(1, num_subtasks)


_POLICY_KWARGS = frozenset({"net_arch", "activation_fn", "n_critics", "optimizer_class", "optimizer_kwargs"})


def check_train_freq(train_freq: Any) -> int | tuple[int, str]:
    """``train_freq`` in SB3's forms: a positive int, or ``(positive int, "step" | "episode")``."""
    if isinstance(train_freq, (tuple, list)):
        if len(train_freq) != 2 or train_freq[1] not in ("step", "episode"):
            raise ValueError(f"train_freq must be an int or (int, 'step' | 'episode'), got {train_freq!r}")
        return (positive_int(train_freq[0], "train_freq"), str(train_freq[1]))
    return positive_int(train_freq, "train_freq")


def _checked_ent_coef(ent_coef: Any) -> float | str:
    entropy_coefficient(ent_coef, "ent_coef")  # refused now; _setup_model reads its initial value
    return cast("float | str", ent_coef)


# AROSAC's arguments that are TrainerConfig fields: the field each fills and its check (which names
# the argument). __init__ and load(path, batch_size=...) both go through it.
_CONFIG_ARGUMENTS: dict[str, tuple[str, Callable[[Any], Any]]] = {
    "initial_state_mix": ("mix", lambda value: probability(value, "initial_state_mix")),
    "batch_size": ("batch_size", lambda value: positive_int(value, "batch_size")),
    "ent_coef": ("ent_coef", _checked_ent_coef),
    "buffer_size": ("buffer_size", lambda value: positive_int(value, "buffer_size")),
    "learning_starts": ("learning_starts", lambda value: positive_int(value, "learning_starts", minimum=0)),
    "random_steps": ("random_steps", lambda value: positive_int(value, "random_steps", minimum=0, allow_none=True)),
    "tau": ("tau", lambda value: probability(value, "tau", open_low=True)),
    "gamma": ("gamma", lambda value: discount(value, "gamma")),
    "train_freq": ("train_freq", check_train_freq),
    "gradient_steps": ("gradient_steps", lambda value: positive_int(value, "gradient_steps")),
    "target_entropy": ("target_entropy", target_entropy_check),
    "relabel_completions": ("relabel_completions", bool),
    "env_completion_bonus": ("env_completion_bonus", bool),
    "precision": ("precision", check_precision),
}


def _config_fields(arguments: Mapping[str, Any]) -> dict[str, Any]:
    """The :class:`TrainerConfig` fields of AROSAC's setting ``arguments`` (``initial_state_mix``: ``mix``), checked."""
    return {_CONFIG_ARGUMENTS[name][0]: _CONFIG_ARGUMENTS[name][1](value) for name, value in arguments.items()}


def _is_policy(policy: Any) -> bool:
    return (isinstance(policy, str) and policy in AROSAC.policy_aliases) or (
        isinstance(policy, type) and issubclass(policy, BasePolicy)
    )


class AROSAC(BaseAlgorithm):
    """Asynchronous Robust Option SAC (paper, Algorithm 3), with SB3's API; see the module docstring.

    ``AROSAC("MultiTaskPolicy", env, ...)`` as any SB3 algorithm.

    Args:
        policy: ``"MultiTaskPolicy"`` (or a subclass of :class:`MultiTaskPolicy`).
        env: a multi-task env with a Box action space: an instance (trained through its Gymnasium
            wrappers), an id, or a VecEnv of one env. A ``DummyVecEnv`` is unwrapped to its env;
            another VecEnv is rebuilt in each worker from its registered id and kwargs (wrappers
            added after ``gym.make`` do not travel: pass the env itself to keep them). VecEnv
            wrappers (``VecNormalize``, ``VecFrameStack``...) are refused: the workers step their
            own copies of the env, outside any VecEnv.
        steps_per_iteration: N, SAC steps per subtask per iteration (paper: 10,000).
        n_workers: parallel workers (default: one process per subtask on a machine with more than
            one CPU, ``min(K, cluster CPUs)`` for Ray, 1 for ``"sequential"``). Results do not
            depend on it.
        backend: ``"process"`` (local processes), ``"ray"`` (a Ray cluster) or ``"sequential"``
            (in this process); see :mod:`robust_options.algos.arosac.parallel`.
        n_rollouts: whole-task rollouts against a random adversary after each iteration, whose
            subtask start states grow D (paper: 100).
        initial_state_mix: probability that a subtask MDP's reset draws from D (paper: 0.75).
        learning_rate: a constant or a schedule of the progress remaining (SB3's convention), read
            once per iteration at the progress the iteration starts from and held for that
            iteration's SAC steps; ``None`` takes the paper's values for the registered benchmark
            envs (:data:`AROSAC_HYPERPARAMETERS`), else SB3's SAC defaults (so do ``batch_size``
            and ``ent_coef``).
        batch_size: each subtask SAC's.
        ent_coef: a float or ``"auto"``/``"auto_<init>"``.
        buffer_size: each subtask SAC's (SB3's name and form; so are the next five).
        learning_starts: counted in each subtask's own steps, once.
        random_steps: each subtask acts uniformly at random for its first this many steps (once),
            training from ``learning_starts`` on; ``None`` (default): until ``learning_starts``,
            SB3's rule. The authors act at random for 10,000 (``start_steps``, the whole first
            iteration) and update from 1,000 (``update_after``; keyshor/rosac, ``hybrid_gym/rl/sac/sac.py``).
        tau: the target networks' soft-update rate.
        gamma: the discount.
        train_freq: an int or ``(n, "step" | "episode")``.
        gradient_steps: gradient steps per update.
        target_entropy: the entropy target of ``ent_coef="auto"``.
        relabel_completions: recompute the stored completion rewards with each new frozen V~.
        rollout_deterministic: act with the mean action in the D rollouts (default: sampled, as the
            options explore; each rollout draws its own noise stream).
        env_completion_bonus: pay the env's completion bonus B at completions in the subtask MDPs
            (default). ``False`` is the authors' DAGGER and NAIVE, whose subtask rewards hold no
            bonus (keyshor/rosac, ``hybrid_gym/train/reward_funcs.py``: only the value-based reward
            of ``-dynamic_rew`` runs adds one).
        ent_coef_decay: subtracted from a fixed ``ent_coef`` at the start of every iteration, never
            below ``min_ent_coef``. Default 0: constant. The authors'
            code (keyshor/rosac, ``hybrid_gym/rl/sac/sac.py``, ``train``) does
            ``alpha = max(min_alpha, alpha - alpha_decay)`` once per iteration with
            ``alpha_decay=0.0003, min_alpha=0.03`` (``test/rooms/cegrl.py``, ``test/f110_turn/cegrl.py``).
        min_ent_coef: the floor of the decayed ``ent_coef``.
        rollout_max_subtasks: end each D rollout after this many completed subtasks (default
            ``None``: the env's own episode end). The authors stop them after 5 on Rooms and 20 on
            F1/10th (``max_jumps``; keyshor/rosac, ``test/rooms/cegrl.py``, ``test/f110_turn/cegrl.py``,
            used by ``random_selector_eval`` in ``hybrid_gym/train/cegrl.py``).
        precision: of the first layers' products (the ones with the observation) while each
            subtask's SAC trains: ``"fp32"`` (default), ``"bf16"`` (float32 weights, gradients,
            optimiser state, losses and targets; acting is always float32) or ``"auto"`` (bf16 where
            the worker's CPU multiplies bfloat16 natively and the observation has at least 256
            features, else fp32; see :func:`~robust_options.algos.common.device.resolve_precision`).
            Each worker resolves ``"auto"`` on its own CPU, so on a mixed Ray cluster ``"fp32"``
            keeps the results independent of where a subtask trains (``docs/arosac.md``, Precision).
        ray_address: the Ray cluster for ``backend="ray"`` (``None``: see
            :class:`~robust_options.algos.arosac.parallel.RayBackend`).
        policy_kwargs: ``net_arch`` (default: the paper's hidden sizes for the env),
            ``activation_fn``, ``n_critics``, ``optimizer_class``, ``optimizer_kwargs`` (each
            subtask SAC's optimiser).
        seed: the base seed (``None``: drawn at random, then fixed and saved).
        device: of the MultiTaskPolicy in this process (``"auto"``: a GPU if there is one); the
            workers always train on the CPU.

    Replay buffers: each subtask's lives in its worker. ``save_replay_buffer(path)`` gathers them
    into one pickle (a list, subtask order) and ``load_replay_buffer(path)`` gives them back to the
    workers (now, or when they start), so ``CheckpointCallback(save_replay_buffer=True)`` works;
    ``replay_buffer`` is a handle to them (``None`` before the workers start).

    Settings: :attr:`config` (a :class:`~robust_options.algos.arosac.subtask_training.TrainerConfig`) is where
    the subtask SACs' settings are: ``model.config.batch_size``, ``model.config.gamma``,
    ``model.config.mix`` (``initial_state_mix``) and so on; its network fields come from
    ``policy_kwargs``. :meth:`trainer_config` is that config at the current iteration's learning rate.
    ``AROSAC.load(path, batch_size=64)`` (SB3's keyword form) changes the loaded config.

    What SB3 offers and AROSAC refuses, by design: several envs (``VecEnv.num_envs > 1``: every
    subtask already trains on its own env), action noise and gSDE.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MultiTaskPolicy": MultiTaskPolicy}
    policy: MultiTaskPolicy
    _env_factory: EnvFactory | None
    #: the completion reward of the subtask MDPs: "robust" (+ gamma * min V~) or "plain".
    completion_bonus: ClassVar[str] = "robust"
    #: where subtask MDP episodes start: "env" (D mixed with the env's distribution) or "naive".
    start_distribution: ClassVar[str] = "env"
    #: a checkpoint taken :attr:`at_resumable_point` resumes exactly as the uninterrupted run goes on
    #: (the run layer asks): it holds the networks, D, the entropy coefficients, the iteration count
    #: and each subtask SAC's optimiser states and step counters (``training_states``), the replay
    #: buffers go with it (``save_replay_buffer``), and every iteration reseeds its SACs and starts
    #: fresh episodes. ``load`` reads only files of the current format, which hold all of this.
    saves_all_training_state: ClassVar[bool] = True

    def __init__(
        self,
        policy: str | type[MultiTaskPolicy],
        env: GymEnv | str | None,
        steps_per_iteration: int = 10_000,
        n_workers: int | None = None,
        backend: str = "process",
        n_rollouts: int = 100,
        initial_state_mix: float = 0.75,
        learning_rate: float | Schedule | None = None,
        batch_size: int | None = None,
        ent_coef: float | str | None = None,
        buffer_size: int = 1_000_000,
        learning_starts: int = 1_000,
        random_steps: int | None = None,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        target_entropy: float | str = "auto",
        relabel_completions: bool = True,
        rollout_deterministic: bool = False,
        env_completion_bonus: bool = True,
        ent_coef_decay: float = 0.0,
        min_ent_coef: float = 0.0,
        rollout_max_subtasks: int | None = None,
        precision: str = "fp32",
        ray_address: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        self._refuse_policy_and_env(policy, env)
        defaults = AROSAC_HYPERPARAMETERS.get(env_id(env) or "", GENERIC_HYPERPARAMETERS)
        learning_rate = defaults["learning_rate"] if learning_rate is None else learning_rate
        if not callable(learning_rate):
            learning_rate = positive(learning_rate, "learning_rate")  # else a schedule, which SB3 calls
        source = env
        super().__init__(
            cast("str | type[BasePolicy]", policy),  # _refuse_policy_and_env admitted it
            env,
            learning_rate=learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=False,
            seed=seed,
            supported_action_spaces=(spaces.Box,),
        )
        self._set_iterations(steps_per_iteration, n_rollouts, backend, n_workers, ray_address)
        self._set_rollouts_and_decay(rollout_deterministic, ent_coef_decay, min_ent_coef, rollout_max_subtasks)
        self._set_policy_kwargs(defaults["net_arch"])
        settings = dict(
            initial_state_mix=initial_state_mix,
            batch_size=defaults["batch_size"] if batch_size is None else batch_size,
            ent_coef=defaults["ent_coef"] if ent_coef is None else ent_coef,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            random_steps=random_steps,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            target_entropy=target_entropy,
            relabel_completions=relabel_completions,
            env_completion_bonus=env_completion_bonus,
            precision=precision,
        )
        #: The subtask SACs' settings, their one store (``model.config.batch_size`` ...).
        self.config = TrainerConfig(
            bonus=self.completion_bonus,
            start=self.start_distribution,
            # The schedule's start; trainer_config() gives each iteration its own value.
            learning_rate=float(learning_rate(1.0)) if callable(learning_rate) else learning_rate,
            **_config_fields(settings),
            **TrainerConfig.network_fields(self.policy_kwargs),
        )
        self._check_ent_coef_decay()
        if self.seed is None:
            self.seed = int(np.random.SeedSequence().generate_state(1)[0])
        self.seed = seed_check(self.seed, "seed", allow_none=True)
        self._reset_run_state()
        if self.env is not None:
            assert source is not None  # SB3 sets self.env from a given env only
            check_multitask_spaces(self.observation_space, self.action_space)
            self._env_factory = EnvFactory.from_env(source)
            self._check_env()
        if _init_setup_model:
            self._setup_model()

    def _refuse_policy_and_env(self, policy: Any, env: Any) -> None:
        """Refuse a policy other than a MultiTaskPolicy and envs the workers cannot copy (VecEnv wrappers, several)."""
        if not _is_policy(policy):
            raise TypeError(
                f"policy must be 'MultiTaskPolicy' or a MultiTaskPolicy subclass (SB3's order: "
                f"{type(self).__name__}('MultiTaskPolicy', env, ...)), got {policy!r}"
            )
        if isinstance(env, VecEnvWrapper):
            raise ValueError(
                f"env: {type(self).__name__}'s workers step their own copies of the env outside any VecEnv, so "
                f"{type(env).__name__} (e.g. VecNormalize) cannot apply; wrap the Gymnasium env instead"
            )
        if isinstance(env, VecEnv) and env.num_envs != 1:
            raise ValueError(
                f"env: {type(self).__name__} takes one env (its workers make their own), got {env.num_envs}"
            )

    def _set_iterations(
        self, steps_per_iteration: int, n_rollouts: int, backend: str, n_workers: int | None, ray_address: str | None
    ) -> None:
        """Check and keep the iteration's size (N steps, D's rollouts) and where the subtasks train."""
        self.steps_per_iteration = positive_int(steps_per_iteration, "steps_per_iteration")
        self.n_rollouts = positive_int(n_rollouts, "n_rollouts", minimum=0)
        if self.start_distribution == "naive" and self.n_rollouts:
            raise ValueError(f"n_rollouts: {type(self).__name__} has no initial-state set D, so it takes no rollouts")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.backend = backend
        self.n_workers = positive_int(n_workers, "n_workers", allow_none=True)
        self.ray_address = ray_address

    def _set_rollouts_and_decay(
        self, rollout_deterministic: bool, ent_coef_decay: float, min_ent_coef: float, rollout_max_subtasks: int | None
    ) -> None:
        """Check and keep the D rollouts' options and the entropy coefficient's decay."""
        self.rollout_deterministic = bool(rollout_deterministic)
        self.ent_coef_decay = non_negative(ent_coef_decay, "ent_coef_decay")
        self.min_ent_coef = non_negative(min_ent_coef, "min_ent_coef")
        self.rollout_max_subtasks = positive_int(rollout_max_subtasks, "rollout_max_subtasks", allow_none=True)

    def _set_policy_kwargs(self, net_arch: list[int]) -> None:
        """``policy_kwargs`` with the env's default ``net_arch``; refused with keys the subtask SACs do not take."""
        self.policy_kwargs = dict(self.policy_kwargs)
        self.policy_kwargs.setdefault("net_arch", list(net_arch))
        unknown = set(self.policy_kwargs) - _POLICY_KWARGS
        if unknown:
            raise ValueError(f"policy_kwargs: unknown keys {sorted(unknown)}; allowed are {sorted(_POLICY_KWARGS)}")

    def _reset_run_state(self) -> None:
        """The run's state before its first iteration (a saved model restores it) and the process-local state."""
        self.iteration = 0
        #: env steps the current networks were trained on (the last iteration's end).
        self.trained_timesteps = 0
        self.initial_states: list[list[Any]] | None = None
        self.ent_coef_values: np.ndarray | None = None
        #: per subtask, its SAC's optimiser states after the last iteration (saved; resumed from).
        self.training_states: list[dict[str, Any] | None] | None = None
        self.iteration_log: list[dict[str, Any]] = []
        self.subtask_names: tuple[str, ...] | None = None
        self._backend: Backend | None = None
        self._pending_buffers: list[Any] | None = None  # loaded before the workers started
        self._rollout_pool: Any = None  # an EnvPool of the D rollouts' envs, built on first use
        self._env_factory = None

    # ------------------------------------------------------------------ structure
    def _check_env(self) -> None:
        check_multitask_spaces(self.observation_space, self.action_space)
        assert self.env is not None and self._env_factory is not None  # called once an env is set
        try:
            self.subtask_names = tuple(self.env.get_attr("subtasks", indices=[0])[0])
        except AttributeError as error:
            raise ValueError(
                "env: a multi-task env is required (see robust_options.envs.core); it has no subtasks attribute"
            ) from error
        if self.start_distribution == "naive":
            prototype = self._env_factory()
            try:
                require_naive_start(prototype, f"env: {type(self).__name__}")
            finally:
                prototype.close()

    @property
    def num_subtasks(self) -> int:
        """K, the number of subtasks (options)."""
        subtask_space = cast(spaces.Dict, self.observation_space)["subtask"]
        return int(cast(spaces.Discrete, subtask_space).n)

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        ).to(self.device)
        k = self.num_subtasks
        if self.ent_coef_values is None:
            self.ent_coef_values = np.full(k, entropy_coefficient(self.config.ent_coef, "ent_coef"), dtype=np.float32)
        self.ent_coef_values = np.asarray(self.ent_coef_values, dtype=np.float32)
        if self.initial_states is None:
            self.initial_states = [[] for _ in range(k)]

    def _check_ent_coef_decay(self) -> None:
        if self.ent_coef_decay and isinstance(self.config.ent_coef, str):
            raise ValueError(f"ent_coef_decay: a decay needs a fixed ent_coef, got ent_coef={self.config.ent_coef!r}")

    def _apply_load_overrides(self, arguments: Mapping[str, Any]) -> None:
        """Put settings given to ``load(path, batch_size=64, ...)`` (SB3's keyword form) into :attr:`config`, checked.

        SB3's ``load`` would set each as a plain attribute, which nothing reads: AROSAC reads its
        settings from the config.
        """
        if arguments:
            self.config = dataclasses.replace(self.config, **_config_fields(arguments))
            self._check_ent_coef_decay()

    def _policy_spec(self) -> PolicySpec:
        # check_multitask_spaces admitted these spaces.
        return self.config.policy_spec(cast(spaces.Dict, self.observation_space), cast(spaces.Box, self.action_space))

    def trainer_config(self) -> TrainerConfig:
        """The settings every subtask's SAC and subtask MDP are built with, at this iteration's learning rate."""
        return dataclasses.replace(self.config, learning_rate=float(self.lr_schedule(self._current_progress_remaining)))

    # ------------------------------------------------------------------ workers
    def _workers(self) -> Backend:
        """The running backend, started (with the current networks) on first use."""
        if self._backend is not None and self._backend.started:
            return self._backend
        if self._env_factory is None:
            raise ValueError(f"env: this {type(self).__name__} has no env to train on; pass one to load() or set_env()")
        k = self.num_subtasks
        n_workers = self.n_workers
        if n_workers is None and self.backend == "ray":
            n_workers = max(1, min(k, RayBackend.cluster_cpus(self.ray_address)))
        elif n_workers is None:
            n_workers = 1 if self.backend == "sequential" else _default_workers(k)
        backend = make_backend(self.backend, n_workers, ray_address=self.ray_address)
        assert self.seed is not None  # __init__ draws one when none is given
        backend.start(
            self._env_factory,
            self.trainer_config(),
            self._policy_spec(),
            [multitask_weights(self.policy, s) for s in range(k)],
            [derived_seed(self.seed, _SEED_SAC_INIT, s) for s in range(k)],
            resume=self._resume_points(),
        )
        self._backend = backend
        if self._pending_buffers is not None:
            backend.set_replay_buffers(self._pending_buffers)
            self._pending_buffers = None
        return backend

    def _resume_points(self) -> list[tuple[float | None, dict[str, Any] | None]]:
        """Per subtask, the entropy coefficient and optimiser states its SAC continues from."""
        assert self.ent_coef_values is not None
        states = self.training_states or [None] * self.num_subtasks
        return [(float(self.ent_coef_values[k]), states[k]) for k in range(self.num_subtasks)]

    @property
    def at_resumable_point(self) -> bool:
        """Whether the model's state is that of its step count: not while an iteration's steps are replayed.

        The run layer checkpoints only at such points (:mod:`robust_options.runs`): a checkpoint
        taken in the middle of the replay would hold the iteration's final networks and D under an
        earlier step count.
        """
        return self.num_timesteps >= self.trained_timesteps

    @property
    def replay_buffer(self) -> WorkerReplayBuffers | None:
        """A handle to the subtasks' replay buffers (``None`` while no worker runs and none is loaded)."""
        running = self._backend is not None and self._backend.started
        return WorkerReplayBuffers(self) if running or self._pending_buffers else None

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Save every subtask's replay buffer (a list in subtask order) to a pickle file."""
        handle = self.replay_buffer
        if handle is None:
            raise ValueError("replay_buffer: no subtask has a replay buffer yet (train first, or load one)")
        save_to_pkl(path, handle.buffers, self.verbose)

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        """Give every subtask the buffer saved by :meth:`save_replay_buffer` (now, or when the workers start)."""
        buffers = load_from_pkl(path, self.verbose)
        if not isinstance(buffers, list) or len(buffers) != self.num_subtasks:
            raise ValueError(
                f"path: not an {type(self).__name__} replay buffer file (a list of {self.num_subtasks} "
                f"subtask buffers), got {type(buffers).__name__}"
            )
        if self._backend is not None and self._backend.started:
            self._backend.set_replay_buffers(buffers)
        else:
            self._pending_buffers = buffers

    def close(self) -> None:
        """Stop the workers (and with them the replay buffers) and close the rollout envs."""
        if self._backend is not None:
            self._backend.close()
            self._backend = None
        if self._rollout_pool is not None:
            self._rollout_pool.close()
        self._rollout_pool = None

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """Train on ``env`` from now on (same spaces); the workers restart with the current networks."""
        super().set_env(env, force_reset=force_reset)
        self.close()
        self._env_factory = EnvFactory.from_env(env)
        self._check_env()

    # ------------------------------------------------------------------ training
    def learn(
        self: SelfAROSAC,
        total_timesteps: int,
        callback: Any = None,
        log_interval: int = 1,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
        max_iterations: int | None = None,
    ) -> SelfAROSAC:
        """Run whole iterations until ``num_timesteps`` reaches ``total_timesteps`` (or ``max_iterations``).

        An iteration is never cut short, so training may overshoot by less than one iteration's
        steps. ``log_interval`` is in iterations.
        """
        total_timesteps = positive_int(total_timesteps, "total_timesteps")
        log_interval = positive_int(log_interval, "log_interval")
        if max_iterations is not None:
            max_iterations = positive_int(max_iterations, "max_iterations")
        if self.env is None:
            raise ValueError(f"env: this {type(self).__name__} has no env to train on; pass one to load() or set_env()")
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name or type(self).__name__, progress_bar
        )
        callback.on_training_start(locals(), globals())
        iterations = 0
        while self.num_timesteps < total_timesteps and (max_iterations is None or iterations < max_iterations):
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            proceed = self._iterate(callback)
            iterations += 1
            if iterations % log_interval == 0:
                self.dump_logs()
            if not proceed:
                break
        callback.on_training_end()
        return self

    def dump_logs(self) -> None:
        """Write the log (SB3's ``OffPolicyAlgorithm.dump_logs`` keys: fps, episode means, totals)."""
        assert self.ep_info_buffer is not None and self.ep_success_buffer is not None
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed)
        self.logger.record("time/episodes", self._episode_num, exclude="tensorboard")
        if len(self.ep_info_buffer) > 0:
            self.logger.record("rollout/ep_rew_mean", safe_mean([info["r"] for info in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([info["l"] for info in self.ep_info_buffer]))
        self.logger.record("time/fps", fps)
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        if len(self.ep_success_buffer) > 0:
            self.logger.record("rollout/success_rate", safe_mean(self.ep_success_buffer))
        self.logger.dump(step=self.num_timesteps)

    def _decayed_ent_coef(self) -> float | None:
        """The iteration's fixed entropy coefficient after ``ent_coef_decay`` (``None``: no decay)."""
        if not self.ent_coef_decay:
            return None
        assert self.ent_coef_values is not None
        self.ent_coef_values = np.maximum(self.min_ent_coef, self.ent_coef_values - self.ent_coef_decay).astype(
            np.float32
        )
        return float(self.ent_coef_values.max())

    def _iterate(self, callback: BaseCallback) -> bool:
        """One iteration of Algorithm 3; returns False when a callback asked to stop."""
        started = time.perf_counter()
        backend = self._workers()
        k = self.num_subtasks
        # __init__ draws the seed; _setup_model sets the rest.
        assert self.seed is not None and self.ent_coef_values is not None and self.initial_states is not None
        value = value_payload(self.policy, self.ent_coef_values) if self.completion_bonus == "robust" else None
        ent_coef = self._decayed_ent_coef()
        seeds = [derived_seed(self.seed, _SEED_TRAIN, self.iteration, s) for s in range(k)]
        results = backend.train_iteration(
            self.steps_per_iteration,
            seeds,
            value,
            self.initial_states,
            learning_rate=float(self.lr_schedule(self._current_progress_remaining)),
            ent_coef=ent_coef,
        )
        states = self.training_states or [None] * k
        for result in results:
            load_multitask_weights(self.policy, result.subtask, result.weights)
            self.ent_coef_values[result.subtask] = result.ent_coef
            states[result.subtask] = result.training_state
        self.training_states = states
        train_steps = sum(result.steps for result in results)
        trained = time.perf_counter()
        rollout_steps, added = 0, [0] * k
        rollout_completed: list[int] = []
        rollout_transitions: list[Any] = []
        if self.n_rollouts:
            rollout_steps, rollout_completed, new_states, rollout_transitions = self._collect_initial_states()
            for s, states_of_s in enumerate(new_states):
                self.initial_states[s].extend(states_of_s)
                added[s] = len(states_of_s)
        finished = time.perf_counter()
        steps = train_steps + rollout_steps
        start_timesteps = self.num_timesteps
        self.iteration += 1
        self._record_iteration(
            results, train_steps, rollout_steps, rollout_completed, added, started, trained, finished
        )
        self.num_timesteps = start_timesteps
        self.trained_timesteps = start_timesteps + steps
        try:
            return self._replay_steps_to(callback, results, rollout_transitions)
        finally:
            self.num_timesteps = start_timesteps + steps

    def _record_iteration(
        self, results, train_steps, rollout_steps, rollout_completed, added, started, trained, finished
    ):
        """Append the iteration's record to ``iteration_log`` and the logger."""
        k = self.num_subtasks
        record: dict[str, Any] = {
            "iteration": self.iteration,
            "num_timesteps": self.num_timesteps + train_steps + rollout_steps,
            "train_steps": train_steps,
            "rollout_steps": rollout_steps,
            "train_time_s": trained - started,
            "rollout_time_s": finished - trained,
            "iteration_time_s": finished - started,
            "subtasks": {},
        }
        names = self.subtask_names or tuple(str(s) for s in range(k))
        for result in results:
            name = str(names[result.subtask])
            stats = result.statistics
            episodes = max(int(stats.get("episodes", 0)), 1)
            entry = {
                "episodes": int(stats.get("episodes", 0)),
                "success_rate": stats.get("completions", 0) / episodes,
                "crash_rate": stats.get("crashes", 0) / episodes,
                "mean_return": stats.get("return_sum", 0.0) / episodes,
                "ent_coef": result.ent_coef,
                "relabelled": result.relabelled,
                "initial_states": len(self.initial_states[result.subtask]),
                "initial_states_added": added[result.subtask],
                "worker_time_s": result.wall_time_s,
                "worker_cpu_s": result.cpu_time_s,
            }
            record["subtasks"][name] = entry
            for key, value_ in entry.items():
                self.logger.record(f"subtask/{name}/{key}", value_)
        if rollout_completed:
            record["rollout_mean_subtasks_completed"] = float(np.mean(rollout_completed))
            self.logger.record("rollout/mean_subtasks_completed", record["rollout_mean_subtasks_completed"])
        self.iteration_log.append(record)
        self.logger.record("arosac/iteration", self.iteration)
        self.logger.record("time/iteration_s", record["iteration_time_s"])
        self.logger.record("time/train_s", record["train_time_s"])
        self.logger.record("time/rollout_s", record["rollout_time_s"])

    def _replay_steps_to(self, callback: BaseCallback, results: list[Any], rollout_transitions: list[Any]) -> bool:
        """Call ``callback.on_step()`` once per env step of the iteration, as SB3's ``collect_rollouts`` does.

        Each call sees ``num_timesteps`` counted up to that step and SB3's ``locals`` for it
        (``new_obs``, ``rewards``, ``dones``, ``infos``, with Monitor's ``info["episode"]`` where a
        subtask MDP episode ended): every subtask's SAC steps in turn, then the D rollouts' steps.
        The networks are the iteration's final ones: the subtasks trained in parallel elsewhere.
        """
        for result in results:
            transitions = result.transitions
            if transitions is None:
                continue
            episode_return, episode_length = 0.0, 0
            for t in range(len(transitions.rewards)):
                reward, done = float(transitions.rewards[t]), bool(transitions.dones[t])
                episode_return, episode_length = episode_return + reward, episode_length + 1
                info: dict[str, Any] = {"subtask": result.subtask}
                if done:
                    info["episode"] = {"r": episode_return, "l": episode_length, "t": 0.0}
                    info["TimeLimit.truncated"] = bool(transitions.truncated[t])
                    episode_return, episode_length = 0.0, 0
                new_obs = {
                    "observation": transitions.new_observations[t : t + 1],
                    "subtask": np.array([result.subtask]),
                }
                if not self._callback_step(callback, new_obs, np.array([reward]), np.array([done]), [info]):
                    return False
        for new_obs, reward, done, info in rollout_transitions:
            if not self._callback_step(callback, new_obs, np.array([reward]), np.array([done]), [info]):
                return False
        return True

    def _callback_step(self, callback: BaseCallback, new_obs: Any, rewards: Any, dones: Any, infos: Any) -> bool:
        self.num_timesteps += 1
        if dones[0]:
            self._episode_num += 1
            self._update_info_buffer(infos, dones)
        callback.update_locals({"new_obs": new_obs, "rewards": rewards, "dones": dones, "infos": infos})
        return bool(callback.on_step())

    # ------------------------------------------------------------------ DAgger aggregation
    def _collect_initial_states(self) -> tuple[int, list[int], list[list[Any]], list[Any]]:
        """Whole-task rollouts against a random adversary.

        Returns the env steps, the subtasks completed per rollout, the new D entries per subtask,
        and each step's ``(new_obs, reward, done, info)`` for the callbacks.
        """
        if self._rollout_pool is None:
            # Training-style episodes: the env's own start distribution and episode cap.
            assert self._env_factory is not None  # rollouts run only once the workers (which need it) ran
            self._rollout_pool = EnvPool(factory=self._env_factory, lift_episode_cap=False)
        assert self.seed is not None  # __init__ draws one when none is given
        sequence = np.random.SeedSequence(entropy=int(self.seed), spawn_key=(_SEED_ROLLOUT, self.iteration))
        new_states: list[list[Any]] = [[] for _ in range(self.num_subtasks)]
        completed: list[int] = []
        transitions: list[Any] = []

        def record(env: gym.Env, info: dict[str, Any] | None) -> None:
            # A subtask starts at the reset (info None) and after every jump.
            if info is None or info.get("next_subtask") is not None:
                multitask = get_multitask_env(env)
                new_states[multitask.current_subtask].append(copy.deepcopy(multitask.state))

        def keep(observation: Any, reward: float, terminated: bool, truncated: bool, info: dict[str, Any]) -> None:
            new_obs = {key: np.asarray(value)[None] for key, value in observation.items()}
            transitions.append((new_obs, float(reward), bool(terminated or truncated), info))

        options = {} if self.rollout_max_subtasks is None else {"max_subtasks": int(self.rollout_max_subtasks)}
        steps = run_episodes(
            self,
            self._rollout_pool,
            [EpisodeRequest(options=options, seed=int(seed)) for seed in sequence.generate_state(self.n_rollouts)],
            batch_size=self.n_rollouts,
            deterministic=self.rollout_deterministic,
            on_outcome=lambda _, outcome: completed.append(outcome.subtasks_completed),
            on_step=record,
            on_transition=keep,
        )
        return steps, completed, new_states, transitions

    # ------------------------------------------------------------------ SB3 plumbing
    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_backend", "_env_factory", "_rollout_pool", "_pending_buffers"]

    def save(self, path: Any, exclude: Any = None, include: Any = None) -> None:
        """SB3's ``save``, recording the class and the file format, which ``load`` checks."""
        self.robust_options_class = type(self).__name__
        self.format_version = FORMAT_VERSION
        super().save(path, exclude=exclude, include=include)

    @classmethod
    def load(cls, path: Any, env: GymEnv | None = None, device: th.device | str = "auto", **kwargs: Any):  # type: ignore[override]
        """SB3's ``load``, refusing a file of another algorithm (``DAGGER.load`` of an AROSAC file, say) or format.

        Settings among ``kwargs`` (``batch_size=64``, ``initial_state_mix=0.5``...) replace the
        saved config's, checked as the constructor checks them.
        """
        check_saved_model(path, cls.__name__, format_version=FORMAT_VERSION)
        overrides = {name: kwargs.pop(name) for name in list(kwargs) if name in _CONFIG_ARGUMENTS}
        model = super().load(path, env=env, device=device, **kwargs)
        model._apply_load_overrides(overrides)
        check_finite_parameters(model.policy, path)
        return model

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for name in ("_backend", "_rollout_pool", "_pending_buffers"):
            state[name] = None
        return state

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(iteration={self.iteration}, num_timesteps={self.num_timesteps}, "
            f"steps_per_iteration={self.steps_per_iteration}, backend={self.backend!r})"
        )


class WorkerReplayBuffers:
    """A handle to an AROSAC model's per-subtask replay buffers, which live in its workers."""

    def __init__(self, model: AROSAC) -> None:
        self.model = model

    @property
    def buffers(self) -> list[Any]:
        """Every subtask's SB3 ``ReplayBuffer``, copied out of the workers (subtask order)."""
        backend = self.model._backend
        if backend is not None and backend.started:
            return backend.replay_buffers()
        return list(self.model._pending_buffers or [])

    def size(self) -> int:
        """Rows stored, over all subtasks."""
        return sum(buffer.size() for buffer in self.buffers)

    def __repr__(self) -> str:
        return f"WorkerReplayBuffers({type(self.model).__name__}, subtasks={self.model.num_subtasks})"


class DAGGER(AROSAC):
    """The paper's DAGGER baseline: AROSAC's machinery with the plain completion reward (no robust bonus).

    Every subtask's SAC is trained on its subtask MDP with the env's own reward at completion, and
    its start states are aggregated from whole-task rollouts (D), as in AROSAC.
    """

    completion_bonus: ClassVar[str] = "plain"


class NAIVE(AROSAC):
    """The paper's NAIVE baseline: each subtask trained alone from a hand-chosen start distribution.

    The plain completion reward, no initial-state set D and no rollouts; every episode starts from
    the env's ``sample_naive_initial_state(subtask)`` (on Rooms: the whole bottom door).
    """

    completion_bonus: ClassVar[str] = "plain"
    start_distribution: ClassVar[str] = "naive"

    def __init__(
        self,
        policy: str | type[MultiTaskPolicy],
        env: GymEnv | str | None,
        *args: Any,
        n_rollouts: int = 0,
        **kwargs: Any,
    ) -> None:
        # mypy sees that *args could reach n_rollouts; Python then raises TypeError, as it should.
        super().__init__(policy, env, *args, n_rollouts=n_rollouts, **kwargs)  # type: ignore[misc]
