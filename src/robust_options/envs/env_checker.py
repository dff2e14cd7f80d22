"""A checker for the multi-task env contract (:mod:`robust_options.envs.core`), in small ``check_*`` functions.

Gymnasium's ``check_env`` tests the single-agent API; :func:`check_multitask_env` tests what the
library's algorithms read on top of it, on real rollouts:

* :func:`check_structure`: ``subtasks``, ``successors``, the ``Dict`` observation space, limits;
* :func:`check_reset_options`: valid ``reset`` options are obeyed and bad ones raise ``ValueError``;
* :func:`check_completion_info`: every step's ``info`` keys, and on a completion their shapes, the
  allowed mask equal to ``successors``, ``candidate_observations[next]`` equal to the observation
  returned after the jump, the observed subtask equal to the one the adversary chose;
* :func:`check_time_limits`: truncation exactly when a per-subtask or per-episode limit is reached;
* :func:`check_finite`: observations, rewards and candidate observations are finite;
* :func:`check_determinism`: the same seed gives the same observations, rewards and subtasks;
* :func:`check_subtask_functions`: where the env offers them, the relabelling functions agree
  with the env's own steps (reward, completion, jump, every candidate);
* :func:`check_naive_start`: where the env offers NAIVE's start distribution
  (``sample_naive_initial_state``), its states are seeded by the env's ``reset`` and accepted
  as ``initial_state``; where it does not, the hook raises ``NotImplementedError``.

Each raises ``AssertionError`` naming the broken rule. Completions are needed to check most of the
contract: the checks on completions take one step from each of the env's ``completing_moves`` (an
optional hook: states from which one action completes a subtask, started through ``reset``'s
``initial_state``) besides the rollout, so an env that names them is checked on every subtask's
completion with random actions; for one that does not, pass a ``policy`` (observation dict ->
action) that completes subtasks (``check_multitask_env`` warns when nothing was completed).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import logger, spaces

from robust_options.envs.core import Adversary, AdversaryContext, RandomAdversary, get_multitask_env

__all__ = [
    "check_completion_info",
    "check_determinism",
    "check_multitask_env",
    "check_naive_start",
    "check_reset_options",
    "check_structure",
    "check_subtask_functions",
    "check_time_limits",
]

Policy = Callable[[dict[str, Any]], Any]

_STEP_KEYS = ("subtasks_completed", "subtask_completed", "crashed")
_COMPLETION_KEYS = ("completed_subtask", "next_subtask", "allowed_next_subtasks", "candidate_observations")


@dataclass
class _Step:
    """One step of a checker rollout."""

    observation: dict[str, Any]
    action: Any
    next_observation: dict[str, Any]
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any]
    choice: int | None  # what the checker's adversary chose at this step's completion


class _RecordingAdversary(Adversary):
    """Uniform over the allowed subtasks (from the env's generator, as RandomAdversary); records each choice."""

    def __init__(self) -> None:
        self.inner = RandomAdversary()
        self.choices: list[int] = []

    def choose(self, context: AdversaryContext) -> int:
        choice = self.inner.choose(context)
        self.choices.append(choice)
        return choice


def _same(a: Any, b: Any) -> bool:
    return bool(np.array_equal(np.asarray(a), np.asarray(b)))


def _rollout(env: gym.Env, policy: Policy | None, seed: int, steps: int) -> list[_Step]:
    """``steps`` steps from ``reset(seed=seed)``, episodes starting in each subtask in turn, choices recorded."""
    multitask = get_multitask_env(env)
    previous = multitask.adversary
    adversary = _RecordingAdversary()
    multitask.set_adversary(adversary)
    if policy is None:
        env.action_space.seed(seed)
    out: list[_Step] = []
    try:
        episode = 0
        observation, _ = env.reset(seed=seed, options={"initial_subtask": 0})
        while len(out) < steps:
            action = env.action_space.sample() if policy is None else policy(observation)
            seen = len(adversary.choices)
            next_observation, reward, terminated, truncated, info = env.step(action)
            choice = adversary.choices[-1] if len(adversary.choices) > seen else None
            out.append(_Step(observation, action, next_observation, float(reward), terminated, truncated, info, choice))
            observation = next_observation
            if terminated or truncated:
                episode += 1
                observation, _ = env.reset(options={"initial_subtask": episode % multitask.num_subtasks})
    finally:
        multitask.set_adversary(previous)
    return out


def _completing_steps(env: gym.Env, seed: int) -> list[_Step]:
    """One step from each of the env's :meth:`~MultiTaskEnv.completing_moves`, every subtask; choices recorded.

    An env that names none (``NotImplementedError``) gives no steps. A named move that does not
    complete its subtask is an ``AssertionError``.
    """
    multitask = get_multitask_env(env)
    try:
        moves = [
            (k, state, action) for k in range(multitask.num_subtasks) for state, action in multitask.completing_moves(k)
        ]
    except NotImplementedError:
        return []
    previous = multitask.adversary
    adversary = _RecordingAdversary()
    multitask.set_adversary(adversary)
    out: list[_Step] = []
    try:
        for i, (subtask, state, action) in enumerate(moves):
            try:
                observation, _ = env.reset(seed=seed + i, options={"initial_subtask": subtask, "initial_state": state})
            except ValueError as error:
                raise AssertionError(
                    f"completing_moves({subtask}) names {state!r}, which reset refuses: {error}"
                ) from None
            seen = len(adversary.choices)
            next_observation, reward, terminated, truncated, info = env.step(action)
            assert bool(info.get("subtask_completed")), (
                f"completing_moves({subtask}): action {action!r} from {state!r} did not complete the subtask"
            )
            choice = adversary.choices[-1] if len(adversary.choices) > seen else None
            out.append(_Step(observation, action, next_observation, float(reward), terminated, truncated, info, choice))
    finally:
        multitask.set_adversary(previous)
    return out


# --------------------------------------------------------------------------------------------
# The checks.
# --------------------------------------------------------------------------------------------


def check_structure(env: gym.Env) -> None:
    """The declared structure: subtask names, successors, the Dict observation space, gamma, bonus, limits."""
    multitask = get_multitask_env(env)
    names = multitask.subtasks
    k = len(names)
    assert isinstance(names, tuple) and k >= 1, "subtasks must be a non-empty tuple of names"
    assert all(isinstance(n, str) and n for n in names) and len(set(names)) == k, "subtasks must be distinct names"
    assert multitask.num_subtasks == k, f"num_subtasks is {multitask.num_subtasks}, but there are {k} subtasks"
    successors = np.asarray(multitask.successors)
    assert successors.dtype == bool and successors.shape == (k, k), f"successors must be a ({k}, {k}) bool array"
    assert successors.any(axis=1).all(), "successors: every subtask needs an allowed successor"
    assert multitask.initial_subtask is None or 0 <= multitask.initial_subtask < k, "initial_subtask out of range"
    space = env.observation_space
    assert isinstance(space, spaces.Dict) and set(space.spaces) == {"observation", "subtask"}, (
        "the observation space must be Dict(observation=..., subtask=Discrete(K))"
    )
    assert space["subtask"] == spaces.Discrete(k), f"the subtask space must be Discrete({k}), got {space['subtask']}"
    assert 0.0 < multitask.gamma < 1.0, f"gamma must lie in (0, 1), got {multitask.gamma}"
    assert np.isfinite(multitask.completion_bonus), "completion_bonus must be finite"
    for name in ("subtask_time_limit", "max_episode_steps"):
        value = getattr(multitask, name)
        assert value is None or (isinstance(value, int) and value >= 1), f"{name} must be None or a positive int"


def check_reset_options(env: gym.Env, seed: int = 0) -> None:
    """``reset`` obeys ``initial_subtask`` and ``task`` and refuses bad options with ``ValueError``."""
    multitask = get_multitask_env(env)
    k = multitask.num_subtasks
    for subtask in range(k):
        observation, _ = env.reset(seed=seed, options={"initial_subtask": subtask})
        assert int(observation["subtask"]) == subtask, f"reset(initial_subtask={subtask}) started in another subtask"
        observation, _ = env.reset(seed=seed, options={"task": [multitask.subtasks[subtask]]})
        assert int(observation["subtask"]) == subtask, "reset(task=[...]) must start in the task's first subtask"
    forbidden = np.argwhere(~np.asarray(multitask.successors))
    bad: list[dict[str, Any]] = [
        {"unknown_option_key": 1},
        {"task": []},
        {"task": ["no such subtask"]},
        {"task": [k]},
        {"initial_subtask": k},
        {"initial_subtask": "no such subtask"},
        {"max_subtasks": 0},
    ]
    if len(forbidden):
        bad.append({"task": [int(forbidden[0][0]), int(forbidden[0][1])]})
    for options in bad:
        try:
            env.reset(seed=seed, options=options)
        except ValueError:
            continue
        raise AssertionError(f"reset(options={options}) must raise ValueError")


def check_completion_info(env: gym.Env, policy: Policy | None = None, seed: int = 0, steps: int = 500) -> int:
    """Every step's ``info``, each completion's keys, shapes, mask, candidates and jump; returns the completions.

    The steps are a rollout of ``policy`` and one step from each of the env's completing moves
    (:meth:`~robust_options.envs.core.MultiTaskEnv.completing_moves`, where it names them), so
    every subtask's completion is checked even when the rollout completes none.
    """
    multitask = get_multitask_env(env)
    k = multitask.num_subtasks
    inner_space = cast(spaces.Dict, env.observation_space)["observation"]
    completions = 0
    for i, step in enumerate(_rollout(env, policy, seed, steps) + _completing_steps(env, seed)):
        # A NaN equals nothing: name it before the comparisons below would report a mismatch.
        _assert_finite(step, i)
        info, subtask = step.info, int(step.observation["subtask"])
        missing = [key for key in _STEP_KEYS if key not in info]
        assert not missing, f"info misses {missing} (every step carries {list(_STEP_KEYS)})"
        assert isinstance(info["subtask_completed"], (bool, np.bool_)), "info['subtask_completed'] must be a bool"
        assert isinstance(info["crashed"], (bool, np.bool_)), "info['crashed'] must be a bool"
        assert not (info["crashed"] and not step.terminated), "a crash must terminate the episode"
        observed = int(step.next_observation["subtask"])
        if not info["subtask_completed"]:
            assert observed == subtask, f"the subtask changed from {subtask} to {observed} without a completion"
            continue
        completions += 1
        missing = [key for key in (*_COMPLETION_KEYS, "completion_observation") if key not in info]
        assert not missing, f"a completing step's info misses {missing}"
        assert info["completed_subtask"] == subtask, (
            f"info['completed_subtask'] is {info['completed_subtask']}, but the step was taken in subtask {subtask}"
        )
        allowed = np.asarray(info["allowed_next_subtasks"])
        assert allowed.dtype == bool and allowed.shape == (k,), f"allowed_next_subtasks must be a ({k},) bool array"
        assert _same(allowed, multitask.successors[subtask]), "allowed_next_subtasks must be successors[completed]"
        candidates = np.asarray(info["candidate_observations"])
        assert candidates.shape[:1] == (k,), f"candidate_observations must have K={k} rows, got {candidates.shape}"
        assert all(inner_space.contains(c) for c in candidates), "candidate_observations outside the observation space"
        assert inner_space.contains(np.asarray(info["completion_observation"])), (
            "completion_observation outside the observation space"
        )
        chosen = info["next_subtask"]
        if chosen is None:
            assert step.terminated and info.get("is_success") is True, (
                "next_subtask None (no jump) is only for a task completed to its end (terminated, is_success)"
            )
            assert _same(step.next_observation["observation"], info["completion_observation"]), (
                "after the task's last completion the observation must be the completion observation"
            )
            continue
        assert chosen == step.choice, f"info['next_subtask'] is {chosen}, but the adversary chose {step.choice}"
        assert multitask.successors[subtask, chosen], f"subtask {chosen} may not follow {subtask} (successors)"
        assert observed == chosen, f"the observed subtask is {observed}, but the adversary chose {chosen}"
        assert _same(step.next_observation["observation"], candidates[chosen]), (
            "candidate_observations[next_subtask] must equal the observation returned after the jump"
        )
    return completions


def check_time_limits(env: gym.Env, policy: Policy | None = None, seed: int = 0, steps: int = 500) -> None:
    """Truncation exactly when ``subtask_time_limit`` (steps in a subtask) or ``max_episode_steps`` is reached."""
    multitask = get_multitask_env(env)
    limit, cap = multitask.subtask_time_limit, multitask.max_episode_steps
    in_subtask = in_episode = 0
    for step in _rollout(env, policy, seed, steps):
        in_subtask += 1
        in_episode += 1
        if step.info.get("subtask_completed") and step.info.get("next_subtask") is not None:
            in_subtask = 0
        reached = (limit is not None and in_subtask >= limit) or (cap is not None and in_episode >= cap)
        if not step.terminated:
            assert step.truncated == reached, (
                f"step {in_episode} of the episode ({in_subtask} in the subtask): truncated={step.truncated}, "
                f"but subtask_time_limit={limit} and max_episode_steps={cap}"
            )
        if step.terminated or step.truncated:
            in_subtask = in_episode = 0


def check_finite(env: gym.Env, policy: Policy | None = None, seed: int = 0, steps: int = 300) -> None:
    """Every observation, reward and candidate observation of a rollout is finite (NaN and inf are not data)."""
    for i, step in enumerate(_rollout(env, policy, seed, steps)):
        _assert_finite(step, i)


def _assert_finite(step: _Step, i: int) -> None:
    """The step's observation, reward and candidate observations are finite (an ``AssertionError`` names which)."""
    arrays: dict[str, Any] = {"observation": step.next_observation["observation"], "reward": step.reward}
    for key in ("candidate_observations", "completion_observation"):
        if key in step.info:
            arrays[key] = step.info[key]
    for name, value in arrays.items():
        array = np.asarray(value, dtype=np.float64)
        assert np.isfinite(array).all(), f"step {i}: the {name} is not finite ({array.ravel()[:8].tolist()})"


def check_determinism(env: gym.Env, policy: Policy | None = None, seed: int = 0, steps: int = 300) -> None:
    """Two rollouts from the same seed (and a deterministic policy) give the same observations, rewards and subtasks."""
    first = _rollout(env, policy, seed, steps)
    second = _rollout(env, policy, seed, steps)
    for i, (a, b) in enumerate(zip(first, second, strict=True)):
        assert _same(a.next_observation["observation"], b.next_observation["observation"]), (
            f"step {i}: same seed, different observations"
        )
        assert int(a.next_observation["subtask"]) == int(b.next_observation["subtask"]), (
            f"step {i}: same seed, different subtasks"
        )
        assert a.reward == b.reward, f"step {i}: same seed, different rewards ({a.reward} and {b.reward})"
        assert (a.terminated, a.truncated) == (b.terminated, b.truncated), f"step {i}: same seed, different ends"


def check_subtask_functions(env: gym.Env, policy: Policy | None = None, seed: int = 0, steps: int = 500) -> None:
    """Where ``subtask_functions`` is offered: its reward, completion and jump agree with the env's steps."""
    # Read through the wrappers, as the algorithms do (a transform wrapper offers its own).
    functions = env.get_wrapper_attr("subtask_functions")
    if functions is None:
        return
    k = get_multitask_env(env).num_subtasks
    for i, step in enumerate(_rollout(env, policy, seed, steps) + _completing_steps(env, seed)):
        info, subtask = step.info, int(step.observation["subtask"])
        completed = bool(info["subtask_completed"])
        end = np.asarray(info["completion_observation"] if completed else step.next_observation["observation"])
        start = np.asarray(step.observation["observation"])
        action = np.asarray(step.action, dtype=np.float64)
        crashed = np.array([info["crashed"]])
        reward = float(np.asarray(functions.reward(start[None], action[None], end[None], crashed, subtask)).ravel()[0])
        assert np.isclose(reward, step.reward, atol=1e-5), (
            f"step {i}: subtask_functions.reward gives {reward}, the env {step.reward}"
        )
        if info["crashed"]:
            continue
        assert bool(np.asarray(functions.is_complete(end[None], subtask)).reshape(-1)[0]) == completed, (
            f"step {i}: subtask_functions.is_complete disagrees with the env's completion"
        )
        if completed:
            for nxt in range(k):
                jumped = np.asarray(functions.jump(end[None], subtask, nxt))[0]
                assert np.allclose(jumped, info["candidate_observations"][nxt], atol=1e-5), (
                    f"step {i}: subtask_functions.jump into subtask {nxt} disagrees with candidate_observations"
                )


def check_naive_start(env: gym.Env, seed: int = 0, samples: int = 3) -> None:
    """The optional NAIVE hook: seeded by ``reset``, accepted by ``reset(options={"initial_state": ...})``.

    An env that does not offer it (``supports_naive_start`` is ``False``) must raise
    ``NotImplementedError`` from ``sample_naive_initial_state``, as the base class does.
    """
    multitask = get_multitask_env(env)
    if not multitask.supports_naive_start:
        try:
            multitask.sample_naive_initial_state(0)
        except NotImplementedError:
            return
        raise AssertionError("supports_naive_start is False, but sample_naive_initial_state did not raise")
    for subtask in range(multitask.num_subtasks):
        draws = []
        for _ in range(2):
            env.reset(seed=seed)
            draws.append([multitask.sample_naive_initial_state(subtask) for _ in range(samples)])
        assert all(_same(a, b) for a, b in zip(*draws)), (
            f"sample_naive_initial_state({subtask}) must draw from the env's np_random "
            "(the same seed gave other states)"
        )
        for state in draws[0]:
            try:
                observation, _ = env.reset(seed=seed, options={"initial_subtask": subtask, "initial_state": state})
            except ValueError as error:
                raise AssertionError(
                    f"sample_naive_initial_state({subtask}) drew {state!r}, "
                    f"which reset refuses as initial_state: {error}"
                ) from None
            assert int(observation["subtask"]) == subtask, "reset(initial_subtask=...) started in another subtask"


def check_multitask_env(env: gym.Env, policy: Policy | None = None, *, seed: int = 0, steps: int = 500) -> int:
    """Check that ``env`` obeys the multi-task env contract; ``AssertionError`` names the first broken rule.

    Returns the number of completions whose ``info`` was checked (a warning says when it is 0).

    Args:
        env: a multi-task env (``MultiTaskEnv``), wrapped or not. The checker resets and steps it,
            and puts its adversary back when done.
        policy: observation dict -> action; deterministic (for the seeding check). ``None``:
            actions sampled from the action space (seeded with ``seed``).
        seed: the seed of every rollout.
        steps: steps per rollout (several rollouts run).
    """
    if not isinstance(env, gym.Env):
        raise TypeError(f"env must be a gymnasium.Env, got {type(env).__name__}")
    get_multitask_env(env)  # TypeError unless it obeys the contract's base class
    check_structure(env)
    check_reset_options(env, seed)
    completions = check_completion_info(env, policy, seed, steps)
    if completions == 0:
        logger.warn(
            f"check_multitask_env: no subtask was completed in {steps} steps and the env names no completing "
            "moves, so completions went unchecked; pass a policy that completes subtasks"
        )
    check_time_limits(env, policy, seed, steps)
    check_finite(env, policy, seed, min(steps, 300))
    check_determinism(env, policy, seed, min(steps, 300))
    check_subtask_functions(env, policy, seed, steps)
    check_naive_start(env, seed)
    return completions
