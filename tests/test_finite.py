"""Finite multi-task MDPs, the Rooms grid world and the finite envs (``robust_options.envs.finite``)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse as sp
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import robust_options  # noqa: F401  (registers the envs)
from robust_options.algos.tabular import evaluate_options, value_iteration
from robust_options.envs.core import Adversary, AdversaryContext
from robust_options.envs.env_checker import check_determinism, check_multitask_env
from robust_options.envs.finite import (
    FiniteMultiTaskEnv,
    FiniteMultiTaskMDP,
    GridRoomsEnv,
    build_grid_rooms,
    random_finite_mdp,
)


def tiny_arrays():
    """A valid 3-state, 2-action, 2-subtask instance as raw arrays (state 2 is final for both)."""
    P = np.zeros((3, 2, 3))
    P[:, 0, 1] = 1.0
    P[:, 1, 2] = 1.0
    R = np.arange(12, dtype=float).reshape(2, 3, 2) / 10
    final = np.array([[False, False, True], [False, False, True]])
    T = np.zeros((2, 3, 3))
    T[:, 2, 0] = 1.0
    eta = np.array([0.5, 0.5, 0.0])
    return dict(transitions=P, rewards=R, final=final, jumps=T, gamma=0.9, initial_distribution=eta)


def build(**changes):
    arrays = tiny_arrays()
    arrays.update(changes)
    return FiniteMultiTaskMDP(**arrays)


# --------------------------------------------------------------------------------------------
# Validation: every rule raises ValueError naming it.
# --------------------------------------------------------------------------------------------


def test_a_valid_instance_is_accepted_and_read_only():
    mdp = build()
    assert (mdp.num_states, mdp.num_actions, mdp.num_subtasks, mdp.num_final_pairs) == (3, 2, 2, 2)
    assert mdp.subtask_names == ("subtask_0", "subtask_1") and not mdp.is_sparse
    np.testing.assert_array_equal(mdp.dense_transitions(), tiny_arrays()["transitions"])
    np.testing.assert_array_equal(mdp.dense_jumps(), tiny_arrays()["jumps"])
    with pytest.raises(ValueError):
        mdp.rewards[0, 0, 0] = 1.0
    states, probabilities = mdp.transition_probabilities(0, 1)
    assert states.tolist() == [2] and probabilities.tolist() == [1.0]
    assert mdp.jump_probabilities(1, 2)[0].tolist() == [0]
    with pytest.raises(ValueError, match="not final"):
        mdp.jump_probabilities(0, 0)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (dict(transitions=np.ones((3, 2, 4)) / 4), "transitions must have shape"),
        (dict(transitions=np.ones((3, 2)) / 2), "transitions must have shape"),
        (dict(rewards=np.zeros((2, 3, 3))), "rewards must have shape"),
        (dict(rewards=np.zeros((2, 3))), "rewards must have shape"),
        (dict(final=np.zeros((2, 4), dtype=bool)), "final must have shape"),
        (dict(final=np.full((2, 3), 0.5)), "final must be a boolean"),
        (dict(jumps=np.zeros((2, 3, 4))), "jumps must have shape"),
        (dict(jumps=np.zeros((3, 3, 3))), "jumps must have shape"),
        (dict(initial_distribution=np.ones(4) / 4), "initial_distribution must have shape"),
        (dict(successors=np.ones((3, 3), dtype=bool)), "successors must have shape"),
        (dict(subtask_names=["only one"]), "subtask_names must name 2"),
    ],
)
def test_shapes_are_checked(changes, message):
    with pytest.raises(ValueError, match=message):
        build(**changes)


def test_rows_of_p_must_be_probability_distributions():
    P = tiny_arrays()["transitions"].copy()
    P[1, 0, 1] = 0.9
    with pytest.raises(ValueError, match=r"transitions: row \(state 1, action 0\) sums to 0.9"):
        build(transitions=P)
    P = tiny_arrays()["transitions"].copy()
    P[0, 1] = [-0.5, 0.5, 1.0]
    with pytest.raises(ValueError, match="non-negative"):
        build(transitions=P)
    P[0, 1] = [np.nan, 0.0, 1.0]
    with pytest.raises(ValueError, match="finite"):
        build(transitions=P)
    sparse = [sp.csr_matrix(tiny_arrays()["transitions"][:, a]) for a in range(2)]
    sparse[1] = sp.csr_matrix(sparse[1] * 1.1)
    with pytest.raises(ValueError, match=r"row \(state 0, action 1\)"):
        build(transitions=sparse)


def test_jump_rows_at_final_states_must_be_distributions_and_others_are_ignored():
    T = tiny_arrays()["jumps"].copy()
    T[1, 2, 0] = 0.5
    with pytest.raises(ValueError, match=r"jumps: row \(subtask 'subtask_1', final state 2\) sums to 0.5"):
        build(jumps=T)
    T = tiny_arrays()["jumps"].copy()
    T[0, 0] = [7.0, -3.0, 0.0]  # a non-final state's row is never read
    assert build(jumps=T).num_final_pairs == 2


def test_eta_must_be_a_distribution_outside_the_initial_subtasks_final_states():
    with pytest.raises(ValueError, match="initial_distribution: row eta sums to 2"):
        build(initial_distribution=np.array([1.0, 1.0, 0.0]))
    with pytest.raises(ValueError, match="final for the initial subtask"):
        build(initial_distribution=np.array([0.5, 0.0, 0.5]))


@pytest.mark.parametrize("gamma", [0.0, 1.0, 1.5, -0.2, float("nan")])
def test_gamma_must_lie_in_the_open_unit_interval(gamma):
    with pytest.raises(ValueError, match=r"gamma must be a number in \(0, 1\)"):
        build(gamma=gamma)


def test_rewards_whose_values_would_overflow_are_refused():
    rewards = tiny_arrays()["rewards"]
    with pytest.raises(ValueError, match=r"rewards: max \|R\| / \(1 - gamma\).*overflow"):
        build(rewards=rewards * 1e307)
    with pytest.raises(ValueError, match="overflow"):
        build(rewards=rewards * 1e300, gamma=1 - 1e-9)  # the bound, not the rewards alone, decides
    mdp = build(rewards=rewards * 1e290)
    values = value_iteration(mdp).values
    assert np.isfinite(values).all() and np.abs(values).max() > 1e290


def test_a_jump_may_not_land_in_any_final_state():
    T = tiny_arrays()["jumps"].copy()
    T[0, 2] = [0.5, 0.0, 0.5]  # back into its own final state
    with pytest.raises(ValueError, match="can land in state 2, which is final"):
        build(jumps=T)
    final = tiny_arrays()["final"].copy()
    final[1] = [True, False, False]  # the landing state 0 is final for the other subtask
    T = tiny_arrays()["jumps"].copy()
    T[1, 0, 1] = 1.0
    with pytest.raises(ValueError, match=r"can land in state 0, which is final for \['subtask_1'\]"):
        build(final=final, jumps=T, initial_distribution=np.array([0.0, 1.0, 0.0]))
    sparse = [sp.csr_matrix(m) for m in tiny_arrays()["jumps"]]
    sparse[1] = sp.csr_matrix(np.array([[0, 0, 0], [0, 0, 0], [0, 0.5, 0.5]]))
    with pytest.raises(ValueError, match="can land in state 2"):
        build(jumps=sparse)


def test_every_subtask_needs_an_allowed_successor():
    with pytest.raises(ValueError, match="subtask 'subtask_1' has no allowed successor"):
        build(successors=np.array([[True, True], [False, False]]))
    assert build(successors=[[0, 1], [1, 0]]).successors.dtype == bool


def test_names_initial_subtask_and_input_forms_are_checked():
    with pytest.raises(ValueError, match="distinct"):
        build(subtask_names=["x", "x"])
    with pytest.raises(TypeError, match="not a string"):
        build(subtask_names="xy")
    with pytest.raises(ValueError, match="out of range"):
        build(initial_subtask=2)
    with pytest.raises(ValueError, match="unknown subtask"):
        build(initial_subtask="z", subtask_names=["x", "y"])
    assert build(initial_subtask="y", subtask_names=["x", "y"]).initial_subtask == 1
    with pytest.raises(TypeError, match="single sparse matrix"):
        build(transitions=sp.csr_matrix(np.eye(3)))
    with pytest.raises(ValueError, match="same shape"):
        build(transitions=[sp.identity(3), sp.identity(4)])
    with pytest.raises(TypeError, match="gamma must be a number"):
        build(gamma="0.9")


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**31 - 1), st.booleans(), st.floats(1e-6, 0.5))
def test_any_corrupted_transition_row_is_rejected(seed, sparse, amount):
    mdp = random_finite_mdp(6, 3, 2, successors_per_action=3, gamma=0.8, sparse=False, seed=seed)
    P = mdp.dense_transitions()
    rng = np.random.default_rng(seed)
    s, a = rng.integers(6), rng.integers(3)
    P[s, a, rng.integers(6)] += amount
    transitions = [sp.csr_matrix(P[:, b]) for b in range(3)] if sparse else P
    with pytest.raises(ValueError, match=rf"row \(state {s}, action {a}\)"):
        FiniteMultiTaskMDP(transitions, mdp.rewards, mdp.final, mdp.dense_jumps(), 0.8, mdp.initial_distribution)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_dense_and_sparse_inputs_describe_the_same_mdp(seed):
    dense = random_finite_mdp(9, 2, 3, successors_per_action=4, jump_support=2, gamma=0.7, seed=seed)
    sparse = random_finite_mdp(9, 2, 3, successors_per_action=4, jump_support=2, gamma=0.7, sparse=True, seed=seed)
    assert sparse.is_sparse and not dense.is_sparse
    np.testing.assert_allclose(sparse.dense_transitions(), dense.dense_transitions(), atol=1e-15)
    np.testing.assert_allclose(sparse.dense_jumps(), dense.dense_jumps(), atol=1e-15)
    np.testing.assert_allclose(value_iteration(sparse).values, value_iteration(dense).values, atol=1e-12)


def test_random_finite_mdp_is_deterministic_given_a_seed():
    a = random_finite_mdp(20, 3, 2, successors_per_action=5, seed=11)
    b = random_finite_mdp(20, 3, 2, successors_per_action=5, seed=11)
    c = random_finite_mdp(20, 3, 2, successors_per_action=5, seed=12)
    np.testing.assert_array_equal(a.dense_transitions(), b.dense_transitions())
    np.testing.assert_array_equal(a.rewards, b.rewards)
    assert not np.array_equal(a.rewards, c.rewards)
    assert ((a.dense_transitions() > 0).sum(axis=-1) == 5).all()
    with pytest.raises(ValueError, match="no ordinary state"):
        random_finite_mdp(2, 1, 2)


# --------------------------------------------------------------------------------------------
# The grid world.
# --------------------------------------------------------------------------------------------


def test_grid_rooms_geometry_and_trap():
    world = build_grid_rooms(slip=0.0)
    mdp = world.mdp
    assert mdp.num_states == 80 and mdp.num_actions == 4 and mdp.subtask_names == ("left", "right", "up")
    assert build_grid_rooms(scale=2).mdp.num_states == 320
    cell = world.state_of
    up, down, left, right = range(4)

    def move(x, y, action):
        states, probabilities = mdp.transition_probabilities(cell(x, y), action)
        assert probabilities.tolist() == [1.0]
        return tuple(world.cell_centres[states[0]])

    lane = (-0.5, -4.5)
    assert move(*lane, right) == lane  # the vertical bar
    assert move(-0.5, -3.5, up) == (-0.5, -3.5)  # the horizontal bar
    assert move(-0.5, -3.5, right) == (-0.5, -3.5)
    assert move(-2.5, -3.5, up) == (-2.5, -3.5)
    assert move(-2.5, -3.5, left) == (-3.5, -3.5)  # the lane's open west end
    assert move(-3.5, -3.5, up) == (-3.5, -2.5)
    assert move(0.5, -4.5, up) == (0.5, -3.5)
    assert move(0.5, -5.5, down) == (0.5, -5.5)  # the grid's edge
    assert move(3.5, 3.5, right) == (3.5, 3.5)  # a wall
    assert move(4.5, 0.5, right) == (5.5, 0.5)  # through the right door
    # Final cells: the outer half of each exit's door passage.
    for k, cells in enumerate([[(-5.5, -0.5), (-5.5, 0.5)], [(5.5, -0.5), (5.5, 0.5)], [(-0.5, 5.5), (0.5, 5.5)]]):
        assert sorted(np.flatnonzero(mdp.final[k]).tolist()) == sorted(cell(*c) for c in cells)
    # Each exit has one half that lands in the side lane (the trap) and one that lands at the start.
    for k, (into_lane, to_start) in enumerate(
        [((-5.5, -0.5), (-5.5, 0.5)), ((5.5, 0.5), (5.5, -0.5)), ((-0.5, 5.5), (0.5, 5.5))]
    ):
        assert mdp.jump_probabilities(k, cell(*into_lane))[0].tolist() == [cell(*lane)]
        assert mdp.jump_probabilities(k, cell(*to_start))[0].tolist() == [cell(0.5, -4.5)]
    assert world.start_states.tolist() == [cell(0.5, -4.5)]
    with pytest.raises(ValueError, match="not inside a free cell"):
        cell(3.5, 4.5)


def test_grid_rooms_rewards_and_slip():
    world = build_grid_rooms(slip=0.2, exit_bonus=25.0)
    mdp = world.mdp
    s = world.state_of(4.5, -0.5)
    states, probabilities = mdp.transition_probabilities(s, 3)  # right, towards the right exit
    landing = {tuple(world.cell_centres[t]): p for t, p in zip(states, probabilities)}
    assert landing == pytest.approx({(5.5, -0.5): 0.8, (4.5, 0.5): 0.1, (4.5, -0.5): 0.1})
    expected = sum(p * (-np.hypot(5 - x, 0 - y) / 10 + 25.0 * (x > 5)) for (x, y), p in landing.items())
    assert mdp.rewards[1, s, 3] == pytest.approx(expected)
    # The same move in subtask up pays no bonus.
    assert mdp.rewards[2, s, 3] < 0


def test_grid_rooms_value_is_finite_and_the_adversary_uses_the_trap():
    world = build_grid_rooms()
    result = value_iteration(world.mdp)
    lane, start = world.state_of(-0.5, -4.5), world.state_of(0.5, -4.5)
    # Entering the lane is worth less for every subtask except (almost) left, whose exit it faces.
    assert result.values[1, lane] < result.values[1, start] - 10
    assert result.values[2, lane] < result.values[2, start] - 10
    for k in range(3):
        exits = np.flatnonzero(world.mdp.final[k])
        into_lane = [e for e in exits if world.mdp.jump_probabilities(k, e)[0][0] == lane]
        # The adversary's choice after the lane half of an exit is the worst subtask from the lane.
        assert result.adversary[k, into_lane[0]] == int(np.argmin(result.values[:, lane]))


# --------------------------------------------------------------------------------------------
# The envs.
# --------------------------------------------------------------------------------------------


def stochastic_mdp(seed: int = 0) -> FiniteMultiTaskMDP:
    return random_finite_mdp(
        8, 3, 3, successors_per_action=3, jump_support=3, final_per_subtask=1, gamma=0.9, seed=seed
    )


def test_registered_grid_rooms_passes_the_env_checkers():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("RobustGridRooms-v0", render_mode="rgb_array")
        gym_check_env(env.unwrapped)
        sb3_check_env(GridRoomsEnv(), warn=True)
        sb3_check_env(GridRoomsEnv(scale=2, render_mode="rgb_array"), warn=True)
        # No spec (not made by gymnasium.make): its render modes are checked in the rendering test.
        gym_check_env(FiniteMultiTaskEnv(stochastic_mdp()), skip_render_check=True)
        sb3_check_env(FiniteMultiTaskEnv(stochastic_mdp(), max_episode_steps=50), warn=True)
        assert check_multitask_env(FiniteMultiTaskEnv(stochastic_mdp(), max_episode_steps=50)) > 0
        env.close()


def test_spaces_and_observations():
    env = GridRoomsEnv()
    assert env.observation_space == gym.spaces.Dict(
        {"observation": gym.spaces.Discrete(80), "subtask": gym.spaces.Discrete(3)}
    )
    assert env.action_space == gym.spaces.Discrete(4)
    assert env.completion_bonus == 0.0 and env.gamma == 0.99 and env.subtasks == ("left", "right", "up")
    observation, info = env.reset(seed=0)
    assert observation["observation"] == env.world.start_states[0] and info == {"subtasks_completed": 0}
    assert env.observation_space.contains(observation)


def test_seeding_is_deterministic():
    def rollout(seed):
        env = FiniteMultiTaskEnv(stochastic_mdp(), random_initial_subtask=True, max_episode_steps=200)
        env.action_space.seed(seed)
        observation, _ = env.reset(seed=seed)
        trace = [(int(observation["observation"]), int(observation["subtask"]))]
        for _ in range(200):
            observation, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            trace.append((int(observation["observation"]), int(observation["subtask"]), reward))
            if terminated or truncated:
                break
        return trace

    check_determinism(FiniteMultiTaskEnv(stochastic_mdp(), random_initial_subtask=True, max_episode_steps=200), seed=3)
    assert rollout(3) != rollout(4)


def test_steps_follow_p_and_pay_r():
    mdp = stochastic_mdp(1)
    env = FiniteMultiTaskEnv(mdp, initial_subtask=0)
    state = int(np.flatnonzero(mdp.nonfinal[0])[0])
    counts = np.zeros(mdp.num_states)
    n = 6000
    env.reset(seed=0)
    for _ in range(n):
        env.reset(options={"initial_state": state})
        observation, reward, *_, info = env.step(2)
        assert reward == mdp.rewards[0, state, 2]
        counts[info["completion_observation"] if info["subtask_completed"] else observation["observation"]] += 1
    expected = mdp.dense_transitions()[state, 2]
    assert np.abs(counts / n - expected).max() < 4 * np.sqrt(0.25 / n)


class RecordingAdversary(Adversary):
    """Picks the last allowed subtask and remembers what it saw."""

    def __init__(self):
        self.contexts: list[AdversaryContext] = []

    def choose(self, context):
        self.contexts.append(context)
        return int(np.flatnonzero(context.allowed)[-1])


def test_stochastic_jump_is_drawn_once_and_shared_by_all_candidates():
    mdp = stochastic_mdp(2)
    adversary = RecordingAdversary()
    env = FiniteMultiTaskEnv(mdp, adversary=adversary)
    env.reset(seed=1)
    landings = {}
    for _ in range(4000):
        before = (int(env.state), env.current_subtask)
        observation, _, _, _, info = env.step(int(env.np_random.integers(mdp.num_actions)))
        if info["subtask_completed"]:
            candidates = info["candidate_observations"]
            assert candidates.shape == (mdp.num_subtasks,) and (candidates == candidates[0]).all()
            assert observation["observation"] == candidates[0]
            assert observation["subtask"] == info["next_subtask"] == adversary.contexts[-1].allowed.nonzero()[0][-1]
            key = (before[1], int(info["completion_observation"]))
            landings.setdefault(key, []).append(int(candidates[0]))
    assert landings
    T = mdp.dense_jumps()
    for (subtask, final_state), landed in landings.items():
        frequencies = np.bincount(landed, minlength=mdp.num_states) / len(landed)
        assert np.abs(frequencies - T[subtask, final_state]).max() < 4 * np.sqrt(0.25 / len(landed)) + 1e-12


class BestResponse(Adversary):
    """The solver's adversary on a deterministic-jump MDP: argmin over next subtasks of V(landing, .)."""

    def __init__(self, values):
        self.values = values

    def choose(self, context):
        landing = int(context.candidate_observations[0])
        scores = np.where(context.allowed, self.values[:, landing], np.inf)
        return int(np.argmin(scores))


