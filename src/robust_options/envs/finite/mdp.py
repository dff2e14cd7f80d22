"""The finite multi-task MDP container, :class:`FiniteMultiTaskMDP`, and the checks on its arrays.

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
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any, TypeAlias, cast

import numpy as np
import scipy.sparse as sp

from robust_options._validation import discount
from robust_options.envs.core import parse_subtask

__all__ = ["FiniteMultiTaskMDP", "Matrix"]

# Rows of P, T and eta must sum to 1 within this tolerance.
_PROBABILITY_TOLERANCE = 1e-8
# The largest value magnitude allowed (float64's maximum over 16: headroom for the solvers' sums and differences).
_VALUE_LIMIT = float(np.finfo(np.float64).max) / 16

Matrix: TypeAlias = np.ndarray | sp.spmatrix | sp.sparray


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


def _subtask_names(subtask_names: Sequence[str] | None, num_subtasks: int) -> tuple[str, ...]:
    """The subtasks' names: ``subtask_<i>`` by default, else ``subtask_names`` checked."""
    if subtask_names is None:
        return tuple(f"subtask_{i}" for i in range(num_subtasks))
    if isinstance(subtask_names, str):
        raise TypeError("subtask_names must be a sequence of strings, not a string")
    names = tuple(subtask_names)
    if len(names) != num_subtasks:
        raise ValueError(f"subtask_names must name {num_subtasks} subtasks, got {len(names)}")
    if not all(isinstance(n, str) and n for n in names):
        raise TypeError("subtask_names must be non-empty strings")
    if len(set(names)) != len(names):
        raise ValueError(f"subtask_names must be distinct, got {names}")
    return names


def _successor_matrix(successors: Any, names: tuple[str, ...]) -> np.ndarray:
    """The ``(K, K)`` allowed-successor matrix (all allowed by default); every subtask needs a successor."""
    num_subtasks = len(names)
    if successors is None:
        allowed = np.ones((num_subtasks, num_subtasks), dtype=bool)
    else:
        allowed = _as_bool_array(successors, "successors", (num_subtasks, num_subtasks))
    empty = np.flatnonzero(~allowed.any(axis=1))
    if len(empty):
        raise ValueError(
            f"successors: subtask {names[empty[0]]!r} has no allowed successor (every row needs at least one True)"
        )
    return allowed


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
            allowed successor, ``eta`` with mass on ``F_{sigma_0}``, rewards so large that values
            (up to ``max |R| / (1 - gamma)``) would overflow float64, or bad names.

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
        self._build_transitions(transitions)
        num_states, num_actions = self.num_states, self.num_actions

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

        names = _subtask_names(subtask_names, num_subtasks)
        self.subtask_names: tuple[str, ...] = names

        self.gamma = discount(gamma, "gamma")
        # Values are bounded by max |R| / (1 - gamma); the solvers add and subtract a few of them.
        bound = float(np.abs(reward_array).max(initial=0.0)) / (1.0 - self.gamma)
        if not bound <= _VALUE_LIMIT:
            raise ValueError(
                f"rewards: max |R| / (1 - gamma) = {bound:.3g} exceeds {_VALUE_LIMIT:.3g}, so values would overflow "
                "float64 to inf or NaN; rescale the rewards"
            )

        self.successors = _successor_matrix(successors, names)

        self._build_jumps(jumps)

        self._build_start(initial_distribution, initial_subtask)
        self._index_and_freeze()

    def _build_transitions(self, transitions: Matrix | Sequence[Matrix]) -> None:
        """Stack the transitions (``stacked_transitions``) and check that every row is a distribution."""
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
            _check_rows(
                cast(np.ndarray, stacked.data), np.asarray(stacked.sum(axis=1)).ravel(), "transitions", describe
            )
        else:
            _check_rows(stacked, stacked.sum(axis=1), "transitions", describe)
        self.stacked_transitions: np.ndarray | sp.csr_matrix = stacked

    def _build_start(self, initial_distribution: Any, initial_subtask: int | str) -> None:
        """Check and keep the start distribution ``eta`` and the initial subtask (eta off its final set)."""
        num_states, names = self.num_states, self.subtask_names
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

    def _index_and_freeze(self) -> None:
        """Index the final (subtask, state) pairs and make every array read-only."""
        num_subtasks, num_states = self.num_subtasks, self.num_states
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
        dense = stacked.toarray() if isinstance(stacked, sp.csr_matrix) else np.array(stacked)
        return dense.reshape(self.num_actions, self.num_states, self.num_states).transpose(1, 0, 2).copy()

    def dense_jumps(self) -> np.ndarray:
        """``T`` as a dense ``(K, S, S)`` array (a copy), with zero rows at non-final states."""
        out = np.zeros((self.num_subtasks, self.num_states, self.num_states))
        jumps = self.jump_matrix.toarray() if isinstance(self.jump_matrix, sp.csr_matrix) else self.jump_matrix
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
