"""The multi-task contract checker (robust_options.envs.check_multitask_env): it passes every registered env
and catches each broken rule on a small deliberately broken env."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import robust_options  # noqa: F401  (registers the envs)
from robust_options.envs import ENV_IDS, MultiTaskEnv, check_multitask_env
from robust_options.envs.env_checker import (
    check_completion_info,
    check_determinism,
    check_naive_start,
    check_reset_options,
    check_structure,
    check_subtask_functions,
    check_time_limits,
)
from robust_options.envs.rooms import RoomsEnv
from rooms_controller import safe_action
from test_f110_blocked import controller_action as blocked_action
from test_f110_env import follow_the_gap
from test_f110_obstacle_testing import controller_action as hall_action
from test_f110_rooms import controller_action
from two_doors_controller import DoorPolicy


def _f110_policy(env):
    angles = env.unwrapped.beam_angles
    return lambda observation: follow_the_gap(observation["observation"], angles)


# A controller per registered env that completes subtasks (random actions rarely do on Rooms and F1/10th).
CONTROLLERS = {
    "RobustRooms-v0": lambda env: safe_action,
    "RobustTwoDoorRooms-v0": lambda env: DoorPolicy(up_x=2.0).act,
    "RobustF110-v0": _f110_policy,
    "RobustF110Rooms-v0": lambda env: lambda obs: controller_action(env.unwrapped.state, int(obs["subtask"])),
    "RobustF110Blocked-v0": lambda env: lambda obs: blocked_action(env.unwrapped.state),
    "RobustF110Turn-v0": _f110_policy,
    "RobustF110ObstacleTesting-v0": lambda env: lambda obs: hall_action(env.unwrapped.state, int(obs["subtask"])),
    "RobustGridRooms-v0": lambda env: None,
    # Random actions complete nothing on the MuJoCo envs: their completing moves check every subtask's completion.
    "RobustAntRooms-v0": lambda env: None,
    "RobustPickPlace-v0": lambda env: None,
}

# Envs that need an optional extra, and the modules it brings.
EXTRAS = {"RobustAntRooms-v0": ("mujoco",), "RobustPickPlace-v0": ("mujoco", "gymnasium_robotics")}


def _make(env_id, **kwargs):
    """``gym.make(env_id)``, skipping where the env's extra is not installed."""
    for module in EXTRAS.get(env_id, ()):
        pytest.importorskip(module, reason=f"{env_id} needs the mujoco extra (pip install robust-options[mujoco])")
    return gym.make(env_id, **kwargs)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_every_registered_env_passes_the_checker(env_id):
    env = _make(env_id)
    policy = CONTROLLERS[env_id](env)
    assert check_multitask_env(env, policy, steps=400) > 0
    # Random actions too (crashes and truncations on the continuous envs).
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*no subtask was completed")
        check_multitask_env(env, steps=300, seed=1)


class RoomsWithoutMoves(RoomsEnv):
    """Rooms naming no completing moves (the base class's hook)."""

    completing_moves = MultiTaskEnv.completing_moves


def test_the_checker_warns_when_nothing_was_completed_and_restores_the_adversary():
    env = RoomsWithoutMoves()
    before = env.adversary
    with pytest.warns(UserWarning, match="no subtask was completed"):
        assert check_multitask_env(env, steps=50) == 0
    assert env.adversary is before
    # Rooms names its completing moves: 50 random steps complete nothing, every subtask is still checked.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_multitask_env(gym.make("RobustRooms-v0"), steps=50) == 3
    with pytest.raises(TypeError, match="multi-task contract"):
        check_multitask_env(gym.make("Pendulum-v1"))


# ----------------------------------------------------------------------------- a small env, and broken copies


class LineFunctions:
    """Relabelling functions of :class:`LineEnv` on batches of observations."""

    goals = np.array([2.0, -2.0])

    def reward(self, observation, action, next_observation, crashed, subtask):
        x = np.asarray(next_observation, dtype=np.float64)[:, 0]
        goal = self.goals[np.asarray(subtask)]
        reward = -np.abs(goal - x) / 10 + 5.0 * self.is_complete(next_observation, subtask)
        return np.where(np.asarray(crashed), -10.0, reward)

    def is_complete(self, observation, subtask):
        x = np.asarray(observation, dtype=np.float64)[:, 0]
        return np.where(np.asarray(subtask) == 0, x >= 2.0, x <= -2.0)

    def jump(self, observation, completed_subtask, next_subtask):
        n = len(observation)
        return np.full((n, 1), 0.25 * (np.asarray(next_subtask) * 2 - 1), dtype=np.float32).reshape(n, 1)