def test_env_returns_match_the_exact_worst_case_value():
    """Monte Carlo returns of the greedy options against the best response equal J_G."""
    world = build_grid_rooms(gamma=0.9)
    result = value_iteration(world.mdp)
    game = evaluate_options(world.mdp, result.policy)
    env = GridRoomsEnv(
        gamma=0.9,
        initial_subtask="up",
        subtask_time_limit=None,
        max_episode_steps=180,
        adversary=BestResponse(game.values),
    )
    returns = []
    env.reset(seed=0)
    for _ in range(300):
        observation, _ = env.reset()
        total, discount = 0.0, 1.0
        while True:
            action = result.policy[observation["subtask"], observation["observation"]]
            observation, reward, terminated, truncated, _ = env.step(action)
            total += discount * reward
            discount *= 0.9
            if terminated or truncated:
                break
        returns.append(total)
    truncation = 0.9**180 * np.abs(world.mdp.rewards).max() / 0.1
    error = np.std(returns) / np.sqrt(len(returns))
    assert np.mean(returns) == pytest.approx(game.objective, abs=4 * error + truncation + 1e-6)


def test_fixed_tasks_initial_states_and_options():
    mdp = stochastic_mdp(3)
    env = FiniteMultiTaskEnv(mdp, max_episode_steps=10_000)
    env.reset(seed=0, options={"task": [0, 2, 1]})
    completions, info = 0, {}
    for _ in range(10_000):
        _, _, terminated, truncated, info = env.step(0)
        completions += info["subtask_completed"]
        if terminated or truncated:
            break
    assert terminated and info["is_success"] and completions == 3 and env.history == [0, 2, 1]
    final_state = int(np.flatnonzero(mdp.final[0])[0])
    with pytest.raises(ValueError, match="already completes"):
        env.reset(options={"initial_state": final_state, "initial_subtask": 0})
    with pytest.raises(ValueError, match="out of range"):
        env.reset(options={"initial_state": 99})
    with pytest.raises(ValueError, match="integer state"):
        env.reset(options={"initial_state": 1.5})
    with pytest.raises(ValueError, match="contradict"):
        FiniteMultiTaskEnv(mdp, initial_subtask=1, random_initial_subtask=True)
    with pytest.raises(TypeError, match="FiniteMultiTaskMDP"):
        FiniteMultiTaskEnv("grid")
    arrays = tiny_arrays()
    lonely = FiniteMultiTaskMDP(
        **{
            **arrays,
            "initial_distribution": np.array([0.0, 0.0, 1.0]),
            "final": np.array([[False, False, False], [False, False, True]]),
        }
    )
    with pytest.raises(ValueError, match="no mass outside"):
        FiniteMultiTaskEnv(lonely, random_initial_subtask=True)
    assert FiniteMultiTaskEnv(lonely).reset(seed=0)[0]["observation"] == 2


def test_rendering_draws_the_grid_and_the_agent():
    env = gym.make("RobustGridRooms-v0", render_mode="rgb_array", initial_subtask="right")
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (360, 360, 3) and first.dtype == np.uint8
    assert len(np.unique(first.reshape(-1, 3), axis=0)) >= 6  # walls, floor, grid, exits, start, agent
    env.step(0)
    assert not np.array_equal(env.render(), first)
    generic = FiniteMultiTaskEnv(stochastic_mdp(), render_mode="rgb_array", render_size=120)
    generic.reset(seed=0)
    assert generic.render().shape == (120, 120, 3)
    assert FiniteMultiTaskEnv(stochastic_mdp()).render() is None
