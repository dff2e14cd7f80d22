"""The exact solvers and Robust Option Q-learning (``robust_options.algos.tabular``).

Checked against independent computations: a brute force over deterministic option policies and
adversary responses (dense linear solves of the game G built here from the raw arrays), hand-solved
instances, open-loop task enumeration for Theorem 2.1, and the theorems' own properties.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robust_options.algos.tabular import (
    TabularResult,
    async_value_iteration,
    bellman_operator,
    evaluate_options,
    extend_values,
    robust_q_learning,
    value_iteration,
)
from robust_options.envs.finite import FiniteMultiTaskMDP, build_grid_rooms, random_finite_mdp

PROPERTY_SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def random_successors(num_subtasks: int, seed: int) -> np.ndarray:
    """A random successor relation with at least one allowed successor per subtask."""
    rng = np.random.default_rng(seed)
    allowed = rng.random((num_subtasks, num_subtasks)) < 0.5
    allowed[np.arange(num_subtasks), rng.integers(num_subtasks, size=num_subtasks)] = True
    return allowed


@st.composite
def small_mdps(draw, max_states: int = 7, sparse: bool | None = None):
    """Random finite multi-task MDPs of a few states, with random successor constraints."""
    num_subtasks = draw(st.integers(1, 3))
    num_states = draw(st.integers(num_subtasks + 1, max_states))
    num_actions = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2**31 - 1))
    width = draw(st.one_of(st.none(), st.integers(1, num_states)))
    gamma = draw(st.sampled_from([0.5, 0.8, 0.9]))
    return random_finite_mdp(
        num_states,
        num_actions,
        num_subtasks,
        successors_per_action=width,
        jump_support=draw(st.integers(1, num_states - num_subtasks)),
        gamma=gamma,
        sparse=draw(st.booleans()) if sparse is None else sparse,
        allowed_successors=random_successors(num_subtasks, seed),
        seed=seed,
    )


def s1_norm(a: np.ndarray, b: np.ndarray, mdp: FiniteMultiTaskMDP) -> float:
    """Sup norm of a - b over S_1 (where the options act)."""
    return float(np.abs(a - b)[mdp.nonfinal].max())


# --------------------------------------------------------------------------------------------
# Independent reference: the game G as dense linear systems, built from the raw arrays.
# --------------------------------------------------------------------------------------------


def game_values(mdp: FiniteMultiTaskMDP, pi1: np.ndarray, pi2: np.ndarray) -> np.ndarray:
    """``V^{pi1, pi2}`` on all of S x Sigma, ``(K, S)``, by one dense solve of the game's chain."""
    P, T, R, F = mdp.dense_transitions(), mdp.dense_jumps(), mdp.rewards, mdp.final
    K, S = F.shape
    M = np.zeros((K * S, K * S))
    r = np.zeros(K * S)
    for k in range(K):
        for s in range(S):
            i = k * S + s
            if F[k, s]:  # adversary's turn: no reward, no discount, jump into the chosen subtask
                nxt = pi2[k, s]
                M[i, nxt * S : (nxt + 1) * S] = T[k, s]
            else:
                a = pi1[k, s]
                r[i] = R[k, s, a]
                M[i, k * S : (k + 1) * S] = mdp.gamma * P[s, a]
    return np.linalg.solve(np.eye(K * S) - M, r).reshape(K, S)


def brute_force(mdp: FiniteMultiTaskMDP):
    """Enumerate deterministic option policies and adversary responses.

    Returns ``(policies, worst)``: every option policy ``pi1`` and, per policy, the pointwise
    minimum of ``V^{pi1, pi2}`` over all deterministic stationary ``pi2``.
    """
    K, S = mdp.final.shape
    agent_pairs = np.argwhere(mdp.nonfinal)
    final_pairs = np.argwhere(mdp.final)
    policies, worst = [], []
    responses = [np.flatnonzero(mdp.successors[k]) for k, _ in final_pairs]
    for actions in itertools.product(range(mdp.num_actions), repeat=len(agent_pairs)):
        pi1 = np.zeros((K, S), dtype=np.int64)
        pi1[tuple(agent_pairs.T)] = actions
        best = np.full((K, S), np.inf)
        for choice in itertools.product(*responses):
            pi2 = np.zeros((K, S), dtype=np.int64)
            if len(final_pairs):
                pi2[tuple(final_pairs.T)] = choice
            best = np.minimum(best, game_values(mdp, pi1, pi2))
        policies.append(pi1)
        worst.append(best)
    return policies, np.array(worst)