class LineEnv(MultiTaskEnv[float]):
    """A point on a line: subtask ``east`` completes at x >= 2, ``west`` at x <= -2; |x| > 5 crashes.

    The jump lands at +-0.25 depending on the next subtask; ``west`` may only be followed by ``east``.
    """

    def __init__(self, **kwargs):
        kwargs.setdefault("subtask_time_limit", 20)
        kwargs.setdefault("max_episode_steps", 60)
        super().__init__(
            observation_space=spaces.Box(-10.0, 10.0, (1,), np.float32),
            action_space=spaces.Box(-1.0, 1.0, (1,), np.float32),
            subtasks=("east", "west"),
            completion_bonus=5.0,
            gamma=0.9,
            successors=[[True, True], [True, False]],
            **kwargs,
        )

    def _sample_initial_state(self, subtask):
        return float(self.np_random.uniform(-0.5, 0.5))

    def _check_initial_state(self, state, subtask):
        return float(state)

    def _transition(self, state, action, subtask):
        x = state + 1.5 * float(np.asarray(action).reshape(-1)[0])
        crashed = abs(x) > 5
        reward = -10.0 if crashed else -abs(LineFunctions.goals[subtask] - x) / 10
        return x, reward, crashed

    def _is_complete(self, state, subtask):
        return state >= 2.0 if subtask == 0 else state <= -2.0

    def _jump(self, state, completed, next_subtask):
        return 0.25 * (next_subtask * 2 - 1)

    def _observe(self, state, subtask):
        return np.array([state], dtype=np.float32)

    @property
    def subtask_functions(self):
        return LineFunctions()


def towards_goal(observation):
    return np.array([1.0 if int(observation["subtask"]) == 0 else -1.0], dtype=np.float32)


def wobbly(observation):
    """Deterministic, but sometimes overshoots into a crash or dawdles into a truncation."""
    x = float(observation["observation"][0])
    direction = 1.0 if int(observation["subtask"]) == 0 else -1.0
    return np.array([direction * (1.0 if abs(x) < 1.2 else 0.05 * np.sign(np.sin(40 * x)))], dtype=np.float32)


def test_the_small_env_passes():
    assert check_multitask_env(LineEnv(), towards_goal, steps=200) > 20
    check_multitask_env(LineEnv(), wobbly, steps=200)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*no subtask was completed")
        check_multitask_env(LineEnv(), steps=200)


class TooManySubtasks(LineEnv):
    @property
    def num_subtasks(self):
        return 3


class AcceptsAnyOption(LineEnv):
    def reset(self, *, seed=None, options=None):
        allowed = {"task", "max_subtasks", "initial_subtask", "initial_state"}
        return super().reset(seed=seed, options={k: v for k, v in (options or {}).items() if k in allowed})


class DropsTheCrashFlag(LineEnv):
    def step(self, action):
        observation, reward, terminated, truncated, info = super().step(action)
        info.pop("crashed")
        return observation, reward, terminated, truncated, info


class ReturnsAnotherObservation(LineEnv):
    def step(self, action):
        observation, reward, terminated, truncated, info = super().step(action)
        if info["subtask_completed"] and info["next_subtask"] is not None:
            observation = {**observation, "observation": observation["observation"] + 0.5}
        return observation, reward, terminated, truncated, info


class ObservesTheCompletedSubtask(LineEnv):
    def step(self, action):
        observation, reward, terminated, truncated, info = super().step(action)
        if info["subtask_completed"]:
            observation = {**observation, "subtask": np.int64(info["completed_subtask"])}
        return observation, reward, terminated, truncated, info


class ReportsEverySubtaskAllowed(LineEnv):
    def step(self, action):
        observation, reward, terminated, truncated, info = super().step(action)
        if info["subtask_completed"]:
            info["allowed_next_subtasks"] = np.ones(self.num_subtasks, dtype=bool)
        return observation, reward, terminated, truncated, info


class NeverTruncates(LineEnv):
    def step(self, action):
        observation, reward, terminated, _, info = super().step(action)
        return observation, reward, terminated, False, info


class UsesAnUnseededGenerator(LineEnv):
    def _sample_initial_state(self, subtask):
        return float(np.random.default_rng().uniform(-0.5, 0.5))


class WrongRelabelledReward(LineEnv):
    @property
    def subtask_functions(self):
        functions = LineFunctions()
        reward = functions.reward
        functions.reward = lambda *args: reward(*args) + 1.0
        return functions


class NaiveLineEnv(LineEnv):
    """LineEnv with NAIVE's start distribution (anywhere in [-1, 1]); it refuses final initial states."""

    def sample_naive_initial_state(self, subtask):
        return float(self.np_random.uniform(-1.0, 1.0))

    def _check_initial_state(self, state, subtask):
        if self._is_complete(float(state), subtask):
            raise ValueError(f"initial_state {state} already completes subtask {subtask}")
        return float(state)


class NaiveStartUnseeded(NaiveLineEnv):
    def sample_naive_initial_state(self, subtask):
        return float(np.random.default_rng().uniform(-1.0, 1.0))


class NaiveStartAlreadyFinal(NaiveLineEnv):
    def sample_naive_initial_state(self, subtask):
        return 2.5 if subtask == 0 else -2.5


