"""Exact solvers and Robust Option Q-learning for finite multi-task MDPs (paper, Sections 3 and 4.1).

The stagewise game G of a :class:`~robust_options.envs.finite.FiniteMultiTaskMDP` is solved on value
functions ``V`` over ``S_1 = {(s, sigma): s not in F_sigma}``, stored as ``(K, S)`` arrays
``V[sigma, s]`` whose entries at final states hold the *extended* value of Eq. (1):

    [[V]](s, sigma) = min over allowed sigma' of sum_s' T_sigma(s' | s) V(s', sigma')    (s in F_sigma)

* :func:`value_iteration` iterates the Bellman operator F of Eq. (2),
  ``F(V)(s, sigma) = max_a R_sigma(s, a) + gamma * sum_s' P(s' | s, a) [[V]](s', sigma)``.
* :func:`async_value_iteration` is Algorithm 1: each outer iteration solves every subtask MDP
  ``M_sigma^V`` (``F_async``, ``inner_steps=None``) or applies ``m`` of its Bellman steps (``F_m``),
  the subtasks independently and, with ``n_workers > 1``, in parallel processes.
* :func:`robust_q_learning` is Robust Option Q-learning (Section 4.1): sampled env transitions, the
  known jump kernel, ``Q(s, sigma, a) <- (1 - alpha) Q + alpha (R + gamma [[V_Q]](s', sigma))``.
* :func:`evaluate_options` computes ``J_G(pi_1)``: the worst-case value of fixed option policies,
  i.e. the value against the adversary's best response.

Every solver returns a :class:`TabularResult`. Operators are vectorised over states, actions and
subtasks with numpy / scipy.sparse; the Q-learning loop, which is sequential by nature, is compiled
with numba.

Stopping rule of the value iterations: the Bellman residual ``r = ||F(V) - V||_inf`` over ``S_1``
of the current iterate ``V`` falls to ``tol``; the returned values are ``F(V)``, which lie within
``gamma * r / (1 - gamma)`` of ``V*`` and have a residual of at most ``gamma * r``.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from robust_options._validation import positive, positive_int, probability
from robust_options.envs.finite import FiniteMultiTaskMDP

__all__ = [
    "TabularResult",
    "async_value_iteration",
    "bellman_operator",
    "evaluate_options",
    "extend_values",
    "robust_q_learning",
    "value_iteration",
]

# Above this many unknowns (K * S) evaluate_options solves by value iteration, not sparse LU.
_DIRECT_SOLVE_LIMIT = 20_000
# Above this many non-final states an exact subtask solve tries a Krylov method before sparse LU.
_DIRECT_SUBTASK_LIMIT = 200
# Steps of Robust Option Q-learning drawn per batch of random numbers.
_Q_LEARNING_CHUNK = 1 << 16


@dataclass(frozen=True)
class TabularResult:
    """What a tabular solver returns.

    Attributes:
        method: which solver produced it (``"value_iteration"``, ``"async_value_iteration"``,
            ``"robust_q_learning"``, ``"evaluate_options"``).
        values: ``(K, S)``: ``V(s, sigma)`` on S_1 and the extended value ``[[V]](s, sigma)`` at
            ``s`` in F_sigma.
        q_values: ``(K, S, A)``: ``Q(s, sigma, a) = R_sigma(s, a) + gamma sum P(s'|s,a) [[V]](s', sigma)``
            on S_1; at final states (where the options do not act) every action holds the
            extended value, so ``values == q_values.max(-1)`` up to the residual.
        policy: ``(K, S)`` greedy actions (``argmax_a q_values``; 0 at final states).
        adversary: ``(K, S)`` the minimising allowed next subtask at final states, ``-1`` elsewhere.
        objective: ``sum_s eta(s) values[sigma_0, s]``, the value at the initial distribution and
            subtask (``J_G`` of the policy for :func:`evaluate_options`, of the greedy policy at the
            optimum for the exact solvers).
        iterations: outer iterations run (Bellman residual checks; Q-learning: steps taken).
        residual: the last Bellman residual ``||F(V) - V||_inf`` over S_1 (Q-learning: ``||H(Q) - Q||``
            over S_1 x A, computed exactly with the model; evaluate_options: that of the policy's
            operator).
        residuals: ``(iterations,)`` the residual at every outer iteration (Q-learning: empty).
        converged: whether the residual reached ``tol`` (Q-learning: always False, as it has none).
        inner_iterations: async VI only: ``(iterations, K)`` per outer iteration and subtask, the
            Bellman steps applied to the subtask MDP (``F_m``: ``m``) or, for exact solves, 1 (the
            shared first step) plus the policy-iteration rounds.
        visits: Q-learning only: ``(K, S, A)`` how often each ``Q(s, sigma, a)`` was updated.
        seconds: wall time of the call.
        subtask_seconds: async VI only: wall time spent in the per-subtask solves (with workers:
            dispatch, solves and collection, after the pool has started).
    """

    method: str
    values: np.ndarray
    q_values: np.ndarray
    policy: np.ndarray
    adversary: np.ndarray
    objective: float
    iterations: int
    residual: float
    residuals: np.ndarray
    converged: bool
    inner_iterations: np.ndarray | None = None
    visits: np.ndarray | None = None
    seconds: float = 0.0
    subtask_seconds: float | None = None


# --------------------------------------------------------------------------------------------
# The operators, on the internal state-major layout V[s, sigma] of shape (S, K).
# --------------------------------------------------------------------------------------------


class _Model:
    """Views of an MDP laid out for the vectorised operators (state-major, action-major)."""

    def __init__(self, mdp: FiniteMultiTaskMDP) -> None:
        if not isinstance(mdp, FiniteMultiTaskMDP):
            raise TypeError(f"mdp must be a FiniteMultiTaskMDP, got {type(mdp).__name__}")
        self.mdp = mdp
        self.S, self.A, self.K = mdp.num_states, mdp.num_actions, mdp.num_subtasks
        self.gamma = mdp.gamma
        self.P = mdp.stacked_transitions  # (A * S, S), row a * S + s
        self.R = np.ascontiguousarray(mdp.rewards.transpose(2, 1, 0))  # (A, S, K)
        self.J = mdp.jump_matrix  # (N_F, S)
        self.final_states = mdp.final_states
        self.final_subtasks = mdp.final_subtasks
        self.blocked = ~mdp.successors[mdp.final_subtasks]  # (N_F, K): next subtasks the adversary may not pick
        self.final_sk = np.ascontiguousarray(mdp.final.T)  # (S, K)

    def extend(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (1): ``(extended values (S, K), minimising next subtask per final pair (N_F,))``."""
        extended = values.copy()
        if len(self.final_states) == 0:
            return extended, np.zeros(0, dtype=np.int64)
        candidates = np.asarray(self.J @ values)  # (N_F, K): sum_s' T_sigma(s'|s) V(s', sigma')
        candidates[self.blocked] = np.inf
        choice = candidates.argmin(axis=1)
        extended[self.final_states, self.final_subtasks] = candidates[np.arange(len(choice)), choice]
        return extended, choice

    def q(self, extended: np.ndarray) -> np.ndarray:
        """``(A, S, K)``: ``R_sigma(s, a) + gamma sum_s' P(s'|s, a) extended[s', sigma]``."""
        expectation = np.asarray(self.P @ extended).reshape(self.A, self.S, self.K)
        expectation *= self.gamma
        expectation += self.R
        return expectation

    def residual(self, new: np.ndarray, old: np.ndarray) -> float:
        """``||new - old||_inf`` over S_1 (final entries are ignored)."""
        difference = np.abs(new - old)
        difference[self.final_states, self.final_subtasks] = 0.0
        return float(difference.max()) if difference.size else 0.0

    def package(
        self,
        method: str,
        q: np.ndarray,
        *,
        policy: np.ndarray | None = None,
        values: np.ndarray | None = None,
        **fields: Any,
    ) -> TabularResult:
        """Build the result from Q-values ``(A, S, K)``; values default to ``max_a q``."""
        state_values = q.max(axis=0) if values is None else values
        extended, choice = self.extend(state_values)
        q_values = np.ascontiguousarray(q.transpose(2, 1, 0))  # (K, S, A)
        q_values[self.final_subtasks, self.final_states, :] = extended[self.final_states, self.final_subtasks, None]
        if policy is None:
            policy = q.argmax(axis=0).T.astype(np.int64)
            policy[self.final_subtasks, self.final_states] = 0
        adversary = np.full((self.K, self.S), -1, dtype=np.int64)
        adversary[self.final_subtasks, self.final_states] = choice
        values_ks = np.ascontiguousarray(extended.T)
        objective = float(self.mdp.initial_distribution @ values_ks[self.mdp.initial_subtask])
        return TabularResult(
            method=method,
            values=values_ks,
            q_values=q_values,
            policy=policy,
            adversary=adversary,
            objective=objective,
            **fields,
        )


