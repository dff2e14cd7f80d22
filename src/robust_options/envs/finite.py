"""Finite multi-task MDPs, a Rooms-like grid world, and a Gymnasium env over any of them.

A finite multi-task MDP (paper, Section 2) is ``(S, A, P, Sigma, R, F, T, gamma, eta, sigma_0)``
with finitely many states, actions and subtasks, so that the stagewise game of Section 3 can be
solved exactly (:mod:`robust_options.algos.tabular`). :class:`FiniteMultiTaskMDP` holds the arrays:

* ``transitions`` ``P[s, a, s']`` (dense ``(S, A, S)``, or one ``(S, S)`` matrix per action, which
  may be ``scipy.sparse``);
* ``rewards`` ``R[sigma, s, a]`` ``(K, S, A)``: the expected reward of action ``a`` in ``s`` while
  the subtask is ``sigma`` (a completion bonus, if any, is part of it);
* ``final`` ``F[sigma, s]`` ``(K, S)`` boolean: ``s`` completes ``sigma``;
* ``jumps`` ``T[sigma, s, s']`` (dense ``(K, S, S)``, or one ``(S, S)`` matrix per subtask): where
  the state jumps when ``sigma`` is completed in ``s`` (only rows with ``s`` in ``F_sigma`` are read);
* ``gamma``, ``initial_distribution`` ``eta`` ``(S,)``, ``initial_subtask`` ``sigma_0``, and
  ``successors`` ``(K, K)`` boolean (which subtask may follow which; the adversary picks among them).

:class:`FiniteMultiTaskEnv` runs any such MDP as a multi-task env (:mod:`robust_options.envs.core`):

* Observation ``Dict(observation=Discrete(S), subtask=Discrete(K))``, action ``Discrete(A)``.
* Reward of a step: ``R[sigma, s, a]`` (plus ``completion_bonus``, 0 by default, on completion).
* A step samples ``s' ~ P(. | s, a)``; if ``s'`` is in ``F_sigma`` the subtask is complete, the
  adversary picks the next subtask ``sigma'`` and the state jumps to ``s'' ~ T_sigma(. | s')``. The
  jump is drawn once per completion and is the same for every candidate next subtask (``T`` does
  not depend on ``sigma'``). Nothing terminates except a completed fixed task; time limits truncate.

``RobustGridRooms-v0`` (:class:`GridRoomsEnv`) is the paper's Rooms (``REFERENCE.md``) on a grid of
unit cells (``scale`` cells per unit for a finer one), built as a :class:`FiniteMultiTaskMDP`:

* Cells: the room interior ``[-4, 4]^2`` and the four door passages (width 2, depth 2) of one
  ``[-6, 6]^2`` Rooms cell: 80 cells at ``scale=1``. The L-shaped obstacle (a bar at ``y = -3`` for
  ``x in [-3, 0]``, a bar at ``x = 0`` for ``y in [-6, -3]``) blocks moves across it, so the left
  half of the bottom door leads into a side lane that is only left through its west end.
* Actions: 0 up, 1 down, 2 left, 3 right. With probability ``slip`` (default 0.1) the move goes in
  one of the two perpendicular directions instead (half each). A move into a wall, off the grid or
  across the obstacle leaves the robot where it is.
* Subtasks ``left``, ``right``, ``up``: complete in the outer half of that exit's door passage.
* Reward of a step in subtask ``sigma``: the expectation over the next cell ``p'`` of
  ``-||c_sigma - p'|| / 10`` (``c_sigma`` the exit centre, as in Rooms) plus ``exit_bonus`` (B, 25)
  times the probability that the step completes ``sigma``.
* Jump: the Rooms change of coordinates applied to the cell centre (``up``: ``(x, y - 10)``; ``left``:
  rotate ``(x, y) -> (y, -x)`` first; ``right``: rotate ``(x, y) -> (-y, x)`` first). An exit's
  half that maps onto the left half of the bottom door lands in the side lane: the trap.
* Start: the right half of the bottom door's upper row; episodes start in a uniformly random
  subtask unless ``initial_subtask`` or a task is given; ``gamma = 0.99``; truncation after 40
  steps in one subtask and 200 in all (per ``scale``: times ``scale``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from gymnasium import spaces

from robust_options._validation import positive_int
from robust_options.envs.core import Adversary, MultiTaskEnv, parse_subtask
from robust_options.envs.rendering import Canvas

__all__ = [
    "GRID_ROOMS_SUBTASKS",
    "FiniteMultiTaskEnv",
    "FiniteMultiTaskMDP",
    "GridRooms",
    "GridRoomsEnv",
    "build_grid_rooms",
    "random_finite_mdp",
]

# Rows of P, T and eta must sum to 1 within this tolerance.
_PROBABILITY_TOLERANCE = 1e-8

Matrix = np.ndarray | sp.spmatrix | sp.sparray


# --------------------------------------------------------------------------------------------
# Validation helpers.
# --------------------------------------------------------------------------------------------


def _as_bool_array(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    array = np.asarray(value)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if array.dtype != bool:
        if not np.issubdtype(array.dtype, np.number) or not np.isin(array, (0, 1)).all():
            raise ValueError(f"{name} must be a boolean array (or of 0s and 1s)")
        array = array.astype(bool)
    return array.copy()


def _as_float_array(value: Any, name: str) -> np.ndarray:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be an array of numbers") from error
    return array


def _check_rows(data: np.ndarray, row_sums: np.ndarray, name: str, describe) -> None:
    """Raise ``ValueError`` unless the entries are finite and non-negative and each row sums to 1."""
    if not np.isfinite(data).all():
        raise ValueError(f"{name} must be finite")
    if (data < 0).any():
        raise ValueError(f"{name} must be non-negative: each row is a probability distribution")
    bad = np.flatnonzero(np.abs(row_sums - 1.0) > _PROBABILITY_TOLERANCE)
    if len(bad):
        raise ValueError(
            f"{name}: row {describe(int(bad[0]))} sums to {row_sums[bad[0]]:.10g}, not 1 "
            "(each row must be a probability distribution)"
        )


def _is_matrix_sequence(value: Any) -> bool:
    """Whether ``value`` is a list/tuple of matrices (numpy arrays or scipy.sparse), one per action/subtask.

    Nested Python lists are read as one dense array instead, so ``(S, A, S)`` lists keep their meaning.
    """
    return (
        isinstance(value, (list, tuple))
        and len(value) > 0
        and all(sp.issparse(m) or isinstance(m, np.ndarray) for m in value)
    )


def _stack_matrices(value: Any, name: str, count_name: str) -> tuple[np.ndarray | sp.csr_matrix, int, int, bool]:
    """Stack ``value`` (dense ``(N, S, S)`` or a sequence of N ``(S, S)`` matrices) into ``(N * S, S)``.

    Returns the stacked matrix (CSR when any input was sparse), N, S and whether it is sparse.
    """
    if sp.issparse(value):
        raise TypeError(
            f"{name}: a single sparse matrix is ambiguous; pass a sequence with one (S, S) matrix per {count_name}"
        )
    if _is_matrix_sequence(value):
        if any(sp.issparse(m) for m in value):
            blocks = []
            for i, m in enumerate(value):
                source = m if sp.issparse(m) else _as_float_array(m, f"{name}[{i}]")
                block = sp.csr_matrix(source, dtype=np.float64)
                if block.ndim != 2 or block.shape[0] != block.shape[1]:
                    raise ValueError(f"{name}[{i}] must be a square (S, S) matrix, got shape {block.shape}")
                blocks.append(block)
            sizes = {b.shape[0] for b in blocks}
            if len(sizes) != 1:
                raise ValueError(f"{name}: every matrix must have the same shape (S, S), got {sorted(sizes)}")
            stacked = sp.vstack(blocks, format="csr", dtype=np.float64)
            stacked.sum_duplicates()
            stacked.eliminate_zeros()
            return stacked, len(blocks), blocks[0].shape[0], True
        arrays = [_as_float_array(m, f"{name}[{i}]") for i, m in enumerate(value)]
        shapes = {a.shape for a in arrays}
        if len(shapes) != 1:
            raise ValueError(f"{name}: every matrix must have the same shape (S, S), got {sorted(shapes)}")
        dense = np.stack(arrays)
    else:
        dense = _as_float_array(value, name)
    if dense.ndim != 3 or dense.shape[1] != dense.shape[2]:
        raise ValueError(f"{name} must have shape ({count_name}s, S, S), got {dense.shape}")
    n, s = dense.shape[0], dense.shape[1]
    return dense.reshape(n * s, s), n, s, False


# --------------------------------------------------------------------------------------------
# The finite multi-task MDP.
# --------------------------------------------------------------------------------------------


class FiniteMultiTaskMDP:
    """A finite multi-task MDP ``(S, A, P, Sigma, R, F, T, gamma, eta, sigma_0)`` (paper, Section 2).

    Args:
        transitions: ``P[s, a, s']`` as a dense ``(S, A, S)`` array, or a sequence of ``A`` matrices
            ``(S, S)`` (one per action; ``scipy.sparse`` accepted, for large ``S``).
        rewards: ``R[sigma, s, a]``, shape ``(K, S, A)``; any completion bonus is part of it.
        final: ``F[sigma, s]``, shape ``(K, S)``, boolean: ``s`` completes subtask ``sigma``.
        jumps: ``T[sigma, s, s']`` as a dense ``(K, S, S)`` array or a sequence of ``K`` matrices
            ``(S, S)`` (sparse accepted). Only rows with ``s`` in ``F_sigma`` are used.
        gamma: discount factor in ``(0, 1)``.
        initial_distribution: ``eta``, shape ``(S,)``, with no mass on ``F_{initial_subtask}``.
        initial_subtask: ``sigma_0`` (index or name).
        successors: ``(K, K)`` boolean, ``successors[i, j]`` if subtask j may follow i (default: all).
        subtask_names: names of the subtasks (default ``"subtask_0"``, ...).

    Raises:
        ValueError: on a shape mismatch, a row of ``P``, of ``T`` (at a final state) or ``eta`` that
            is not a probability distribution, ``gamma`` outside ``(0, 1)``, a jump that can land in
            a final state of any subtask (the paper's assumption, Section 2), a subtask with no
            allowed successor, ``eta`` with mass on ``F_{sigma_0}``, or bad names.

    The arrays are stored read-only. Transitions are kept stacked as ``stacked_transitions``, an
    ``(A * S, S)`` matrix whose row ``a * S + s`` is ``P(. | s, a)`` (CSR when given sparse), so one
    product computes an expectation for every action and subtask at once.
    """

    def __init__(
        self,
        transitions: Matrix | Sequence[Matrix],
        rewards: Any,
        final: Any,
        jumps: Matrix | Sequence[Matrix],
        gamma: float,
        initial_distribution: Any,
        initial_subtask: int | str = 0,
        successors: Any = None,
        subtask_names: Sequence[str] | None = None,
    ) -> None:
        if not _is_matrix_sequence(transitions) and not sp.issparse(transitions):
            # Dense (S, A, S): reorder to action-major so that both input forms stack alike.
            array = _as_float_array(transitions, "transitions")
            if array.ndim != 3 or array.shape[0] != array.shape[2]:
                raise ValueError(f"transitions must have shape (S, A, S), got {array.shape}")
            transitions = np.ascontiguousarray(array.transpose(1, 0, 2))
        stacked, num_actions, num_states, is_sparse = _stack_matrices(transitions, "transitions", "action")
        if num_states < 1 or num_actions < 1:
            raise ValueError("transitions must have at least one state and one action")
        self.num_states = num_states
        self.num_actions = num_actions
        self.is_sparse = is_sparse

        def describe(row: int) -> str:
            return f"(state {row % num_states}, action {row // num_states})"

        if is_sparse:
            _check_rows(stacked.data, np.asarray(stacked.sum(axis=1)).ravel(), "transitions", describe)
        else:
            _check_rows(stacked, stacked.sum(axis=1), "transitions", describe)
        self.stacked_transitions: np.ndarray | sp.csr_matrix = stacked

        reward_array = _as_float_array(rewards, "rewards")
        if reward_array.ndim != 3 or reward_array.shape[1:] != (num_states, num_actions):
            raise ValueError(f"rewards must have shape (K, {num_states}, {num_actions}), got {reward_array.shape}")
        if not np.isfinite(reward_array).all():
            raise ValueError("rewards must be finite")
        num_subtasks = reward_array.shape[0]
        if num_subtasks < 1:
            raise ValueError("rewards must describe at least one subtask (K >= 1)")
        self.num_subtasks = num_subtasks
        self.rewards = reward_array
        self.final = _as_bool_array(final, "final", (num_subtasks, num_states))

        if subtask_names is None:
            names = tuple(f"subtask_{i}" for i in range(num_subtasks))
        else:
            if isinstance(subtask_names, str):
                raise TypeError("subtask_names must be a sequence of strings, not a string")
            names = tuple(subtask_names)
            if len(names) != num_subtasks:
                raise ValueError(f"subtask_names must name {num_subtasks} subtasks, got {len(names)}")
            if not all(isinstance(n, str) and n for n in names):
                raise TypeError("subtask_names must be non-empty strings")
            if len(set(names)) != len(names):
                raise ValueError(f"subtask_names must be distinct, got {names}")
        self.subtask_names: tuple[str, ...] = names

        if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.floating, np.integer)):
            raise TypeError(f"gamma must be a number, got {type(gamma).__name__}")
        if not 0.0 < float(gamma) < 1.0:
            raise ValueError(f"gamma must lie in (0, 1), got {gamma}")
        self.gamma = float(gamma)

        if successors is None:
            allowed = np.ones((num_subtasks, num_subtasks), dtype=bool)
        else:
            allowed = _as_bool_array(successors, "successors", (num_subtasks, num_subtasks))
        empty = np.flatnonzero(~allowed.any(axis=1))
        if len(empty):
            raise ValueError(
                f"successors: subtask {names[empty[0]]!r} has no allowed successor (every row needs at least one True)"
            )
        self.successors = allowed

        self._build_jumps(jumps)

        eta = _as_float_array(initial_distribution, "initial_distribution")
        if eta.shape != (num_states,):
            raise ValueError(f"initial_distribution must have shape ({num_states},), got {eta.shape}")
        _check_rows(eta, np.array([eta.sum()]), "initial_distribution", lambda _: "eta")
        self.initial_distribution = eta
        self.initial_subtask = parse_subtask(initial_subtask, names, "initial_subtask")
        on_final = np.flatnonzero((eta > 0) & self.final[self.initial_subtask])
        if len(on_final):
            raise ValueError(
                f"initial_distribution puts mass on state {int(on_final[0])}, which is final for the initial "
                f"subtask {names[self.initial_subtask]!r} (an episode must start outside F_sigma_0)"
            )

        # Final (subtask, state) pairs, in subtask-major order, and each pair's row of jump_matrix.
        self.final_index = np.full((num_subtasks, num_states), -1, dtype=np.int64)
        self.final_index[self.final_subtasks, self.final_states] = np.arange(len(self.final_states))
        for array in (
            self.rewards,
            self.final,
            self.successors,
            self.initial_distribution,
            self.final_index,
            self.final_subtasks,
            self.final_states,
        ):
            array.setflags(write=False)
        for matrix in (self.stacked_transitions, self.jump_matrix):
            if isinstance(matrix, np.ndarray):
                matrix.setflags(write=False)

    def _build_jumps(self, jumps: Any) -> None:
        """Keep the rows of T at final states as ``jump_matrix`` ``(N_F, S)``; check the jump assumption."""
        s, k = self.num_states, self.num_subtasks
        if not _is_matrix_sequence(jumps) and not sp.issparse(jumps):
            array = _as_float_array(jumps, "jumps")
            if array.shape != (k, s, s):
                raise ValueError(f"jumps must have shape ({k}, {s}, {s}), got {array.shape}")
            jumps = array
        stacked, count, size, is_sparse = _stack_matrices(jumps, "jumps", "subtask")
        if count != k or size != s:
            raise ValueError(f"jumps must hold {k} matrices of shape ({s}, {s}), got {count} of size {size}")
        subtasks, states = np.nonzero(self.final)
        self.final_subtasks = subtasks.astype(np.int64)
        self.final_states = states.astype(np.int64)
        rows = self.final_subtasks * s + self.final_states
        used = stacked[rows]

        def describe(i: int) -> str:
            return f"(subtask {self.subtask_names[subtasks[i]]!r}, final state {states[i]})"

        if is_sparse:
            used = sp.csr_matrix(used)
            used.sum_duplicates()
            used.eliminate_zeros()
            _check_rows(used.data, np.asarray(used.sum(axis=1)).ravel(), "jumps", describe)
            landing = used.copy()
            landing.data = (landing.data > 0).astype(np.float64)
            hits = landing @ self.final.any(axis=0).astype(np.float64)
        else:
            used = np.ascontiguousarray(used)
            _check_rows(used, used.sum(axis=1), "jumps", describe)
            hits = (used > 0) @ self.final.any(axis=0)
        bad = np.flatnonzero(hits > 0)
        if len(bad):
            i = int(bad[0])
            row = used[i].toarray().ravel() if is_sparse else used[i]
            target = int(np.flatnonzero((row > 0) & self.final.any(axis=0))[0])
            owners = [self.subtask_names[j] for j in np.flatnonzero(self.final[:, target])]
            raise ValueError(
                f"jumps: the jump from {describe(i)} can land in state {target}, which is final for {owners}; "
                "jumps must never land in a final state of any subtask (the paper's assumption, Section 2)"
            )
        self.jump_matrix: np.ndarray | sp.csr_matrix = used

    # ---------------------------------------------------------------- structure
    @property
    def num_final_pairs(self) -> int:
        """N_F, the number of pairs (sigma, s) with s in F_sigma (the adversary's states S_2)."""
        return len(self.final_states)

    @property
    def nonfinal(self) -> np.ndarray:
        """``(K, S)`` boolean mask of S_1 = {(s, sigma): s not in F_sigma}, where the options act."""
        return ~self.final

    def transition_probabilities(self, state: int, action: int) -> tuple[np.ndarray, np.ndarray]:
        """``(next_states, probabilities)``: the support of ``P(. | state, action)`` and its weights."""
        return _row(self._transition_csr, int(action) * self.num_states + int(state))

    def jump_probabilities(self, subtask: int, state: int) -> tuple[np.ndarray, np.ndarray]:
        """``(next_states, probabilities)`` of ``T_subtask(. | state)``; ``state`` must be in F_subtask."""
        index = int(self.final_index[int(subtask), int(state)])
        if index < 0:
            raise ValueError(f"state {state} is not final for subtask {self.subtask_names[int(subtask)]!r}")
        return _row(self._jump_csr, index)

    def dense_transitions(self) -> np.ndarray:
        """``P`` as a dense ``(S, A, S)`` array (a copy; for small MDPs)."""
        stacked = self.stacked_transitions
        dense = stacked.toarray() if sp.issparse(stacked) else np.array(stacked)
        return dense.reshape(self.num_actions, self.num_states, self.num_states).transpose(1, 0, 2).copy()

    def dense_jumps(self) -> np.ndarray:
        """``T`` as a dense ``(K, S, S)`` array (a copy), with zero rows at non-final states."""
        out = np.zeros((self.num_subtasks, self.num_states, self.num_states))
        jumps = self.jump_matrix.toarray() if sp.issparse(self.jump_matrix) else self.jump_matrix
        out[self.final_subtasks, self.final_states] = jumps
        return out

    # CSR copies for reading one row's support (built on first use; the env samples from them).
    @functools.cached_property
    def _transition_csr(self) -> sp.csr_matrix:
        return _csr_without_zeros(self.stacked_transitions)

    @functools.cached_property
    def _jump_csr(self) -> sp.csr_matrix:
        return _csr_without_zeros(self.jump_matrix)

    def __repr__(self) -> str:
        kind = "sparse" if self.is_sparse else "dense"
        return (
            f"FiniteMultiTaskMDP(S={self.num_states}, A={self.num_actions}, K={self.num_subtasks}, "
            f"gamma={self.gamma}, {kind}, subtasks={self.subtask_names})"
        )


def _csr_without_zeros(matrix: Any) -> sp.csr_matrix:
    csr = sp.csr_matrix(matrix)
    csr.eliminate_zeros()
    return csr


def _row(matrix: sp.csr_matrix, row: int) -> tuple[np.ndarray, np.ndarray]:
    start, end = matrix.indptr[row], matrix.indptr[row + 1]
    return matrix.indices[start:end].astype(np.int64), matrix.data[start:end].copy()


# --------------------------------------------------------------------------------------------
# Random instances (tests and benchmarks).
# --------------------------------------------------------------------------------------------


def random_finite_mdp(
    num_states: int,
    num_actions: int,
    num_subtasks: int,
    *,
    successors_per_action: int | None = None,
    final_per_subtask: int = 1,
    jump_support: int = 2,
    gamma: float = 0.9,
    sparse: bool = False,
    allowed_successors: Any = None,
    seed: int | None = None,
) -> FiniteMultiTaskMDP:
    """A random finite multi-task MDP (for tests and benchmarks), deterministic given ``seed``.

    Every subtask gets ``final_per_subtask`` final states, disjoint across subtasks; the remaining
    states are the "ordinary" ones. Each ``P(. | s, a)`` is a Dirichlet(1) distribution over
    ``successors_per_action`` distinct random states (all states when ``None``); each jump row over
    ``jump_support`` random ordinary states; rewards are uniform on ``[-1, 1]``; ``eta`` is uniform
    over the ordinary states and the initial subtask is 0. ``allowed_successors`` is the MDP's
    ``successors`` relation (default: any subtask may follow any).
    """
    for value, name in ((num_states, "num_states"), (num_actions, "num_actions"), (num_subtasks, "num_subtasks")):
        positive_int(value, name)
    ordinary = num_states - num_subtasks * final_per_subtask
    if final_per_subtask < 0 or ordinary < 1:
        raise ValueError(
            f"final_per_subtask={final_per_subtask} leaves no ordinary state among {num_states} for "
            f"{num_subtasks} subtasks"
        )
    if not 1 <= jump_support <= ordinary:
        raise ValueError(f"jump_support must lie in [1, {ordinary}] (the ordinary states), got {jump_support}")
    width = num_states if successors_per_action is None else int(successors_per_action)
    if not 1 <= width <= num_states:
        raise ValueError(f"successors_per_action must lie in [1, {num_states}], got {successors_per_action}")
    rng = np.random.default_rng(seed)
    permutation = rng.permutation(num_states)
    final = np.zeros((num_subtasks, num_states), dtype=bool)
    for k in range(num_subtasks):
        final[k, permutation[k * final_per_subtask : (k + 1) * final_per_subtask]] = True
    ordinary_states = np.sort(permutation[num_subtasks * final_per_subtask :])

    rows = num_actions * num_states
    columns = _random_subsets(rng, rows, num_states, width)
    weights = rng.dirichlet(np.ones(width), size=rows)
    rewards = rng.uniform(-1.0, 1.0, size=(num_subtasks, num_states, num_actions))
    jump_columns = ordinary_states[_random_subsets(rng, num_subtasks * num_states, len(ordinary_states), jump_support)]
    jump_weights = rng.dirichlet(np.ones(jump_support), size=num_subtasks * num_states)
    eta = np.zeros(num_states)
    eta[ordinary_states] = 1.0 / len(ordinary_states)

    if sparse:
        stacked = sp.csr_matrix(
            (weights.ravel(), columns.ravel(), np.arange(0, rows * width + 1, width)), shape=(rows, num_states)
        )
        transitions = [stacked[a * num_states : (a + 1) * num_states] for a in range(num_actions)]
        jump_stack = sp.csr_matrix(
            (
                jump_weights.ravel(),
                jump_columns.ravel(),
                np.arange(0, num_subtasks * num_states * jump_support + 1, jump_support),
            ),
            shape=(num_subtasks * num_states, num_states),
        )
        jumps = [jump_stack[k * num_states : (k + 1) * num_states] for k in range(num_subtasks)]
    else:
        dense = np.zeros((rows, num_states))
        np.put_along_axis(dense, columns, weights, axis=1)
        transitions = dense.reshape(num_actions, num_states, num_states).transpose(1, 0, 2)
        jump_dense = np.zeros((num_subtasks * num_states, num_states))
        np.put_along_axis(jump_dense, jump_columns, jump_weights, axis=1)
        jumps = jump_dense.reshape(num_subtasks, num_states, num_states)
    return FiniteMultiTaskMDP(
        transitions, rewards, final, jumps, gamma, eta, initial_subtask=0, successors=allowed_successors
    )


def _random_subsets(rng: np.random.Generator, rows: int, n: int, width: int) -> np.ndarray:
    """``(rows, width)`` indices in ``[0, n)``, distinct within each row, uniformly random."""
    if 4 * width >= n or n <= 64:
        # Few candidates: the first `width` of a random permutation per row (one argsort of keys).
        return np.argsort(rng.random((rows, n)), axis=1)[:, :width]
    # Many candidates: draw with replacement and redraw the rows that repeat an index.
    columns = rng.integers(0, n, size=(rows, width))
    while True:
        ordered = np.sort(columns, axis=1)
        duplicate = (ordered[:, 1:] == ordered[:, :-1]).any(axis=1)
        if not duplicate.any():
            return columns
        columns[duplicate] = rng.integers(0, n, size=(int(duplicate.sum()), width))


# --------------------------------------------------------------------------------------------
# The Rooms grid world.
# --------------------------------------------------------------------------------------------

GRID_ROOMS_SUBTASKS = ("left", "right", "up")

_HALF_CELL = 6.0
# Free space of one Rooms cell: interior and the four door passages, (x0, x1, y0, y1).
_GRID_FREE = (
    (-4.0, 4.0, -4.0, 4.0),
    (-1.0, 1.0, -6.0, -4.0),
    (-1.0, 1.0, 4.0, 6.0),
    (-6.0, -4.0, -1.0, 1.0),
    (4.0, 6.0, -1.0, 1.0),
)
# The L-shaped obstacle as (x0, y0, x1, y1): bar at y = -3 for x in [-3, 0], bar at x = 0 for y in [-6, -3].
GRID_OBSTACLE = ((-3.0, -3.0, 0.0, -3.0), (0.0, -6.0, 0.0, -3.0))
_GRID_EXIT_CENTRES = np.array([[-5.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
# Completion: direction . centre > 5 (the outer half of the exit's door passage).
_GRID_EXIT_DIRECTIONS = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
# Jump rotation per subtask, then y - 10 (as RobustRooms-v0).
_GRID_JUMP_ROTATIONS = np.array([[[0.0, 1.0], [-1.0, 0.0]], [[0.0, -1.0], [1.0, 0.0]], [[1.0, 0.0], [0.0, 1.0]]])
_GRID_SHIFT = 10.0
# Actions 0 up, 1 down, 2 left, 3 right, and the two perpendicular slips of each.
_GRID_MOVES = np.array([[0, 1], [0, -1], [-1, 0], [1, 0]])
_GRID_SLIPS = ((2, 3), (2, 3), (0, 1), (0, 1))
_GRID_REWARD_SCALE = 10.0


@dataclass(frozen=True)
class GridRooms:
    """The Rooms grid world: its :class:`FiniteMultiTaskMDP` and geometry.

    Attributes:
        mdp: the finite multi-task MDP (subtasks ``left``, ``right``, ``up``).
        cell_centres: ``(S, 2)`` centre of each state's cell in Rooms coordinates.
        cell_size: side of a cell (``1 / scale``).
        start_states: the states ``eta`` is uniform over (right half of the bottom door, upper row).
        slip: probability that a move goes sideways.
        exit_bonus: the completion bonus B inside the rewards.
    """

    mdp: FiniteMultiTaskMDP
    cell_centres: np.ndarray
    cell_size: float
    start_states: np.ndarray
    slip: float
    exit_bonus: float

    def state_of(self, x: float, y: float) -> int:
        """The state whose cell contains the point (x, y); ``ValueError`` if it is not a free cell."""
        distance = np.abs(self.cell_centres - np.array([x, y])).max(axis=1)
        state = int(distance.argmin())
        if distance[state] > self.cell_size / 2:
            raise ValueError(f"({x}, {y}) is not inside a free cell of the grid")
        return state


def build_grid_rooms(
    *,
    scale: int = 1,
    slip: float = 0.1,
    exit_bonus: float = 25.0,
    gamma: float = 0.99,
    initial_subtask: int | str = "up",
    successors: Any = None,
) -> GridRooms:
    """Build the Rooms grid world (see the module docstring) as a :class:`FiniteMultiTaskMDP`.

    Args:
        scale: cells per Rooms unit (1: 80 states; the state count grows as ``scale ** 2``).
        slip: probability in ``[0, 1)`` that a move goes in a perpendicular direction instead.
        exit_bonus: the completion bonus B, paid (in expectation) by the step that completes.
        gamma: discount factor.
        initial_subtask: ``sigma_0`` of the MDP (its ``objective``).
        successors: optional ``(3, 3)`` boolean constraints on which subtask may follow which.
    """
    if isinstance(scale, bool) or not isinstance(scale, (int, np.integer)) or scale < 1:
        raise ValueError(f"scale must be a positive integer, got {scale!r}")
    if not (isinstance(slip, (int, float, np.floating)) and 0.0 <= slip < 1.0):
        raise ValueError(f"slip must lie in [0, 1), got {slip!r}")
    if not np.isfinite(exit_bonus):
        raise ValueError(f"exit_bonus must be finite, got {exit_bonus}")
    size = 1.0 / scale
    lattice = np.arange(int(2 * _HALF_CELL * scale))
    coordinates = -_HALF_CELL + (lattice + 0.5) * size
    xs, ys = np.meshgrid(coordinates, coordinates)  # row-major in y, then x
    centres = np.stack([xs.ravel(), ys.ravel()], axis=1)
    free = np.zeros(len(centres), dtype=bool)
    for x0, x1, y0, y1 in _GRID_FREE:
        free |= (centres[:, 0] > x0) & (centres[:, 0] < x1) & (centres[:, 1] > y0) & (centres[:, 1] < y1)
    centres = centres[free]
    num_states = len(centres)
    keys = np.round((centres + _HALF_CELL) / size - 0.5).astype(np.int64)
    index = {(int(i), int(j)): s for s, (i, j) in enumerate(keys)}

    # Destination of every (state, direction): the neighbour cell, or the same cell when blocked.
    destination = np.empty((num_states, 4), dtype=np.int64)
    for state, (i, j) in enumerate(keys):
        x, y = centres[state]
        for direction, (dx, dy) in enumerate(_GRID_MOVES):
            target = index.get((int(i + dx), int(j + dy)))
            nx, ny = x + dx * size, y + dy * size
            crosses_bar = (dy != 0 and min(y, ny) < -3.0 < max(y, ny) and -3.0 < x < 0.0) or (
                dx != 0 and min(x, nx) < 0.0 < max(x, nx) and -6.0 < y < -3.0
            )
            destination[state, direction] = state if target is None or crosses_bar else target

    rows = np.arange(num_states)
    transitions = []
    for action in range(4):
        matrix = sp.coo_matrix(
            ((1.0 - slip) * np.ones(num_states), (rows, destination[:, action])), shape=(num_states, num_states)
        )
        for sideways in _GRID_SLIPS[action]:
            matrix = matrix + sp.coo_matrix(
                (slip / 2 * np.ones(num_states), (rows, destination[:, sideways])), shape=(num_states, num_states)
            )
        transitions.append(sp.csr_matrix(matrix))

    final = (centres @ _GRID_EXIT_DIRECTIONS.T).T > 5.0  # (K, S)
    step_reward = -np.linalg.norm(_GRID_EXIT_CENTRES[:, None, :] - centres[None, :, :], axis=2) / _GRID_REWARD_SCALE
    step_reward = step_reward + exit_bonus * final  # reward of arriving in each cell, per subtask
    rewards = np.stack([(transitions[a] @ step_reward.T) for a in range(4)], axis=2)  # (S, K, A)
    rewards = np.ascontiguousarray(rewards.transpose(1, 0, 2))

    jumps = []
    for subtask in range(len(GRID_ROOMS_SUBTASKS)):
        states = np.flatnonzero(final[subtask])
        landed = centres[states] @ _GRID_JUMP_ROTATIONS[subtask].T - np.array([0.0, _GRID_SHIFT])
        landed_keys = np.round((landed + _HALF_CELL) / size - 0.5).astype(np.int64)
        targets = np.array([index[(int(i), int(j))] for i, j in landed_keys], dtype=np.int64)
        jumps.append(sp.csr_matrix((np.ones(len(states)), (states, targets)), shape=(num_states, num_states)))

    start_states = np.flatnonzero(
        np.isclose(centres[:, 1], -4.0 - size / 2) & (centres[:, 0] > 0.0) & (centres[:, 0] < 1.0)
    )
    eta = np.zeros(num_states)
    eta[start_states] = 1.0 / len(start_states)
    mdp = FiniteMultiTaskMDP(
        transitions,
        rewards,
        final,
        jumps,
        gamma,
        eta,
        initial_subtask=initial_subtask,
        successors=successors,
        subtask_names=GRID_ROOMS_SUBTASKS,
    )
    centres.setflags(write=False)
    start_states.setflags(write=False)
    return GridRooms(mdp, centres, size, start_states, float(slip), float(exit_bonus))


# --------------------------------------------------------------------------------------------
# Gymnasium envs.
# --------------------------------------------------------------------------------------------

_SUBTASK_COLORS = ((60, 110, 220), (235, 190, 30), (150, 150, 150), (60, 170, 80), (170, 60, 170), (30, 160, 160))
_COLORS = {
    "wall": (70, 70, 70),
    "floor": (255, 255, 255),
    "grid": (225, 225, 225),
    "obstacle": (200, 30, 30),
    "start": (60, 170, 80),
    "agent": (220, 60, 20),
}


def _sample_index(generator: np.random.Generator, probabilities: np.ndarray) -> int:
    """Draw an index with the given weights by inverting their cumulative sum."""
    cumulative = np.cumsum(probabilities)
    return int(min(np.searchsorted(cumulative, generator.random() * cumulative[-1], side="right"), len(cumulative) - 1))


class FiniteMultiTaskEnv(MultiTaskEnv[int]):
    """Any :class:`FiniteMultiTaskMDP` as a multi-task Gymnasium env (see the module docstring).

    Args:
        mdp: the finite multi-task MDP.
        subtask_time_limit: steps per subtask before truncation (``None``: no limit).
        max_episode_steps: steps per episode before truncation (``None``: no cap).
        initial_subtask: first subtask (name or index); ``None`` uses the MDP's ``initial_subtask``.
        random_initial_subtask: start every episode in a uniformly random subtask instead.
        adversary: who picks the next subtask (default uniform random).
        completion_bonus: added on completion, on top of the MDP's rewards (which already hold
            any bonus; default 0).
        render_mode: ``"rgb_array"``, ``"human"`` or ``None``.
        render_size: frame width in pixels.

    The start state of an episode in subtask ``sigma`` is drawn from ``eta`` restricted to the
    states outside F_sigma; ``reset(options={"initial_state": s})`` pins it (an integer state).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 4}

    def __init__(
        self,
        mdp: FiniteMultiTaskMDP,
        *,
        subtask_time_limit: int | None = None,
        max_episode_steps: int | None = None,
        initial_subtask: int | str | None = None,
        random_initial_subtask: bool = False,
        adversary: Adversary | None = None,
        completion_bonus: float = 0.0,
        render_mode: str | None = None,
        render_size: int = 360,
    ) -> None:
        if not isinstance(mdp, FiniteMultiTaskMDP):
            raise TypeError(f"mdp must be a FiniteMultiTaskMDP, got {type(mdp).__name__}")
        self.mdp = mdp
        if random_initial_subtask:
            if initial_subtask is not None:
                raise ValueError("initial_subtask and random_initial_subtask=True contradict each other")
            first = None
        else:
            first = mdp.initial_subtask if initial_subtask is None else initial_subtask
        super().__init__(
            observation_space=spaces.Discrete(mdp.num_states),
            action_space=spaces.Discrete(mdp.num_actions),
            subtasks=mdp.subtask_names,
            completion_bonus=completion_bonus,
            gamma=mdp.gamma,
            subtask_time_limit=subtask_time_limit,
            max_episode_steps=max_episode_steps,
            initial_subtask=first,
            successors=mdp.successors,
            adversary=adversary,
            render_mode=render_mode,
        )
        # eta restricted to each subtask's S_1 (an episode must not start in F_sigma).
        weights = mdp.initial_distribution[None, :] * mdp.nonfinal
        possible = range(mdp.num_subtasks) if self.initial_subtask is None else [self.initial_subtask]
        for subtask in possible:
            if weights[subtask].sum() <= 0:
                raise ValueError(
                    f"initial_distribution puts no mass outside F_{mdp.subtask_names[subtask]!r}, so no episode "
                    f"can start in subtask {mdp.subtask_names[subtask]!r}; choose another initial_subtask"
                )
        self._start_weights = weights
        self.render_size = int(render_size)

    # ------------------------------------------------------------------ hooks
    def _sample_initial_state(self, subtask: int) -> int:
        return _sample_index(self.np_random, self._start_weights[subtask])

    def _check_initial_state(self, state: Any, subtask: int) -> int:
        if isinstance(state, (bool, np.bool_)) or not isinstance(state, (int, np.integer)):
            if not (isinstance(state, np.ndarray) and state.shape == () and np.issubdtype(state.dtype, np.integer)):
                raise ValueError(f"initial_state must be an integer state, got {state!r}")
        value = int(state)
        if not 0 <= value < self.mdp.num_states:
            raise ValueError(f"initial_state {value} is out of range [0, {self.mdp.num_states})")
        if self.mdp.final[subtask, value]:
            raise ValueError(f"initial_state {value} already completes subtask {self.subtasks[subtask]!r}")
        return value

    def _transition(self, state: int, action: int, subtask: int) -> tuple[int, float, bool]:
        next_states, probabilities = self.mdp.transition_probabilities(state, action)
        next_state = int(next_states[_sample_index(self.np_random, probabilities)])
        return next_state, float(self.mdp.rewards[subtask, state, action]), False

    def _is_complete(self, state: int, subtask: int) -> bool:
        return bool(self.mdp.final[subtask, state])

    def _jump(self, state: int, completed: int, next_subtask: int) -> int:
        next_states, probabilities = self.mdp.jump_probabilities(completed, state)
        return int(next_states[_sample_index(self.np_random, probabilities)])

    def _jump_candidates(self, state: int, completed: int) -> list[int]:
        # T_sigma does not depend on the next subtask: one draw serves every candidate.
        landed = self._jump(state, completed, 0)
        return [landed] * self.num_subtasks

    def _observe(self, state: int, subtask: int) -> np.int64:
        return np.int64(state)

    # ------------------------------------------------------------------ rendering
    def _draw(self) -> np.ndarray:
        """States as squares in rows, final states of the current subtask in its colour."""
        columns = math.ceil(math.sqrt(self.mdp.num_states))
        rows = math.ceil(self.mdp.num_states / columns)
        canvas = Canvas((0.0, float(columns), 0.0, float(rows)), size=self.render_size, background=_COLORS["wall"])
        subtask = self.current_subtask
        color = _SUBTASK_COLORS[subtask % len(_SUBTASK_COLORS)]
        for state in range(self.mdp.num_states):
            x, y = state % columns, rows - 1 - state // columns
            fill = color if self.mdp.final[subtask, state] else _COLORS["floor"]
            canvas.fill_rect(x + 0.05, y + 0.05, x + 0.95, y + 0.95, fill)
        if self.state is not None:
            state = int(self.state)
            canvas.circle((state % columns + 0.5, rows - 1 - state // columns + 0.5), 0.3, _COLORS["agent"])
        return canvas.image


class GridRoomsEnv(FiniteMultiTaskEnv):
    """``RobustGridRooms-v0``: the Rooms grid world (see the module docstring) as a multi-task env.

    Args:
        scale: cells per Rooms unit (1: 80 states).
        slip: probability that a move goes sideways.
        exit_bonus: the completion bonus B, inside the MDP's rewards (the env adds nothing more).
        gamma: discount factor.
        subtask_time_limit: steps per subtask before truncation (``None``: no limit).
        max_episode_steps: steps per episode before truncation (``None``: no cap).
        initial_subtask: first subtask (name or index), or ``None`` for a uniformly random one.
        successors: optional ``(3, 3)`` boolean constraints on which subtask may follow which.
        adversary: who picks the next subtask (default uniform random).
        render_mode: ``"rgb_array"``, ``"human"`` or ``None``.
        render_size: frame width and height in pixels.

    ``env.world`` is the :class:`GridRooms` (its ``mdp`` is what the tabular solvers take).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 8}

    def __init__(
        self,
        *,
        scale: int = 1,
        slip: float = 0.1,
        exit_bonus: float = 25.0,
        gamma: float = 0.99,
        subtask_time_limit: int | None = 40,
        max_episode_steps: int | None = 200,
        initial_subtask: int | str | None = None,
        successors: np.ndarray | Sequence[Sequence[bool]] | None = None,
        adversary: Adversary | None = None,
        render_mode: str | None = None,
        render_size: int = 360,
    ) -> None:
        self.world = build_grid_rooms(
            scale=scale,
            slip=slip,
            exit_bonus=exit_bonus,
            gamma=gamma,
            initial_subtask="up" if initial_subtask is None else initial_subtask,
            successors=successors,
        )
        super().__init__(
            self.world.mdp,
            subtask_time_limit=subtask_time_limit,
            max_episode_steps=max_episode_steps,
            initial_subtask=initial_subtask,
            random_initial_subtask=initial_subtask is None,
            adversary=adversary,
            render_mode=render_mode,
            render_size=render_size,
        )

    def _trace_point(self, state: int) -> tuple[float, float]:
        x, y = self.world.cell_centres[int(state)]
        return float(x), float(y)

    def _draw(self) -> np.ndarray:
        """The room's cells, walls, obstacle, exits (in the subtasks' colours), start cells and the agent's path."""
        world = self.world
        margin = 0.5
        bound = _HALF_CELL + margin
        canvas = Canvas((-bound, bound, -bound, bound), size=self.render_size, background=_COLORS["wall"])
        half = world.cell_size / 2
        gap = min(0.04, world.cell_size / 10)
        for state, (x, y) in enumerate(world.cell_centres):
            canvas.fill_rect(x - half, y - half, x + half, y + half, _COLORS["grid"])
            final = np.flatnonzero(self.mdp.final[:, state])
            fill = _SUBTASK_COLORS[int(final[0])] if len(final) else _COLORS["floor"]
            if state in world.start_states:
                fill = _COLORS["start"]
            canvas.fill_rect(x - half + gap, y - half + gap, x + half - gap, y + half - gap, fill)
        width = max(2.0, self.render_size / 120)
        for x0, y0, x1, y1 in GRID_OBSTACLE:
            canvas.lines(np.array([[x0, y0]]), np.array([[x1, y1]]), _COLORS["obstacle"], width)
        if self.state is not None:
            canvas.fill_rect(-bound, _HALF_CELL, -_HALF_CELL, bound, _SUBTASK_COLORS[self.current_subtask])
            canvas.polyline(self.trace, (30, 30, 30), max(1.0, width / 2))
            canvas.circle(world.cell_centres[int(self.state)], max(0.2, half * 0.6), _COLORS["agent"])
        return canvas.image
