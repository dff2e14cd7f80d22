"""SubtaskMDP (the subtask MDP M_sigma^V): completion reward against hand computations, crashes, time limits, resets."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import robust_options  # registers the envs
from robust_options.algos.rosac import PolicySnapshot
from robust_options.algos.rosac.policies import MultiTaskPolicy
from robust_options.envs import SubtaskMDP
from robust_options.envs.rooms import RoomsEnv

LEFT, RIGHT, UP = 0, 1, 2
GAMMA = 0.99


def constant_value(values):
    """A value estimate V(candidates) = values + first coordinate of each candidate (a plain callable)."""
    values = np.asarray(values, dtype=np.float64)
    return lambda candidates: values + np.asarray(candidates, dtype=np.float64)[:, 0]


def test_completion_pays_env_reward_plus_discounted_min_over_allowed_successors():
    # right may be followed by left or up only, so the tempting -100 for right must be ignored.
    successors = [[True, True, True], [True, False, True], [True, True, True]]
    env = RoomsEnv(successors=successors)
    mdp = SubtaskMDP(env, "right", value=constant_value([5.0, -100.0, 2.0]))
    observation, _ = mdp.reset(seed=0, options={"initial_state": (4.5, 0.2)})
    np.testing.assert_allclose(observation, np.array([4.5, 0.2]) / 6.0, rtol=1e-6)
    observation, reward, terminated, truncated, info = mdp.step([1.0, 0.0])  # to (5.5, 0.2): past x = 5

    step_reward = -math.hypot(5.0 - 5.5, 0.0 - 0.2) / 10.0 + 25.0  # distance reward + B
    jumped = np.array([-0.2, 5.5 - 10.0]) / 6.0  # right: (x, y) -> (-y, x), then y - 10
    np.testing.assert_allclose(info["candidate_observations"], np.tile(jumped, (3, 1)), rtol=1e-6)
    expected_value = 2.0 + jumped[0]  # min over {left: 5 + c0, up: 2 + c0}
    assert terminated and not truncated
    assert info["is_success"] and info["subtask_completed"]
    assert info["plain_reward"] == pytest.approx(step_reward, abs=1e-9)
    assert info["completion_value"] == pytest.approx(expected_value, abs=1e-6)
    assert reward == pytest.approx(step_reward + GAMMA * expected_value, abs=1e-6)
    np.testing.assert_allclose(observation, np.array([5.5, 0.2]) / 6.0, rtol=1e-6)  # the final state itself


def test_plain_bonus_pays_the_env_reward_only():
    mdp = SubtaskMDP(RoomsEnv(), "up", bonus="plain")
    mdp.reset(seed=0, options={"initial_state": (0.5, 4.5)})
    _, reward, terminated, _, info = mdp.step([1.0, 1.0])  # to (0.5, 5.5)
    assert terminated and info["is_success"]
    assert reward == pytest.approx(-math.hypot(0.5, 0.5) / 10.0 + 25.0, abs=1e-9)
    assert reward == info["plain_reward"]
    assert "completion_value" not in info


def test_robust_bonus_from_a_policy_snapshot_is_seeded_by_the_env():
    env = gym.make("RobustRooms-v0")
    th.manual_seed(0)
    policy = MultiTaskPolicy(env.observation_space, env.action_space, lambda _: 1e-3, net_arch=[8, 8])
    snapshot = PolicySnapshot(policy, th.full((3,), 0.05))
    rewards = []
    for _ in range(2):
        mdp = SubtaskMDP(gym.make("RobustRooms-v0"), "left", value=snapshot)
        mdp.reset(seed=3, options={"initial_state": (-4.5, 0.0)})
        _, reward, terminated, _, info = mdp.step([-1.0, 0.0])  # to (-5.5, 0)
        assert terminated and info["is_success"]
        assert reward == pytest.approx(info["plain_reward"] + GAMMA * info["completion_value"], abs=1e-6)
        rewards.append(reward)
    assert rewards[0] == rewards[1]  # V~'s sampled action comes from the env's seeded generator


def test_crash_terminates_with_the_crash_penalty():
    mdp = SubtaskMDP(RoomsEnv(), "up")
    mdp.reset(seed=0, options={"initial_state": (0.5, -4.0)})
    _, reward, terminated, truncated, info = mdp.step([-1.0, 0.0])  # to (-0.5, -4): through the vertical bar
    assert terminated and not truncated
    assert info["crashed"] and not info["is_success"]
    assert reward == pytest.approx(-math.hypot(0.5, 9.0) / 10.0 - 25.0, abs=1e-9)
    assert mdp.statistics["crashes"] == 1 and mdp.statistics["episodes"] == 1


def test_subtask_time_limit_truncates():
    mdp = SubtaskMDP(RoomsEnv(subtask_time_limit=3), "left")
    mdp.reset(seed=0)
    outcomes = [mdp.step([0.0, 0.0])[2:4] for _ in range(3)]
    assert outcomes == [(False, False), (False, False), (False, True)]
    assert mdp.statistics["truncations"] == 1 and mdp.statistics["completions"] == 0


def test_spaces_are_the_inner_observation_and_the_env_action_space():
    env = gym.make("RobustRooms-v0")
    mdp = SubtaskMDP(env, 2)
    assert mdp.observation_space == env.observation_space["observation"]
    assert mdp.action_space == env.action_space
    observation, _ = mdp.reset(seed=1)
    assert mdp.observation_space.contains(observation)
    assert env.unwrapped.current_subtask == UP


def start_positions(mdp: SubtaskMDP, n: int, seed: int = 0) -> np.ndarray:
    positions = []
    for i in range(n):
        mdp.reset(seed=seed if i == 0 else None)
        positions.append(mdp.unwrapped.state.copy())
    return np.array(positions)


def test_resets_draw_from_the_initial_state_set_with_the_mixing_probability():
    d = [np.array([-0.5, -3.5]), np.array([0.9, -5.5])]
    always = start_positions(SubtaskMDP(RoomsEnv(), "left", initial_states=d, mix=1.0), 50)
    assert {tuple(p) for p in always} == {tuple(p) for p in d}

    never = start_positions(SubtaskMDP(RoomsEnv(), "left", initial_states=d, mix=0.0), 50)
    assert np.all(never[:, 1] == -4.0) and np.all((never[:, 0] >= 0.0) & (never[:, 0] <= 1.0))

    mixed = start_positions(SubtaskMDP(RoomsEnv(), "left", initial_states=d, mix=0.75), 400)
    from_d = np.mean([any(np.array_equal(p, s) for s in d) for p in mixed])
    assert 0.68 < from_d < 0.82  # 300 expected; 4 standard deviations either side


def test_empty_initial_state_set_falls_back_to_the_env_start_distribution():
    mdp = SubtaskMDP(RoomsEnv(), "right", mix=1.0)
    positions = start_positions(mdp, 20)
    assert np.all(positions[:, 1] == -4.0)
    mdp.add_initial_states([(0.25, -5.0)])
    assert np.all(start_positions(mdp, 5, seed=1) == np.array([0.25, -5.0]))


def test_naive_start_uses_the_env_hand_chosen_distribution():
    positions = start_positions(SubtaskMDP(RoomsEnv(), "up", start="naive"), 200)
    assert np.all((positions[:, 0] >= -1.0) & (positions[:, 0] <= 1.0))
    assert np.all((positions[:, 1] >= -5.0) & (positions[:, 1] <= -4.0))
    assert np.any(positions[:, 0] < 0.0) and np.any(positions[:, 1] < -4.5)  # outside the env's own starts


def test_resets_are_deterministic_given_the_seed():
    d = [np.array([-0.5, -3.5]), np.array([0.9, -5.5])]
    first = start_positions(SubtaskMDP(RoomsEnv(), "left", initial_states=d), 30, seed=7)
    second = start_positions(SubtaskMDP(RoomsEnv(), "left", initial_states=d), 30, seed=7)
    other = start_positions(SubtaskMDP(RoomsEnv(), "left", initial_states=d), 30, seed=8)
    np.testing.assert_array_equal(first, second)
    assert not np.array_equal(first, other)


def test_a_pinned_initial_state_overrides_the_draw():
    mdp = SubtaskMDP(RoomsEnv(), "left", initial_states=[(0.9, -5.5)], mix=1.0)
    mdp.reset(seed=0, options={"initial_state": (0.1, -4.2)})
    np.testing.assert_array_equal(mdp.unwrapped.state, [0.1, -4.2])


def test_the_episode_ends_at_completion_before_any_adversary_is_asked():
    class Refuses(robust_options.envs.Adversary):
        def choose(self, context):
            raise AssertionError("the subtask MDP must not ask the adversary")

    mdp = SubtaskMDP(RoomsEnv(adversary=Refuses()), "up")
    mdp.reset(seed=0, options={"initial_state": (0.5, 4.5)})
    assert mdp.step([1.0, 1.0])[2]


def test_bad_arguments_are_refused():
    env = RoomsEnv()
    with pytest.raises(ValueError, match="bonus"):
        SubtaskMDP(env, "left", bonus="extra")
    with pytest.raises(ValueError, match="only used with bonus='robust'"):
        SubtaskMDP(env, "left", value=constant_value([0, 0, 0]), bonus="plain")
    with pytest.raises(ValueError, match="mix"):
        SubtaskMDP(env, "left", mix=1.5)
    with pytest.raises(ValueError, match="start"):
        SubtaskMDP(env, "left", start="door")
    with pytest.raises(ValueError, match="no D"):
        SubtaskMDP(env, "left", start="naive", initial_states=[(0.5, -4.0)])
    with pytest.raises(ValueError, match="unknown subtask"):
        SubtaskMDP(env, "down")
    with pytest.raises(TypeError, match="candidate_values"):
        SubtaskMDP(env, "left", value=3.0, bonus="robust")
    with pytest.raises(TypeError, match="multi-task"):
        SubtaskMDP(gym.make("Pendulum-v1"), 0)
    with pytest.raises(ValueError, match="unknown keys"):
        SubtaskMDP(env, "left").reset(options={"task": ["left"]})


def test_robust_bonus_without_a_value_refuses_to_complete():
    mdp = SubtaskMDP(RoomsEnv(), "up", bonus="robust")
    mdp.reset(seed=0, options={"initial_state": (0.5, 4.5)})
    with pytest.raises(RuntimeError, match="set_value"):
        mdp.step([1.0, 1.0])


def test_naive_start_needs_the_env_distribution():
    class NoNaive(RoomsEnv):
        sample_naive_initial_state = None

    with pytest.raises(ValueError, match="sample_naive_initial_state"):
        SubtaskMDP(NoNaive(), "left", start="naive")