def _check_values(values: Any, model: _Model, name: str = "values") -> np.ndarray:
    """Validate a ``(K, S)`` value table and return it state-major ``(S, K)``."""
    array = np.asarray(values, dtype=np.float64)
    if array.shape != (model.K, model.S):
        raise ValueError(f"{name} must have shape (K, S) = ({model.K}, {model.S}), got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite")
    return np.ascontiguousarray(array.T)


def extend_values(mdp: FiniteMultiTaskMDP, values: Any) -> tuple[np.ndarray, np.ndarray]:
    """The extension operator of Eq. (1) on a ``(K, S)`` value table.

    Returns ``(extended, adversary)``: ``extended`` equals ``values`` on S_1 and holds
    ``min_{sigma'} sum_s' T_sigma(s'|s) V(s', sigma')`` (over allowed ``sigma'``) at ``s`` in F_sigma;
    ``adversary`` ``(K, S)`` is the minimising ``sigma'`` there and ``-1`` elsewhere. Entries of
    ``values`` at final states are not read (jumps never land in a final state).
    """
    model = _Model(mdp)
    extended, choice = model.extend(_check_values(values, model))
    adversary = np.full((model.K, model.S), -1, dtype=np.int64)
    adversary[model.final_subtasks, model.final_states] = choice
    return np.ascontiguousarray(extended.T), adversary


def bellman_operator(mdp: FiniteMultiTaskMDP, values: Any) -> np.ndarray:
    """The Bellman operator F of Eq. (2) on a ``(K, S)`` value table.

    Returns ``F(V)`` on S_1 and its extension ``[[F(V)]]`` at final states, as ``(K, S)``.
    """
    model = _Model(mdp)
    extended, _ = model.extend(_check_values(values, model))
    new, _ = model.extend(model.q(extended).max(axis=0))
    return np.ascontiguousarray(new.T)


