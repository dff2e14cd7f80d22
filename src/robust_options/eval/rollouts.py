"""Batched whole-task rollouts: many copies of a multi-task env stepped in lockstep.

Evaluation runs thousands of episodes (243 tasks x 20 episodes for an exhaustive adversary on
Rooms). Stepping one env at a time would pay a policy forward pass per env step; here every step
of the batch costs one ``predict`` call on the stacked observations of all running episodes, and a
slot whose episode ended takes the next episode at once, so the batch stays full.

Every episode is described by an :class:`EpisodeRequest` (reset options, reset seed, the adversary
to install) and yields an :class:`EpisodeOutcome`. Because each episode is reset with its own seed,
its outcome does not depend on which slot ran it or on the batch size (for a policy whose
``predict`` treats the rows of a batch independently).

Sampled actions (``deterministic=False``) too: each episode draws its action noise from its own
torch generator, seeded from its reset seed (:func:`episode_generator`), so an episode's actions
are the same whatever the batch size or slot. A policy with ``sample_with_generators(batch,
generators)`` (or a model holding one as ``policy``: ROSAC's and AROSAC's
:class:`~robust_options.algos.rosac.policies.MultiTaskPolicy`) samples the whole batch in one pass with
each row's noise from its episode's generator, drawn on the CPU, so the numbers are the same on
every device; any other policy is called one row at a time under its episode's torch random state
(exact on the CPU; a policy on a GPU samples from the GPU's own generator).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from robust_options._validation import positive_int
from robust_options.envs.core import Adversary, ExternalAdversary, MultiTaskEnv, get_multitask_env

__all__ = [
    "EnvPool",
    "EpisodeOutcome",
    "EpisodeRequest",
    "check_policy",
    "episode_generator",
    "jsonable",
    "run_episodes",
    "sampled_actions",
]

# The spawn key of an episode's action-noise stream, so it shares no numbers with other uses of its seed.
_NOISE_STREAM = 0x6E6F697365


@dataclass(frozen=True)
class EpisodeRequest:
    """One episode to run.

    Attributes:
        options: the ``reset`` options (``task``, or ``max_subtasks`` with ``initial_subtask``...).
        seed: the ``reset`` seed (start state, and the env's own random adversary).
        adversary: installed with ``set_adversary`` before the reset (``None``: uniform random).
        tag: anything the caller needs back with the outcome (e.g. the task's index).
    """

    options: Mapping[str, Any]
    seed: int
    adversary: Adversary | None = None
    tag: Any = None


@dataclass(frozen=True)
class EpisodeOutcome:
    """How an episode ended.

    Attributes:
        success: the whole task was completed (``info["is_success"]``).
        subtasks_completed: subtasks completed before the end.
        steps: env steps taken.
        failed_subtask: index of the subtask the options were in when they failed (``None`` on success).
        crashed: the episode ended with a crash.
        truncated: the episode ended by a time limit.
    """

    success: bool
    subtasks_completed: int
    steps: int
    failed_subtask: int | None
    crashed: bool
    truncated: bool


def check_policy(policy: Any) -> None:
    """Raise ``TypeError`` unless ``policy`` has a callable ``predict(obs, deterministic=...)``."""
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(
            "policy must have a predict(observation, deterministic=True) -> (action, state) method "
            f"(an SB3 model, for instance), got {type(policy).__name__}"
        )


@dataclass
class EnvPool:
    """Copies of one multi-task env for batched rollouts, all built the same way.

    Build it with :meth:`from_env`. The pool grows on demand (:meth:`ensure`) and keeps its copies,
    so a training callback that evaluates again and again builds them once.

    Attributes:
        factory: builds one more copy.
        env_id: the Gymnasium id the copies were made from, where known.
        env_kwargs: the constructor kwargs of the copies, where known.
        envs: the copies made so far.
    """

    factory: Callable[[], gym.Env]
    env_id: str | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    envs: list[gym.Env] = field(default_factory=list)
    lift_episode_cap: bool = True

    @classmethod
    def from_env(
        cls,
        env: str | gym.Env | Callable[[], gym.Env] | EnvPool,
        *,
        env_kwargs: Mapping[str, Any] | None = None,
        lift_episode_cap: bool = True,
    ) -> EnvPool:
        """A pool for ``env``: an env id, a multi-task env instance (deep-copied), or a factory.

        With ``lift_episode_cap`` the copies have no per-episode step cap (the training cap would
        cut long evaluation tasks) wherever the env keeps a per-subtask time limit, which still
        ends every episode. It is the env's own cap that ``gymnasium.make(id, max_episode_steps=N)``
        sets (through :class:`~robust_options.envs.MultiTaskTimeLimit`), so ``spec.max_episode_steps`` follows.
        """
        if isinstance(env, EnvPool):
            if env_kwargs:
                raise ValueError("env_kwargs cannot be given with an EnvPool (its copies are already built)")
            return env
        kwargs = dict(env_kwargs or {})
        if isinstance(env, str):
            if env not in gym.registry and ":" not in env:
                raise ValueError(f"env: unknown env id {env!r} (registered robust-options ids start with 'Robust')")
            env_id = env

            def factory() -> gym.Env:
                return gym.make(env_id, disable_env_checker=True, **kwargs)

            pool = cls(factory=factory, env_id=env_id, env_kwargs=kwargs, lift_episode_cap=lift_episode_cap)
        elif isinstance(env, gym.Env):
            if kwargs:
                raise ValueError("env_kwargs can only be given with an env id, not with an env instance")
            get_multitask_env(env)
            # A pristine copy, so that later copies do not inherit the episodes run on earlier ones.
            prototype = copy.deepcopy(env)
            spec = getattr(env, "spec", None)
            pool = cls(
                factory=lambda: copy.deepcopy(prototype),
                env_id=None if spec is None else spec.id,
                env_kwargs={} if spec is None else dict(spec.kwargs),
                lift_episode_cap=lift_episode_cap,
            )
        elif callable(env):
            pool = cls(factory=env, lift_episode_cap=lift_episode_cap)
        else:
            raise TypeError(
                "env must be an env id, a multi-task env instance, an env factory or an EnvPool, "
                f"got {type(env).__name__}"
            )
        pool.ensure(1)
        return pool

    def ensure(self, n: int) -> list[gym.Env]:
        """Make sure the pool holds at least ``n`` copies; return the first ``n``."""
        while len(self.envs) < n:
            env = self.factory()
            multitask = get_multitask_env(env)
            if self.lift_episode_cap and multitask.subtask_time_limit is not None:
                multitask.max_episode_steps = None
            self.envs.append(env)
        return self.envs[:n]

    @property
    def multitask(self) -> MultiTaskEnv:
        """The multi-task env under the first copy (its structure: subtasks, successors...)."""
        return get_multitask_env(self.envs[0])

    def close(self) -> None:
        """Close every copy."""
        for env in self.envs:
            env.close()
        self.envs.clear()

    def describe(self) -> dict[str, Any]:
        """The env id and kwargs, for results and logs."""
        return {"env_id": self.env_id, "env_kwargs": jsonable(self.env_kwargs)}


def jsonable(value: Any) -> Any:
    """``value`` with numpy types, tuples and other objects turned into JSON types (``repr`` as a last resort)."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


def _stack(observations: list[Any]) -> Any:
    first = observations[0]
    if isinstance(first, Mapping):
        return {key: np.stack([np.asarray(o[key]) for o in observations]) for key in first}
    return np.stack([np.asarray(o) for o in observations])


def episode_generator(seed: int) -> th.Generator:
    """The CPU torch generator of the sampled actions of the episode reset with ``seed``."""
    sequence = np.random.SeedSequence(entropy=int(seed), spawn_key=(_NOISE_STREAM,))
    return th.Generator().manual_seed(int(sequence.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1)))


def _rows(batch: Any, index: int) -> Any:
    if isinstance(batch, Mapping):
        return {key: value[index : index + 1] for key, value in batch.items()}
    return batch[index : index + 1]


def sampled_actions(policy: Any, batch: Any, generators: list[th.Generator]) -> np.ndarray:
    """Sampled actions for a batch of observations, row ``i``'s noise drawn from ``generators[i]``."""
    for holder in (policy, getattr(policy, "policy", None)):
        sample = getattr(holder, "sample_with_generators", None)
        if callable(sample):
            return np.asarray(sample(batch, generators))
    chosen = []
    for index, generator in enumerate(generators):
        with th.random.fork_rng(devices=[]):
            th.random.set_rng_state(generator.get_state())
            action, _ = policy.predict(_rows(batch, index), deterministic=False)
            generator.set_state(th.random.get_rng_state())
        chosen.append(np.asarray(action)[0])
    return np.stack(chosen)


@dataclass
class _Slot:
    request: EpisodeRequest
    observation: Any
    steps: int = 0
    generator: th.Generator | None = None


def run_episodes(
    policy: Any,
    pool: EnvPool,
    requests: Iterable[EpisodeRequest],
    *,
    batch_size: int,
    deterministic: bool = True,
    on_outcome: Callable[[EpisodeRequest, EpisodeOutcome], None] | None = None,
    on_step: Callable[[gym.Env, dict[str, Any] | None], None] | None = None,
    on_transition: Callable[[Any, float, bool, bool, dict[str, Any]], None] | None = None,
    progress: Any = None,
) -> int:
    """Run every episode of ``requests`` with ``policy`` on up to ``batch_size`` copies; return env steps.

    ``requests`` is consumed lazily: the next request is drawn only when a slot is free, right after
    ``on_outcome`` has seen the episode that freed it, so a search adversary (MCTS) can choose each
    new episode from everything finished so far. ``on_step(env, info)`` sees every env right after
    each of its resets (``info=None``) and steps (AROSAC records where subtasks start);
    ``on_transition(observation, reward, terminated, truncated, info)`` sees every step's result
    (AROSAC passes them to its callbacks). ``progress``
    (a tqdm bar or ``None``) advances by one per finished episode. With ``deterministic=False``
    each episode samples from its own noise stream (see the module docstring).
    """
    positive_int(batch_size, "batch_size")
    iterator: Iterator[EpisodeRequest] = iter(requests)
    envs = pool.ensure(int(batch_size))
    multitasks = [get_multitask_env(env) for env in envs]
    slots: list[_Slot | None] = [None] * len(envs)

    def start(index: int) -> None:
        request = next(iterator, None)
        if request is None:
            slots[index] = None
            return
        if isinstance(request.adversary, ExternalAdversary):
            raise TypeError("evaluation cannot drive an ExternalAdversary; give an adversary that chooses in step()")
        multitasks[index].set_adversary(request.adversary)
        observation, _ = envs[index].reset(seed=int(request.seed), options=dict(request.options))
        slots[index] = _Slot(request, observation, generator=None if deterministic else episode_generator(request.seed))
        if on_step is not None:
            on_step(envs[index], None)

    for index in range(len(envs)):
        start(index)
        if slots[index] is None:
            break

    total_steps = 0
    while True:
        running = [(i, slot) for i, slot in enumerate(slots) if slot is not None]
        if not running:
            return total_steps
        active = [i for i, _ in running]
        batch = _stack([slot.observation for _, slot in running])
        if deterministic:
            actions, _ = policy.predict(batch, deterministic=True)
        else:
            actions = sampled_actions(policy, batch, [slot.generator for _, slot in running])  # type: ignore[misc]
        actions = np.asarray(actions)
        if actions.shape[:1] != (len(active),):
            raise ValueError(
                f"policy.predict returned actions of shape {actions.shape} for a batch of {len(active)} "
                "observations; it must return one action per row"
            )
        for row, (index, slot) in enumerate(running):
            observation, reward, terminated, truncated, info = envs[index].step(actions[row])
            slot.steps += 1
            total_steps += 1
            if on_transition is not None:
                on_transition(observation, float(reward), bool(terminated), bool(truncated), info)
            if on_step is not None:
                on_step(envs[index], info)
            if not (terminated or truncated):
                slot.observation = observation
                continue
            success = bool(info.get("is_success", False))
            outcome = EpisodeOutcome(
                success=success,
                subtasks_completed=int(info["subtasks_completed"]),
                steps=slot.steps,
                failed_subtask=None if success else multitasks[index].current_subtask,  # obs may be wrapped
                crashed=bool(info.get("crashed", False)),
                truncated=bool(truncated),
            )
            if on_outcome is not None:
                on_outcome(slot.request, outcome)
            if progress is not None:
                progress.update(1)
            start(index)