def brute_force_instance(seed: int) -> FiniteMultiTaskMDP:
    rng = np.random.default_rng(seed)
    num_subtasks = int(rng.integers(1, 4))
    num_states = num_subtasks + int(rng.integers(1, 3))
    num_actions = 2 if num_subtasks * num_states - num_subtasks <= 8 else 1  # keeps the enumeration small
    return random_finite_mdp(
        num_states,
        num_actions,
        num_subtasks,
        jump_support=int(rng.integers(1, num_states - num_subtasks + 1)),
        gamma=float(rng.choice([0.5, 0.8, 0.9])),
        allowed_successors=random_successors(num_subtasks, seed),
        seed=seed,
    )


@pytest.mark.parametrize("seed", range(12))
def test_value_iteration_matches_brute_force(seed):
    mdp = brute_force_instance(seed)
    policies, worst = brute_force(mdp)
    optimum = worst.max(axis=0)  # V*(s, sigma) = max_pi1 min_pi2 V^{pi1, pi2}, pointwise
    result = value_iteration(mdp, tol=1e-12)
    assert result.converged
    np.testing.assert_allclose(result.values, optimum, atol=1e-9)
    # One option policy is optimal everywhere (Theorem 3.2), and the greedy one is such a policy.
    best_overall = worst[np.argmax((worst >= optimum - 1e-9).all(axis=(1, 2)))]
    np.testing.assert_allclose(best_overall, optimum, atol=1e-9)
    np.testing.assert_allclose(evaluate_options(mdp, result.policy).values, optimum, atol=1e-9)
    assert result.objective == pytest.approx(mdp.initial_distribution @ optimum[mdp.initial_subtask], abs=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_evaluate_options_matches_brute_force_for_every_policy(seed):
    mdp = brute_force_instance(100 + seed)
    policies, worst = brute_force(mdp)
    for pi1, expected in zip(policies, worst):
        result = evaluate_options(mdp, pi1)
        assert result.converged
        np.testing.assert_allclose(result.values, expected, atol=1e-9)
        assert result.objective == pytest.approx(mdp.initial_distribution @ expected[mdp.initial_subtask], abs=1e-9)
        # The reported best response attains the minimum.
        response = np.where(result.adversary >= 0, result.adversary, 0)
        np.testing.assert_allclose(game_values(mdp, pi1, response), expected, atol=1e-9)


# --------------------------------------------------------------------------------------------
# Value iteration: fixed point, contraction (Theorem 3.3, Lemmas A.1 and A.2).
# --------------------------------------------------------------------------------------------


@PROPERTY_SETTINGS
@given(small_mdps())
def test_value_iteration_reaches_the_fixed_point(mdp):
    tol = 1e-9
    result = value_iteration(mdp, tol=tol)
    assert isinstance(result, TabularResult) and result.converged
    assert result.residual <= tol
    assert result.iterations == len(result.residuals)
    assert s1_norm(bellman_operator(mdp, result.values), result.values, mdp) <= tol
    # Shapes and the conventions of the result.
    K, S, A = mdp.num_subtasks, mdp.num_states, mdp.num_actions
    assert result.values.shape == (K, S) and result.q_values.shape == (K, S, A)
    np.testing.assert_array_equal(result.q_values.max(axis=-1), result.values)
    np.testing.assert_array_equal(result.policy, np.where(mdp.nonfinal, result.q_values.argmax(-1), 0))
    extended, adversary = extend_values(mdp, result.values)
    np.testing.assert_array_equal(extended, result.values)
    np.testing.assert_array_equal(adversary, result.adversary)
    assert ((result.adversary >= 0) == mdp.final).all()
    chosen = result.adversary[mdp.final]
    owners = np.nonzero(mdp.final)[0]
    assert mdp.successors[owners, chosen].all()


@PROPERTY_SETTINGS
@given(small_mdps(), st.integers(0, 2**31 - 1))
def test_bellman_operator_is_a_gamma_contraction(mdp, seed):
    rng = np.random.default_rng(seed)
    K, S = mdp.num_subtasks, mdp.num_states
    ratios = []
    for _ in range(20):
        scale = rng.choice([0.1, 1.0, 100.0])
        v1, v2 = rng.normal(scale=scale, size=(2, K, S))
        distance = s1_norm(v1, v2, mdp)
        ratios.append(s1_norm(bellman_operator(mdp, v1), bellman_operator(mdp, v2), mdp) / distance)
    assert max(ratios) <= mdp.gamma + 1e-12
    # The modulus is exactly gamma: a constant shift on S_1 comes out multiplied by gamma.
    v = rng.normal(size=(K, S))
    shifted = bellman_operator(mdp, v + 3.0) - bellman_operator(mdp, v)
    np.testing.assert_allclose(shifted[mdp.nonfinal], 3.0 * mdp.gamma, atol=1e-9)


@PROPERTY_SETTINGS
@given(small_mdps(), st.integers(0, 2**31 - 1))
def test_extension_is_an_isometry_and_ignores_final_entries(mdp, seed):
    """Lemma A.1: ``||[[V1]] - [[V2]]|| = ||V1 - V2||`` (sup over all of S x Sigma vs over S_1)."""
    rng = np.random.default_rng(seed)
    v1, v2 = rng.normal(size=(2, mdp.num_subtasks, mdp.num_states))
    e1, _ = extend_values(mdp, v1)
    e2, _ = extend_values(mdp, v2)
    assert np.abs(e1 - e2).max() == pytest.approx(s1_norm(v1, v2, mdp), rel=1e-12)
    np.testing.assert_array_equal(e1[mdp.nonfinal], v1[mdp.nonfinal])
    garbage = v1 + 1e6 * mdp.final
    np.testing.assert_array_equal(extend_values(mdp, garbage)[0], e1)
    # At s in F_sigma: the min over allowed next subtasks of the jump's expectation.
    T = mdp.dense_jumps()
    for sigma, s in np.argwhere(mdp.final):
        options = [T[sigma, s] @ v1[nxt] for nxt in np.flatnonzero(mdp.successors[sigma])]
        assert e1[sigma, s] == pytest.approx(min(options), abs=1e-12)


# --------------------------------------------------------------------------------------------
# Asynchronous value iteration (Theorems 3.4 and 3.5).
# --------------------------------------------------------------------------------------------


@PROPERTY_SETTINGS
@given(small_mdps(), st.sampled_from([None, 1, 2, 5, 20]))
def test_async_value_iteration_converges_to_the_same_values(mdp, inner_steps):
    tol = 1e-10
    reference = value_iteration(mdp, tol=tol)
    result = async_value_iteration(mdp, inner_steps=inner_steps, tol=tol)
    assert result.converged and result.residual <= tol
    bound = 2 * mdp.gamma * tol / (1 - mdp.gamma) + 1e-12
    assert np.abs(result.values - reference.values).max() <= bound
    assert result.objective == pytest.approx(reference.objective, abs=bound)
    assert result.inner_iterations.shape == (result.iterations, mdp.num_subtasks)
    if inner_steps is not None:
        np.testing.assert_array_equal(result.inner_iterations[:-1], inner_steps)


def test_async_with_one_inner_step_is_value_iteration():
    mdp = random_finite_mdp(30, 3, 3, successors_per_action=4, gamma=0.9, sparse=True, seed=3)
    plain = value_iteration(mdp, tol=1e-10)
    one = async_value_iteration(mdp, inner_steps=1, tol=1e-10)
    assert one.iterations == plain.iterations
    np.testing.assert_allclose(one.values, plain.values, rtol=0, atol=1e-12)


def test_more_inner_steps_need_fewer_outer_iterations():
    mdp = build_grid_rooms(gamma=0.95).mdp
    counts = [async_value_iteration(mdp, inner_steps=m, tol=1e-8).iterations for m in (1, 4, 16, None)]
    assert counts == sorted(counts, reverse=True) and counts[-1] < counts[0] / 4


@pytest.mark.parametrize("inner_steps", [None, 3])
def test_parallel_subtask_solves_give_identical_results(inner_steps):
    mdp = random_finite_mdp(300, 3, 4, successors_per_action=5, final_per_subtask=10, gamma=0.9, sparse=True, seed=5)
    sequential = async_value_iteration(mdp, inner_steps=inner_steps, tol=1e-9)
    parallel = async_value_iteration(mdp, inner_steps=inner_steps, tol=1e-9, n_workers=2)
    for field in ("values", "q_values", "policy", "adversary", "residuals", "inner_iterations"):
        np.testing.assert_array_equal(getattr(parallel, field), getattr(sequential, field))
    assert parallel.iterations == sequential.iterations and parallel.objective == sequential.objective


# --------------------------------------------------------------------------------------------
# The adversary matters: a hand-solved instance, and the bug of ignoring it.
# --------------------------------------------------------------------------------------------


def trap_instance(successors=None) -> FiniteMultiTaskMDP:
    """Two subtasks ``a``, ``b`` leave the start 0 by a near exit 2 (reward 1) or a far exit 3 (reward 0).

    The near exit jumps into a trap 1 that costs 3 in subtask ``a`` and nothing in ``b``; the far
    exit jumps back to the start. gamma = 1/2. By hand: the adversary sends the near exit into
    ``a`` (value -3 + V(0, a) / 2), so the far exit is optimal and V(0, .) = 0. Ignoring the
    adversary (staying in ``b`` after the jump) gives V(0, b) = 1 + V(0, b) / 4, i.e. 4/3.
    """
    P = np.zeros((4, 2, 4))
    P[0, 0, 2] = P[0, 1, 3] = 1.0  # near, far
    P[1, :, 0] = 1.0  # out of the trap
    P[2, :, 0] = P[3, :, 0] = 1.0  # (only reached as final states)
    R = np.zeros((2, 4, 2))
    R[:, 0, 0] = 1.0
    R[0, 1, :] = -3.0
    final = np.zeros((2, 4), dtype=bool)
    final[:, 2] = final[:, 3] = True
    T = np.zeros((2, 4, 4))
    T[:, 2, 1] = 1.0
    T[:, 3, 0] = 1.0
    eta = np.array([1.0, 0.0, 0.0, 0.0])
    return FiniteMultiTaskMDP(
        P, R, final, T, 0.5, eta, initial_subtask=1, successors=successors, subtask_names=["a", "b"]
    )


def average_adversary_values(mdp: FiniteMultiTaskMDP, iterations: int = 200) -> np.ndarray:
    """A buggy operator: the average over next subtasks instead of the minimum."""
    P, T, R, F = mdp.dense_transitions(), mdp.dense_jumps(), mdp.rewards, mdp.final
    V = np.zeros(F.shape)
    for _ in range(iterations):
        extended = np.where(F, (T @ V.T).mean(axis=-1), V)
        V = (R + mdp.gamma * np.einsum("sat,kt->ksa", P, extended)).max(axis=-1)
    return V


def test_hand_solved_trap_instance():
    mdp = trap_instance()
    result = value_iteration(mdp, tol=1e-13)
    expected = np.array([[0.0, -3.0, -3.0, 0.0], [0.0, 0.0, -3.0, 0.0]])
    np.testing.assert_allclose(result.values, expected, atol=1e-11)
    assert (result.policy[:, 0] == 1).all()  # the far exit
    assert (result.adversary[:, 2] == 0).all()  # the trap is entered in subtask a
    assert result.objective == pytest.approx(0.0, abs=1e-11)


def test_ignoring_the_adversary_gives_a_different_answer():
    mdp = trap_instance()
    correct = value_iteration(mdp, tol=1e-13)
    # Bug 1: after a jump, take V(s', sigma) (the same subtask) instead of the min over next subtasks.
    ignoring = value_iteration(trap_instance(successors=np.eye(2, dtype=bool)), tol=1e-13)
    assert ignoring.values[1, 0] == pytest.approx(4 / 3, abs=1e-10)
    assert ignoring.policy[1, 0] == 0  # the near exit, into the trap
    assert np.abs(ignoring.values - correct.values).max() > 1.0
    # Bug 2: average over next subtasks: V(0, .) = 1/3, also the near exit.
    averaged = average_adversary_values(mdp)
    np.testing.assert_allclose(averaged[:, 0], 1 / 3, atol=1e-10)
    assert np.abs(averaged - correct.values).max() > 0.3
    # The options that ignore the adversary are worse against it: J_G drops from 0.
    assert evaluate_options(mdp, ignoring.policy).objective < correct.objective - 0.5


def test_grid_rooms_options_that_ignore_the_adversary_lose_to_it():
    world = build_grid_rooms()
    robust = value_iteration(world.mdp)
    ignoring = value_iteration(build_grid_rooms(successors=np.eye(3, dtype=bool)).mdp)
    assert (ignoring.policy != robust.policy)[world.mdp.nonfinal].any()
    worst_case = evaluate_options(world.mdp, ignoring.policy).objective
    assert worst_case < robust.objective - 10.0
    # The robust options' exact worst-case value is the game's value (Theorem 3.2).
    assert evaluate_options(world.mdp, robust.policy).objective == pytest.approx(robust.objective, abs=1e-5)


# --------------------------------------------------------------------------------------------
# evaluate_options, Theorems 3.1 (reduction) and 3.2 (optimal options).
# --------------------------------------------------------------------------------------------


@PROPERTY_SETTINGS
@given(small_mdps(), st.integers(0, 2**31 - 1))
def test_greedy_options_are_optimal_and_others_are_not_better(mdp, seed):
    result = value_iteration(mdp, tol=1e-11)
    bound = 2e-11 / (1 - mdp.gamma)
    greedy = evaluate_options(mdp, result.policy)
    assert greedy.objective == pytest.approx(result.objective, abs=bound)
    np.testing.assert_allclose(greedy.values, result.values, atol=bound)
    rng = np.random.default_rng(seed)
    for _ in range(5):
        other = rng.integers(mdp.num_actions, size=(mdp.num_subtasks, mdp.num_states))
        assert (evaluate_options(mdp, other).values <= result.values + bound).all()


@PROPERTY_SETTINGS
@given(small_mdps(), st.integers(0, 2**31 - 1))
def test_evaluate_options_methods_agree_and_accept_stochastic_policies(mdp, seed):
    rng = np.random.default_rng(seed)
    K, S, A = mdp.num_subtasks, mdp.num_states, mdp.num_actions
    probabilities = rng.dirichlet(np.ones(A), size=(K, S))
    exact = evaluate_options(mdp, probabilities, method="policy_iteration")
    iterated = evaluate_options(mdp, probabilities, method="value_iteration", tol=1e-12)
    np.testing.assert_allclose(exact.values, iterated.values, atol=1e-9)
    assert exact.residual <= 1e-9
    actions = rng.integers(A, size=(K, S))
    one_hot = np.eye(A)[actions]
    np.testing.assert_allclose(evaluate_options(mdp, one_hot).values, evaluate_options(mdp, actions).values, atol=1e-10)


def open_loop_returns(mdp: FiniteMultiTaskMDP, pi1: np.ndarray, length: int) -> dict[tuple[int, ...], float]:
    """Expected discounted return of the options on every task prefix of ``length`` subtasks.

    The configuration chain of Section 2 over (state, position in the task), built from the raw
    arrays; the return after the last subtask's completion is cut off (counted as 0).
    """
    P, T, R, F = mdp.dense_transitions(), mdp.dense_jumps(), mdp.rewards, mdp.final
    S = mdp.num_states
    tasks = [(mdp.initial_subtask,)]
    for _ in range(length - 1):
        tasks = [(*t, nxt) for t in tasks for nxt in np.flatnonzero(mdp.successors[t[-1]])]
    returns = {}
    for task in tasks:
        M = np.zeros((length * S, length * S))
        r = np.zeros(length * S)
        for i, sigma in enumerate(task):
            for s in np.flatnonzero(~F[sigma]):
                a = pi1[sigma, s]
                r[i * S + s] = R[sigma, s, a]
                for s2 in np.flatnonzero(P[s, a]):
                    p = mdp.gamma * P[s, a, s2]
                    if not F[sigma, s2]:
                        M[i * S + s, i * S + s2] += p
                    elif i + 1 < length:
                        M[i * S + s, (i + 1) * S : (i + 2) * S] += p * T[sigma, s2]
        values = np.linalg.solve(np.eye(length * S) - M, r)
        returns[task] = float(mdp.initial_distribution @ values[:S])
    return returns


@pytest.mark.parametrize("seed", range(8))
def test_reduction_theorem_worst_task_is_no_worse_than_the_game_value(seed):
    """Theorem 3.1 of the paper (the issue's "Theorem 2.1"): J(Pi(pi_1)) >= J_G(pi_1)."""
    mdp = random_finite_mdp(5, 2, 2, gamma=0.5, allowed_successors=random_successors(2, seed), seed=seed)
    length = 8
    # Each subtask takes at least one step, so cutting after `length` subtasks loses at most this.
    truncation = mdp.gamma**length * np.abs(mdp.rewards).max() / (1 - mdp.gamma)
    rng = np.random.default_rng(seed)
    policies = [value_iteration(mdp, tol=1e-12).policy] + [
        rng.integers(mdp.num_actions, size=(mdp.num_subtasks, mdp.num_states)) for _ in range(3)
    ]
    for pi1 in policies:
        worst_task = min(open_loop_returns(mdp, pi1, length).values())
        assert worst_task >= evaluate_options(mdp, pi1).objective - truncation - 1e-10


def test_reduction_theorem_can_be_strict_when_the_adversary_sees_the_state():
    """Theorem 3.1's inequality can be strict: ``go`` ends in f1 or f2 by a coin flip, A punishes after f1, B after f2.

    The closed-loop adversary always punishes (J_G = -gamma / (1 - gamma^2)); a fixed task only
    half the time.
    """
    gamma = 0.6
    go, a, b = 0, 1, 2
    P = np.zeros((6, 1, 6))
    P[0, 0, [1, 2]] = 0.5  # start -> f1 | f2
    P[3, 0, 5] = P[4, 0, 5] = 1.0  # landing states -> the end of A or B
    P[1, 0, 5] = P[2, 0, 5] = P[5, 0, 0] = 1.0
    R = np.zeros((3, 6, 1))
    R[a, 3, 0] = -1.0
    R[b, 4, 0] = -1.0
    final = np.zeros((3, 6), dtype=bool)
    final[go, [1, 2]] = True
    final[[a, b], 5] = True
    T = np.zeros((3, 6, 6))
    T[go, 1, 3] = T[go, 2, 4] = 1.0
    T[[a, b], 5, 0] = 1.0
    successors = np.array([[False, True, True], [True, False, False], [True, False, False]])
    eta = np.eye(6)[0]
    mdp = FiniteMultiTaskMDP(P, R, final, T, gamma, eta, successors=successors, subtask_names=["go", "A", "B"])
    policy = np.zeros((3, 6), dtype=np.int64)
    game = evaluate_options(mdp, policy).objective
    assert game == pytest.approx(-gamma / (1 - gamma**2), abs=1e-12)
    assert value_iteration(mdp, tol=1e-13).objective == pytest.approx(game, abs=1e-11)
    worst_task = min(open_loop_returns(mdp, policy, 12).values())
    assert worst_task == pytest.approx(-0.5 * gamma / (1 - gamma**2), abs=gamma**12 / (1 - gamma))
    assert worst_task > game + 0.2


# --------------------------------------------------------------------------------------------
# Robust Option Q-learning (Theorem 4.1).
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_robust_q_learning_converges_to_q_star(seed):
    mdp = random_finite_mdp(6, 2, 2, gamma=0.8, allowed_successors=random_successors(2, seed), seed=seed)
    optimum = value_iteration(mdp, tol=1e-12)
    result = robust_q_learning(mdp, 3_000_000, seed=seed)
    scale = np.abs(optimum.values).max()
    # Stated tolerance: 1.5% of the largest value (|Q*| <= max|R| / (1 - gamma) = 5 here).
    assert np.abs(result.q_values - optimum.q_values).max() <= 0.015 * max(scale, 1.0) + 0.02
    assert result.residual <= 0.05
    assert (result.visits[mdp.nonfinal] > 0).all() and (result.visits[mdp.final] == 0).all()
    assert result.visits.sum() == result.iterations == 3_000_000
    np.testing.assert_array_equal(result.policy[mdp.nonfinal], optimum.policy[mdp.nonfinal])


def test_robust_q_learning_is_deterministic_given_a_seed():
    mdp = random_finite_mdp(6, 2, 3, gamma=0.8, seed=4)
    first = robust_q_learning(mdp, 50_000, seed=7)
    second = robust_q_learning(mdp, 50_000, seed=7)
    other = robust_q_learning(mdp, 50_000, seed=8)
    np.testing.assert_array_equal(first.q_values, second.q_values)
    np.testing.assert_array_equal(first.visits, second.visits)
    assert not np.array_equal(first.q_values, other.q_values)


def test_robust_q_learning_from_the_initial_distribution_learns_the_objective():
    mdp = trap_instance()
    result = robust_q_learning(mdp, 200_000, starts="initial", episode_length=50, seed=0)
    assert result.objective == pytest.approx(0.0, abs=0.05)
    assert result.policy[1, 0] == 1  # the far exit, as the hand solution


def test_robust_q_learning_uses_the_min_over_next_subtasks():
    """Against the same instance with the adversary removed the learned values must differ."""
    honest = robust_q_learning(trap_instance(), 300_000, seed=1)
    ignoring = robust_q_learning(trap_instance(successors=np.eye(2, dtype=bool)), 300_000, seed=1)
    assert honest.q_values[1, 0].max() == pytest.approx(0.0, abs=0.05)
    assert ignoring.q_values[1, 0].max() == pytest.approx(4 / 3, abs=0.05)


def test_robust_q_learning_on_grid_rooms_finds_the_robust_exits():
    world = build_grid_rooms(gamma=0.9)
    optimum = value_iteration(world.mdp)
    result = robust_q_learning(world.mdp, 20_000_000, epsilon=0.3, seed=0)
    learned = evaluate_options(world.mdp, result.policy).objective
    assert learned >= optimum.objective - 0.05 * abs(optimum.objective)


# --------------------------------------------------------------------------------------------
# Argument validation.
# --------------------------------------------------------------------------------------------


def test_solver_arguments_are_validated():
    mdp = trap_instance()
    with pytest.raises(TypeError, match="FiniteMultiTaskMDP"):
        value_iteration("not an mdp")
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="tol"):
            value_iteration(mdp, tol=bad)
    with pytest.raises(ValueError, match="max_iterations"):
        value_iteration(mdp, max_iterations=0)
    with pytest.raises(ValueError, match="initial_values"):
        value_iteration(mdp, initial_values=np.zeros((3, 4)))
    with pytest.raises(ValueError, match="inner_steps"):
        async_value_iteration(mdp, inner_steps=0)
    with pytest.raises(ValueError, match="max_policy_rounds"):
        async_value_iteration(mdp, max_policy_rounds=0)
    with pytest.raises(ValueError, match="n_workers"):
        async_value_iteration(mdp, n_workers=0)
    with pytest.raises(ValueError, match="mp_context"):
        async_value_iteration(mdp, n_workers=2, mp_context="teleport")
    with pytest.raises(ValueError, match="policy"):
        evaluate_options(mdp, np.zeros((2, 3), dtype=int))
    with pytest.raises(ValueError, match="not an action"):
        evaluate_options(mdp, np.full((2, 4), 2))
    with pytest.raises(TypeError, match="integer actions"):
        evaluate_options(mdp, np.zeros((2, 4)))
    with pytest.raises(ValueError, match="sums to"):
        evaluate_options(mdp, np.full((2, 4, 2), 0.3))
    with pytest.raises(ValueError, match="method"):
        evaluate_options(mdp, np.zeros((2, 4), dtype=int), method="guess")
    with pytest.raises(ValueError, match="n_steps"):
        robust_q_learning(mdp, 0)
    for name, value in (
        ("epsilon", 1.5),
        ("adversary_epsilon", -0.1),
        ("learning_rate", 0.0),
        ("learning_rate_exponent", 2.0),
    ):
        with pytest.raises(ValueError, match=name):
            robust_q_learning(mdp, 10, **{name: value})
    with pytest.raises(ValueError, match="starts"):
        robust_q_learning(mdp, 10, starts="anywhere")
    with pytest.raises(ValueError, match="values"):
        bellman_operator(mdp, np.full((2, 4), np.inf))