# --------------------------------------------------------------------------------------------
# Value iteration.
# --------------------------------------------------------------------------------------------


def _initial_iterate(model: _Model, initial_values: Any) -> np.ndarray:
    if initial_values is None:
        return np.zeros((model.S, model.K))
    return _check_values(initial_values, model, "initial_values")


def value_iteration(
    mdp: FiniteMultiTaskMDP,
    *,
    tol: float = 1e-8,
    max_iterations: int = 100_000,
    initial_values: Any = None,
) -> TabularResult:
    """Iterate the Bellman operator F of Eq. (2) (with the extension of Eq. (1)) to its fixed point V*.

    Args:
        mdp: the finite multi-task MDP.
        tol: stop when the Bellman residual ``||F(V) - V||_inf`` over S_1 is at most ``tol``.
        max_iterations: give up after this many applications of F (``converged`` is then False).
        initial_values: optional ``(K, S)`` start (default zeros).

    Returns:
        A :class:`TabularResult` with ``values = F(V)`` for the last iterate ``V``; by Theorem 3.3 it
        lies within ``gamma * residual / (1 - gamma)`` of ``V*``.
    """
    start = time.perf_counter()
    model = _Model(mdp)
    tol = positive(tol, "tol")
    max_iterations = positive_int(max_iterations, "max_iterations")
    values = _initial_iterate(model, initial_values)
    residuals = []
    converged = False
    q = None
    for _ in range(max_iterations):
        extended, _ = model.extend(values)
        q = model.q(extended)
        new = q.max(axis=0)
        residuals.append(model.residual(new, values))
        values = new
        if residuals[-1] <= tol:
            converged = True
            break
    assert q is not None  # max_iterations >= 1, so the loop ran
    return model.package(
        "value_iteration",
        q,
        iterations=len(residuals),
        residual=residuals[-1],
        residuals=np.array(residuals),
        converged=converged,
        seconds=time.perf_counter() - start,
    )


# --------------------------------------------------------------------------------------------
# Asynchronous value iteration (Algorithm 1).
# --------------------------------------------------------------------------------------------


def _subtask_q(
    transitions: np.ndarray | sp.csr_matrix, rewards: np.ndarray, gamma: float, values: np.ndarray
) -> np.ndarray:
    """``(A, S)``: ``R_sigma(s, a) + gamma sum_s' P(s'|s, a) values[s']`` for one subtask's rewards."""
    q = np.asarray(transitions @ values).reshape(rewards.shape)
    q *= gamma
    q += rewards
    return q


def _subtask_steps(
    transitions: np.ndarray | sp.csr_matrix,
    rewards: np.ndarray,
    gamma: float,
    start: np.ndarray,
    final_states: np.ndarray,
    boundary: np.ndarray,
    steps: int,
) -> tuple[np.ndarray, int]:
    """``steps`` Bellman steps of the subtask MDP ``M_sigma^V`` from ``start`` (part of ``F_m``).

    ``rewards`` is ``R_sigma`` as ``(A, S)``; the values at ``final_states`` stay at ``boundary``
    (``[[V]](s, sigma)``: the reward for reaching F_sigma, after which ``M_sigma^V`` sits in its dead
    state with value 0). Returns ``(values (S,), steps)``.
    """
    values = start.copy()
    for _ in range(steps):
        values = _subtask_q(transitions, rewards, gamma, values).max(axis=0)
        values[final_states] = boundary
    return values, steps


def _subtask_solve(
    transitions: sp.csr_matrix,
    rewards: np.ndarray,
    gamma: float,
    start: np.ndarray,
    final_states: np.ndarray,
    boundary: np.ndarray,
    max_rounds: int,
) -> tuple[np.ndarray, int]:
    """Solve the subtask MDP ``M_sigma^V`` exactly: ``W_sigma(V)`` by policy iteration from ``start``.

    Each round takes the policy greedy on the current values (keeping the previous action unless
    another is clearly better, so rounding cannot make it cycle) and evaluates it by one sparse
    linear solve over the non-final states. Stops when the policy is stable, which policy iteration
    reaches in finitely many rounds. Returns ``(values (S,), rounds)``.
    """
    num_actions, num_states = rewards.shape
    everything = np.arange(num_states)
    inside = np.ones(num_states, dtype=bool)
    inside[final_states] = False
    inner = np.flatnonzero(inside)
    values = start.copy()
    values[final_states] = boundary
    previous = None
    rounds = 0
    while rounds < max_rounds:
        q = _subtask_q(transitions, rewards, gamma, values)
        policy = q.argmax(axis=0)
        if previous is not None:
            margin = 1e-12 * max(1.0, float(np.abs(values).max()))
            policy = np.where(q[previous, everything] >= q[policy, everything] - margin, previous, policy)
            if np.array_equal(policy[inner], previous[inner]):
                break
        chosen = transitions[policy * num_states + everything][inner]  # P_pi on the non-final rows
        system = (sp.identity(len(inner), format="csr") - gamma * chosen[:, inner]).tocsc()
        right = rewards[policy, everything][inner] + gamma * (chosen[:, final_states] @ boundary)
        solution = None
        if len(inner) > _DIRECT_SUBTASK_LIMIT:
            # Large sparse systems: a Krylov solve (sparse LU can fill in badly on random graphs).
            solution, info = spla.bicgstab(system, right, x0=values[inner], rtol=1e-13, atol=0.0)
            if info != 0:
                solution = None
        if solution is None:
            solution = spla.spsolve(system, right)
        values = values.copy()
        values[inner] = solution
        previous = policy
        rounds += 1
    return values, rounds