@pytest.mark.parametrize(
    ("env_class", "message"),
    [(NaiveStartUnseeded, "must draw from the env's np_random"), (NaiveStartAlreadyFinal, "reset refuses")],
)
def test_check_naive_start_catches_a_broken_hook(env_class, message):
    check_naive_start(NaiveLineEnv())
    check_naive_start(LineEnv())  # no hook offered: the base's NotImplementedError is all there is to check
    with pytest.raises(AssertionError, match=message):
        check_naive_start(env_class())
    with pytest.raises(AssertionError, match=message):
        check_multitask_env(env_class(), towards_goal, steps=200)


@pytest.mark.parametrize(
    ("env_class", "check", "message"),
    [
        (TooManySubtasks, check_structure, "num_subtasks"),
        (AcceptsAnyOption, check_reset_options, "unknown_option_key"),
        (DropsTheCrashFlag, check_completion_info, r"info misses \['crashed'\]"),
        (ReturnsAnotherObservation, check_completion_info, r"candidate_observations\[next_subtask\] must equal"),
        (ObservesTheCompletedSubtask, check_completion_info, "observed subtask is"),
        (ReportsEverySubtaskAllowed, check_completion_info, "successors"),
        (NeverTruncates, check_time_limits, "truncated=False"),
        (UsesAnUnseededGenerator, check_determinism, "same seed, different"),
        (WrongRelabelledReward, check_subtask_functions, "subtask_functions.reward"),
    ],
)
@pytest.mark.filterwarnings("ignore:.*no subtask was completed", "ignore:.*step\\(\\) called after the episode ended")
def test_each_check_catches_its_broken_env(env_class, check, message):
    policy = wobbly if check is check_time_limits else towards_goal
    args = (env_class(),) if check in (check_structure, check_reset_options) else (env_class(), policy)
    with pytest.raises(AssertionError, match=message):
        check(*args)
    # The whole checker catches it too, and the unbroken env passes the same check.
    with pytest.raises(AssertionError, match=message):
        check_multitask_env(env_class(), policy, steps=200)
    check(LineEnv(), *args[1:])


class RoomsReturningAnotherObservation(RoomsEnv):
    """Rooms whose observation after a jump is not the candidate observation of the chosen subtask."""

    def step(self, action):
        observation, reward, terminated, truncated, info = super().step(action)
        if info["subtask_completed"] and info["next_subtask"] is not None:
            observation = {**observation, "observation": observation["observation"] + 0.1}
        return observation, reward, terminated, truncated, info


class RoomsJumpingWrong(RoomsEnv):
    """Rooms whose jumps (and candidates) disagree with its relabelling functions."""

    def _jump_candidates(self, state, completed):
        return [c + 0.5 for c in super()._jump_candidates(state, completed)]


class RoomsObservingTheCompletedSubtask(RoomsEnv):
    def step(self, action):
        observation, reward, terminated, truncated, info = super().step(action)
        if info["subtask_completed"]:
            observation = {**observation, "subtask": np.int64(info["completed_subtask"])}
        return observation, reward, terminated, truncated, info


class RoomsWithAMoveThatCrashes(RoomsEnv):
    def completing_moves(self, subtask):
        # From inside the room, one unit down: no exit is reached.
        return [(np.array([0.5, 3.5]), np.array([-1.0, 1.0], dtype=np.float32))]


@pytest.mark.parametrize(
    ("env_class", "message"),
    [
        (RoomsReturningAnotherObservation, r"candidate_observations\[next_subtask\] must equal"),
        (RoomsJumpingWrong, r"subtask_functions.jump into subtask \d disagrees"),
        (RoomsObservingTheCompletedSubtask, "observed subtask is"),
        (RoomsWithAMoveThatCrashes, r"completing_moves\(0\).*did not complete"),
    ],
)
def test_completing_moves_catch_a_broken_completion_without_a_policy(env_class, message):
    # 20 random steps complete nothing on Rooms: only the completing moves reach the broken rule.
    with pytest.raises(AssertionError, match=message):
        check_multitask_env(env_class(), steps=20)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_every_registered_env_names_completing_moves_that_complete(env_id):
    # The grid world's moves slip sideways (slip 0.1): no single move completes for certain there.
    env = _make(env_id, **({"slip": 0.0} if env_id == "RobustGridRooms-v0" else {}))
    multitask = env.unwrapped
    named = [len(multitask.completing_moves(k)) for k in range(multitask.num_subtasks)]
    assert min(named) >= 1, f"{env_id} names no completing move for some subtask: {named}"
    # Each completes (check_completion_info asserts it), and its completion is checked.
    assert check_completion_info(env, policy=None, steps=1) >= sum(named)


def test_a_slippery_grid_names_no_completing_moves():
    env = gym.make("RobustGridRooms-v0")
    assert [env.unwrapped.completing_moves(k) for k in range(3)] == [[], [], []]