# Per-process copy of the MDP's arrays, installed once by the pool initializer.
_WORKER: dict[str, Any] = {}


def _init_worker(transitions, rewards, gamma, final_states) -> None:
    _WORKER.update(transitions=transitions, rewards=rewards, gamma=gamma, final_states=final_states)


def _run_subtask(transitions, rewards, gamma, final_states, subtask, start, boundary, steps, max_rounds):
    """One subtask's part of an outer iteration: ``m - 1`` more steps (``F_m``) or the exact solve."""
    if steps is None:
        return _subtask_solve(transitions, rewards[subtask], gamma, start, final_states[subtask], boundary, max_rounds)
    return _subtask_steps(transitions, rewards[subtask], gamma, start, final_states[subtask], boundary, steps)


def _worker_ready(delay: float) -> int:
    """A warm-up task: holding each worker briefly makes the pool start all of them."""
    time.sleep(delay)
    return os.getpid()


def _worker_solve(subtask: int, start, boundary, steps, max_rounds):
    return _run_subtask(
        _WORKER["transitions"],
        _WORKER["rewards"],
        _WORKER["gamma"],
        _WORKER["final_states"],
        subtask,
        start,
        boundary,
        steps,
        max_rounds,
    )


# Thread counts of the BLAS / OpenMP libraries, read by a spawned worker when it starts.
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _start_pool(workers: int, mp_context: str | None, arrays: tuple) -> ProcessPoolExecutor:
    """A started pool of ``workers`` processes holding the MDP's arrays.

    Spawned workers get an equal share of the CPUs for their BLAS threads, so that the processes do
    not oversubscribe the machine; every worker is started here, so that ``subtask_seconds`` counts
    the solves and not process start-up.
    """
    context = None if mp_context is None else multiprocessing.get_context(mp_context)
    share = str(max(1, (os.cpu_count() or 1) // workers))
    saved = {name: os.environ.get(name) for name in _THREAD_VARIABLES}
    os.environ.update({name: share for name in _THREAD_VARIABLES})
    try:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker, initargs=arrays)
        # Each warm-up task holds its worker briefly, so the pool has to start all of them.
        list(pool.map(_worker_ready, [0.05] * workers))
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
    return pool


def _check_mp_context(mp_context: str | None) -> None:
    """``ValueError`` unless ``mp_context`` is a start method of this platform or ``None``."""
    if mp_context is not None and mp_context not in multiprocessing.get_all_start_methods():
        raise ValueError(
            f"mp_context must be one of {multiprocessing.get_all_start_methods()} or None, got {mp_context!r}"
        )


def _solve_subtasks(
    problem: tuple[Any, list[np.ndarray], float, list[np.ndarray]],
    stepped: np.ndarray,
    extended: np.ndarray,
    remaining: int | None,
    max_policy_rounds: int,
    pool: ProcessPoolExecutor | None,
) -> tuple[np.ndarray, np.ndarray]:
    """One outer iteration's subtask solves, each from its first Bellman step ``stepped[:, k]``.

    ``problem`` is ``(transitions, rewards, gamma, finals)``; ``remaining`` the Bellman steps left per
    subtask (``None``: solve exactly). Returns the new ``(S, K)`` values and the steps each took.
    """
    transitions, rewards, gamma, finals = problem
    jobs = [
        (k, np.ascontiguousarray(stepped[:, k]), extended[finals[k], k], remaining, max_policy_rounds)
        for k in range(stepped.shape[1])
    ]
    if pool is None:
        solved = [_run_subtask(transitions, rewards, gamma, finals, *job) for job in jobs]
    else:
        solved = [future.result() for future in [pool.submit(_worker_solve, *job) for job in jobs]]
    return np.stack([w for w, _ in solved], axis=1), np.array([taken for _, taken in solved], dtype=np.int64)


def async_value_iteration(
    mdp: FiniteMultiTaskMDP,
    *,
    inner_steps: int | None = None,
    tol: float = 1e-8,
    max_iterations: int = 10_000,
    max_policy_rounds: int = 10_000,
    n_workers: int = 1,
    mp_context: str | None = "spawn",
    initial_values: Any = None,
) -> TabularResult:
    """Asynchronous value iteration, Algorithm 1: ``V <- F_async(V)`` or ``V <- F_m(V)``.

    Each outer iteration builds the subtask MDPs ``M_sigma^V`` (reaching ``s`` in F_sigma pays
    ``[[V]](s, sigma)`` and ends) and, starting every one from ``V_sigma = [[V]](., sigma)``, either
    solves it (``inner_steps=None``: ``F_async``, Theorem 3.4) or applies ``m`` of its Bellman steps
    (``inner_steps=m``: ``F_m``, Theorem 3.5; ``m = 1`` is plain value iteration). The first step is
    ``F(V)`` itself, computed for every subtask at once, which also gives the stopping test. Exact
    solves use policy iteration from that first step, each policy evaluated by a sparse linear solve
    (``W_sigma(V)`` up to the solver's rounding, in a few rounds).

    With ``n_workers > 1`` and the ``"spawn"`` or ``"forkserver"`` start method, a script that calls
    this must guard its entry point with ``if __name__ == "__main__":`` (as for any multiprocessing).

    Args:
        mdp: the finite multi-task MDP.
        inner_steps: ``None`` for exact subtask solves, or ``m >= 1`` Bellman steps per subtask.
        tol: stop when the Bellman residual ``||F(V) - V||_inf`` over S_1 is at most ``tol``.
        max_iterations: the most outer iterations.
        max_policy_rounds: the most policy-iteration rounds of one exact subtask solve.
        n_workers: processes solving the subtasks in parallel (1: in this process). Results are
            identical to the sequential ones.
        mp_context: multiprocessing start method of the worker pool (``"spawn"``, ``"forkserver"``,
            ``"fork"``, or ``None`` for the platform default).
        initial_values: optional ``(K, S)`` start (default zeros).
    """
    start_time = time.perf_counter()
    model = _Model(mdp)
    tol = positive(tol, "tol")
    max_iterations = positive_int(max_iterations, "max_iterations")
    inner_steps = positive_int(inner_steps, "inner_steps", allow_none=True)
    max_policy_rounds = positive_int(max_policy_rounds, "max_policy_rounds")
    n_workers = positive_int(n_workers, "n_workers")
    _check_mp_context(mp_context)

    rewards = [np.ascontiguousarray(mdp.rewards[k].T) for k in range(model.K)]  # (A, S) per subtask
    finals = [np.flatnonzero(mdp.final[k]) for k in range(model.K)]
    # Exact solves select rows of P per policy: keep it as CSR (dense inputs are small).
    transitions = model.P if inner_steps is not None else sp.csr_matrix(model.P)
    # The first Bellman step of every subtask is shared (it is F(V)); the rest happen per subtask.
    remaining = None if inner_steps is None else inner_steps - 1

    pool = None
    if n_workers > 1 and remaining != 0 and model.K > 1:
        pool = _start_pool(min(n_workers, model.K), mp_context, (transitions, rewards, model.gamma, finals))

    values = _initial_iterate(model, initial_values)
    residuals: list[float] = []
    inner: list[np.ndarray] = []
    converged = False
    subtask_seconds = 0.0
    q = None
    try:
        for _ in range(max_iterations):
            extended, _ = model.extend(values)
            q = model.q(extended)
            stepped = q.max(axis=0)
            residuals.append(model.residual(stepped, values))
            if residuals[-1] <= tol:
                converged = True
                inner.append(np.ones(model.K, dtype=np.int64))
                break
            stepped[model.final_states, model.final_subtasks] = extended[model.final_states, model.final_subtasks]
            if remaining == 0:
                values = stepped
                inner.append(np.ones(model.K, dtype=np.int64))
                continue
            solve_start = time.perf_counter()
            problem = (transitions, rewards, model.gamma, finals)
            values, taken = _solve_subtasks(problem, stepped, extended, remaining, max_policy_rounds, pool)
            subtask_seconds += time.perf_counter() - solve_start
            inner.append(1 + taken)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    assert q is not None  # max_iterations >= 1, so the loop ran
    return model.package(
        "async_value_iteration",
        q,
        iterations=len(residuals),
        residual=residuals[-1],
        residuals=np.array(residuals),
        converged=converged,
        inner_iterations=np.stack(inner),
        seconds=time.perf_counter() - start_time,
        subtask_seconds=subtask_seconds,
    )


# --------------------------------------------------------------------------------------------
# Exact evaluation of fixed option policies against the adversary's best response.
# --------------------------------------------------------------------------------------------


def _policy_probabilities(policy: Any, model: _Model) -> tuple[np.ndarray, np.ndarray]:
    """``(probabilities (A, S, K), most likely action (K, S))`` of a deterministic or stochastic policy."""
    array = np.asarray(policy)
    k, s, a = model.K, model.S, model.A
    if array.shape == (k, s):
        if not np.issubdtype(array.dtype, np.integer):
            raise TypeError(f"policy of shape (K, S) must hold integer actions, got dtype {array.dtype}")
        actions = array.astype(np.int64)
        bad = np.argwhere(model.mdp.nonfinal & ((actions < 0) | (actions >= a)))
        if len(bad):
            sigma, state = bad[0]
            raise ValueError(f"policy[{sigma}, {state}] = {actions[sigma, state]} is not an action in [0, {a})")
        actions = np.where(model.mdp.nonfinal, actions, 0)
        probabilities = np.zeros((a, s, k))
        probabilities[actions.T, np.arange(s)[:, None], np.arange(k)[None, :]] = 1.0
        return probabilities, actions
    if array.shape == (k, s, a):
        probabilities = np.asarray(array, dtype=np.float64)
        if not np.isfinite(probabilities).all() or (probabilities < 0).any():
            raise ValueError("policy probabilities must be finite and non-negative")
        sums = probabilities.sum(axis=-1)
        bad = np.argwhere(model.mdp.nonfinal & (np.abs(sums - 1.0) > 1e-8))
        if len(bad):
            sigma, state = bad[0]
            raise ValueError(f"policy[{sigma}, {state}] sums to {sums[sigma, state]:.10g}, not 1")
        return np.ascontiguousarray(probabilities.transpose(2, 1, 0)), probabilities.argmax(axis=-1).astype(np.int64)
    raise ValueError(f"policy must have shape (K, S) = ({k}, {s}) or (K, S, A) = ({k}, {s}, {a}), got {array.shape}")


def _policy_system(model: _Model, probabilities: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """The options' part of the linear system over unknowns ``sigma * S + s``: ``(gamma P_pi on S_1, r_pi)``."""
    s, k = model.S, model.K
    transitions = sp.csr_matrix(model.P)
    blocks = []
    for sigma in range(k):
        weights = probabilities[:, :, sigma] * model.mdp.nonfinal[sigma][None, :]  # (A, S)
        # sum_a diag(pi(a | ., sigma)) P_a, as one product with the stacked (A * S, S) matrix.
        mixer = sp.csr_matrix(
            (weights.ravel(), (np.tile(np.arange(s), model.A), np.arange(model.A * s))), shape=(s, model.A * s)
        )
        blocks.append(mixer @ transitions)
    options = sp.block_diag(blocks, format="csr") * model.gamma
    rewards = (probabilities * model.R).sum(axis=0)  # (S, K)
    rewards[model.final_states, model.final_subtasks] = 0.0
    return options, np.ascontiguousarray(rewards.T).ravel()


def _adversary_rows(model: _Model, choice: np.ndarray) -> sp.csr_matrix:
    """Rows of the final pairs: ``x[sigma, s] = sum_s' T_sigma(s'|s) x[choice, s']``."""
    jumps = sp.csr_matrix(model.J)
    counts = np.diff(jumps.indptr)
    rows = np.repeat(model.final_subtasks * model.S + model.final_states, counts)
    columns = np.repeat(choice, counts) * model.S + jumps.indices
    size = model.K * model.S
    return sp.csr_matrix((jumps.data, (rows, columns)), shape=(size, size))


def evaluate_options(
    mdp: FiniteMultiTaskMDP,
    policy: Any,
    *,
    method: str = "auto",
    tol: float = 1e-12,
    max_iterations: int = 1_000_000,
) -> TabularResult:
    """The exact worst-case value of fixed option policies: ``J_G(pi_1)`` and the adversary's best response.

    With ``pi_1`` fixed, the adversary faces an MDP (``G(pi_1)``, Appendix A); this solves it.

    Args:
        mdp: the finite multi-task MDP.
        policy: ``(K, S)`` integer actions ``pi_1(s, sigma)``, or ``(K, S, A)`` action probabilities.
            Entries at final states are ignored.
        method: ``"policy_iteration"`` (exact: sparse LU solves, finitely many adversary
            improvements), ``"value_iteration"`` (to ``tol``), or ``"auto"`` (policy iteration when
            ``K * S <= 20,000``).
        tol: value iteration's stopping residual.
        max_iterations: the most iterations of either method.

    Returns:
        A :class:`TabularResult` whose ``objective`` is ``J_G(pi_1)``, ``values`` the worst-case
        values, ``adversary`` the best response, ``policy`` the (most likely) actions of ``pi_1``
        and ``q_values`` the one-step look-ahead against the worst case.
    """
    start = time.perf_counter()
    model = _Model(mdp)
    if method not in ("auto", "policy_iteration", "value_iteration"):
        raise ValueError(f"method must be 'auto', 'policy_iteration' or 'value_iteration', got {method!r}")
    tol = positive(tol, "tol")
    max_iterations = positive_int(max_iterations, "max_iterations")
    probabilities, actions = _policy_probabilities(policy, model)
    if method == "auto":
        method = "policy_iteration" if model.K * model.S <= _DIRECT_SOLVE_LIMIT else "value_iteration"

    residuals: list[float] = []
    if method == "value_iteration":
        values = np.zeros((model.S, model.K))
        converged = False
        for _ in range(max_iterations):
            extended, _ = model.extend(values)
            new = (model.q(extended) * probabilities).sum(axis=0)
            residuals.append(model.residual(new, values))
            values = new
            if residuals[-1] <= tol:
                converged = True
                break
    else:
        options, rewards = _policy_system(model, probabilities)
        identity = sp.identity(model.K * model.S, format="csr")
        # Start from the adversary that is greedy against zero values: the first allowed subtask.
        choice = np.where(model.blocked, np.inf, 0.0).argmin(axis=1)
        converged = False
        for _ in range(max_iterations):
            system = (identity - options - _adversary_rows(model, choice)).tocsc()
            flat = spla.spsolve(system, rewards)
            values = np.ascontiguousarray(flat.reshape(model.K, model.S).T)
            candidates = np.asarray(model.J @ values)
            candidates[model.blocked] = np.inf
            current = candidates[np.arange(len(choice)), choice]
            best = candidates.argmin(axis=1)
            # Switch only on a clear improvement, so rounding cannot make the iteration cycle.
            scale = 1e-12 * max(1.0, float(np.abs(values).max()))
            improve = candidates[np.arange(len(choice)), best] < current - scale
            residuals.append(float((current - candidates[np.arange(len(choice)), best]).max(initial=0.0)))
            if not improve.any():
                converged = True
                break
            choice = np.where(improve, best, choice)

    extended, _ = model.extend(values)
    q = model.q(extended)
    final_values = (q * probabilities).sum(axis=0)
    residual = model.residual(final_values, values)
    return model.package(
        "evaluate_options",
        q,
        policy=actions,
        values=final_values,
        iterations=len(residuals),
        residual=residual,
        residuals=np.array(residuals),
        converged=converged,
        seconds=time.perf_counter() - start,
    )


# --------------------------------------------------------------------------------------------
# Robust Option Q-learning (Section 4.1).
# --------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _sample(cdf, start, end, u):  # pragma: no cover - compiled
    """Index in [start, end) drawn by inverting the cumulative weights ``cdf[start:end]`` at ``u``."""
    for j in range(start, end - 1):
        if u < cdf[j]:
            return j
    return end - 1


@numba.njit(cache=True)
def _jump_values(q, jump_indptr, jump_indices, jump_data, row, allowed, out):  # pragma: no cover - compiled
    """``out[sigma'] = sum_s' T(s' | final pair row) max_a Q(s', sigma', a)`` (inf if not allowed)."""
    for nxt in range(q.shape[0]):
        if not allowed[nxt]:
            out[nxt] = np.inf
            continue
        total = 0.0
        for j in range(jump_indptr[row], jump_indptr[row + 1]):
            total += jump_data[j] * q[nxt, jump_indices[j]].max()
        out[nxt] = total


@numba.njit(cache=True)
def _q_learning_chunk(  # pragma: no cover - compiled
    q,
    visits,
    rewards,
    gamma,
    transition_indptr,
    transition_indices,
    transition_cdf,
    jump_indptr,
    jump_indices,
    jump_data,
    jump_cdf,
    final_index,
    successors,
    starts,
    start_cdf,
    epsilon,
    adversary_epsilon,
    episode_length,
    learning_rate,
    exponent,
    uniforms,
    position,
):
    """Run ``len(uniforms)`` steps of Robust Option Q-learning in place; return the new position.

    ``position`` is ``(state, subtask, steps in the episode)``; ``starts`` ``(M, 2)`` lists the
    (subtask, state) start configurations with cumulative weights ``start_cdf``.
    """
    num_subtasks, num_states, num_actions = q.shape
    state, subtask, age = position[0], position[1], position[2]
    jump_value = np.empty(num_subtasks)
    for t in range(uniforms.shape[0]):
        u = uniforms[t]
        if age >= episode_length:
            pick = _sample(start_cdf, 0, len(start_cdf), u[6])
            subtask, state, age = starts[pick, 0], starts[pick, 1], 0
        if u[0] < epsilon:
            action = min(int(u[1] * num_actions), num_actions - 1)
        else:
            action = int(np.argmax(q[subtask, state]))
        row = action * num_states + state
        j = _sample(transition_cdf, transition_indptr[row], transition_indptr[row + 1], u[2])
        nxt = transition_indices[j]
        final_row = final_index[subtask, nxt]
        if final_row < 0:
            continuation = q[subtask, nxt].max()
        else:
            _jump_values(q, jump_indptr, jump_indices, jump_data, final_row, successors[subtask], jump_value)
            continuation = jump_value.min()
        visits[subtask, state, action] += 1
        alpha = learning_rate / visits[subtask, state, action] ** exponent
        target = rewards[subtask, state, action] + gamma * continuation
        q[subtask, state, action] += alpha * (target - q[subtask, state, action])
        age += 1
        if final_row < 0:
            state = nxt
        else:
            # The adversary: epsilon-greedy on the values after this update.
            _jump_values(q, jump_indptr, jump_indices, jump_data, final_row, successors[subtask], jump_value)
            if u[3] < adversary_epsilon:
                count = 0
                for k in range(num_subtasks):
                    if successors[subtask, k]:
                        count += 1
                target_index = min(int(u[4] * count), count - 1)
                chosen = 0
                for k in range(num_subtasks):
                    if successors[subtask, k]:
                        if target_index == 0:
                            chosen = k
                            break
                        target_index -= 1
            else:
                chosen = int(np.argmin(jump_value))
            j = _sample(jump_cdf, jump_indptr[final_row], jump_indptr[final_row + 1], u[5])
            state = jump_indices[j]
            subtask = chosen
    position[0], position[1], position[2] = state, subtask, age
    return position


def _row_cdf(matrix: sp.csr_matrix) -> np.ndarray:
    """Cumulative weights within each CSR row (for inverse-CDF sampling)."""
    padded = np.concatenate([[0.0], np.cumsum(matrix.data)])
    offsets = np.repeat(padded[matrix.indptr[:-1]], np.diff(matrix.indptr))
    return padded[1:] - offsets


def _start_configurations(mdp: FiniteMultiTaskMDP, starts: str) -> tuple[np.ndarray, np.ndarray]:
    """The ``(subtask, state)`` pairs episodes restart from and their probabilities (``starts``: see below)."""
    if starts == "uniform":
        subtasks, states = np.nonzero(mdp.nonfinal)
        pairs = np.stack([subtasks, states], axis=1).astype(np.int64)
        return pairs, np.full(len(pairs), 1.0 / len(pairs))
    if starts == "initial":
        states = np.flatnonzero(mdp.initial_distribution > 0)
        pairs = np.stack([np.full(len(states), mdp.initial_subtask), states], axis=1).astype(np.int64)
        return pairs, mdp.initial_distribution[states]
    raise ValueError(f"starts must be 'uniform' or 'initial', got {starts!r}")


def _q_residual(model: _Model, state_q: np.ndarray) -> float:
    """``||H(Q) - Q||_inf`` over the non-final pairs, exact from the model (``state_q``: ``(A, S, K)``)."""
    extended, _ = model.extend(state_q.max(axis=0))
    difference = np.abs(model.q(extended) - state_q)
    difference[:, model.final_states, model.final_subtasks] = 0.0
    return float(difference.max())


def robust_q_learning(
    mdp: FiniteMultiTaskMDP,
    n_steps: int,
    *,
    learning_rate: float = 1.0,
    learning_rate_exponent: float = 0.8,
    epsilon: float = 0.2,
    adversary_epsilon: float = 0.15,
    episode_length: int | None = 100,
    starts: str = "uniform",
    seed: int | None = None,
) -> TabularResult:
    """Robust Option Q-learning (Section 4.1): Q-learning on the stagewise game with a known jump kernel.

    Each step takes ``a`` epsilon-greedily in ``(s, sigma)``, samples ``s' ~ P(. | s, a)`` and updates

        ``Q(s, sigma, a) <- (1 - alpha) Q(s, sigma, a) + alpha (R_sigma(s, a) + gamma [[V_Q]](s', sigma))``

    where ``[[V_Q]]`` is computed exactly from ``T`` (Eq. 1). At a final state the adversary picks
    the next subtask epsilon-greedily on the current values (argmin with probability
    ``1 - adversary_epsilon``, else uniform among the allowed) and the state jumps ``s'' ~ T``.

    Args:
        mdp: the finite multi-task MDP.
        n_steps: number of updates.
        learning_rate: the step size of the n-th update of ``Q(s, sigma, a)`` is
            ``learning_rate / n ** learning_rate_exponent``.
        learning_rate_exponent: in ``(0.5, 1]`` (default 0.8) the conditions of Theorem 4.1 hold
            (sum alpha = inf, sum alpha^2 < inf) wherever the pair is visited infinitely often; 0
            gives a constant step size.
        epsilon: the options' exploration probability.
        adversary_epsilon: the adversary's exploration probability (ROSAC's 0.15 by default).
        episode_length: restart from a start configuration after this many steps (``None``: never).
        starts: ``"uniform"`` (uniform over S_1, so every pair keeps being visited) or
            ``"initial"`` (``s ~ eta`` in ``sigma_0``).
        seed: seed of the random numbers (runs are deterministic given it).

    Returns:
        A :class:`TabularResult` with ``q_values`` the learned Q (at final states, the extended
        value), ``residual = ||H(Q) - Q||_inf`` (exact, from the model) and ``visits``.
    """
    start_time = time.perf_counter()
    model = _Model(mdp)
    n_steps = positive_int(n_steps, "n_steps")
    probability(learning_rate, "learning_rate", open_low=True)
    probability(learning_rate_exponent, "learning_rate_exponent")
    probability(epsilon, "epsilon")
    probability(adversary_epsilon, "adversary_epsilon")
    episode_length = positive_int(episode_length, "episode_length", allow_none=True)
    start_pairs, start_weights = _start_configurations(mdp, starts)

    transitions = sp.csr_matrix(model.P)
    transitions.eliminate_zeros()
    jumps = sp.csr_matrix(model.J)
    jumps.eliminate_zeros()
    rng = np.random.default_rng(seed)
    q = np.zeros((model.K, model.S, model.A))
    visits = np.zeros((model.K, model.S, model.A), dtype=np.int64)
    start_cdf = np.cumsum(start_weights)
    first = int(np.searchsorted(start_cdf, rng.random(), side="right").clip(0, len(start_pairs) - 1))
    position = np.array([start_pairs[first, 1], start_pairs[first, 0], 0], dtype=np.int64)
    arguments = (
        q,
        visits,
        np.ascontiguousarray(mdp.rewards),
        model.gamma,
        transitions.indptr.astype(np.int64),
        transitions.indices.astype(np.int64),
        _row_cdf(transitions),
        jumps.indptr.astype(np.int64),
        jumps.indices.astype(np.int64),
        jumps.data.astype(np.float64),
        _row_cdf(jumps),
        np.ascontiguousarray(mdp.final_index),
        np.ascontiguousarray(mdp.successors),
        start_pairs,
        start_cdf,
        float(epsilon),
        float(adversary_epsilon),
        np.iinfo(np.int64).max if episode_length is None else episode_length,
        float(learning_rate),
        float(learning_rate_exponent),
    )
    done = 0
    while done < n_steps:
        count = min(_Q_LEARNING_CHUNK, n_steps - done)
        position = _q_learning_chunk(*arguments, rng.random((count, 7)), position)
        done += count

    state_q = np.ascontiguousarray(q.transpose(2, 1, 0))  # (A, S, K)
    return model.package(
        "robust_q_learning",
        state_q,
        iterations=n_steps,
        residual=_q_residual(model, state_q),
        residuals=np.zeros(0),
        converged=False,
        visits=visits,
        seconds=time.perf_counter() - start_time,
    )
