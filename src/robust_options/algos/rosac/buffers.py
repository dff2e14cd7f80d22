"""The replay buffer of ROSAC: subtask-aware storage and balanced per-subtask sampling.

Every stored step keeps the subtask it was taken in, whether it completed that subtask, whether it
ended in a termination the target must respect (a crash, not the end of a fixed task), and its
*pre-jump* next observation. Completing steps also keep the post-jump observation of every
candidate next subtask and the mask of allowed ones; those are rare (about one step in ten on
Rooms, one in forty on F1/10th, whose observations are 1081 floats), so they live in a separate,
compact store with one slot per completing row currently in the buffer, and memory stays close to
a plain SAC buffer's.

Sampling is balanced: :meth:`MultiTaskReplayBuffer.sample_subtasks` draws ``batch_size`` rows for
*each* subtask, so every gradient step updates every option. With relabelling (an env that offers
:class:`~robust_options.envs.core.SubtaskFunctions`), a row can train every subtask ``k`` whose
final set does not contain its state; its reward, completion and jumps are recomputed for ``k``.
"""

from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer

from robust_options.algos.common.buffers import WrittenRowsPickle, check_finite, restore_unwritten_rows

try:  # SB3 checks the buffer fits in memory where psutil is installed; so do we.
    import psutil
except ImportError:  # pragma: no cover
    psutil = None

from robust_options.envs.core import SubtaskFunctions

__all__ = ["MultiTaskBatch", "MultiTaskReplayBuffer"]


@dataclass
class MultiTaskBatch:
    """A balanced batch in the stacked layout ``(K, B, ...)``: row block k trains subtask k.

    Attributes:
        observations: raw inner observations ``(K, B, *obs_shape)``.
        actions: actions scaled to ``[-1, 1]``, ``(K, B, A)``.
        rewards: ``(K, B)``, for subtask k (recomputed when relabelled).
        next_observations: pre-jump next observations ``(K, B, *obs_shape)``.
        terminals: ``(K, B)`` 1.0 where the step ended in a termination that stops bootstrapping.
        completed: ``(K, B)`` bool, whether the step completed subtask k.
        completed_index: ``(M,)`` flat indices (into ``K * B``) of the completing rows.
        candidate_observations: ``(M, K, *obs_shape)`` post-jump observation per candidate next subtask.
        candidate_allowed: ``(M, K)`` bool mask of the allowed next subtasks.
        weights: ``(K,)`` 1.0 for subtasks that had data to sample, 0.0 otherwise.
        subtask_timeouts: ``(K, B)`` 1.0 where the step was taken in subtask k and the per-subtask
            time limit truncated it there (``info["subtask_timed_out"]``); a relabelled row is no
            timeout for the other subtasks. ``None``: not recorded.
    """

    observations: th.Tensor
    actions: th.Tensor
    rewards: th.Tensor
    next_observations: th.Tensor
    terminals: th.Tensor
    completed: th.Tensor
    completed_index: th.Tensor
    candidate_observations: th.Tensor
    candidate_allowed: th.Tensor
    weights: th.Tensor
    subtask_timeouts: th.Tensor | None = None


class _SubtaskRings:
    """For each subtask, the buffer rows it may sample, oldest first, with O(1) push, pop and draw.

    The buffer overwrites its rows oldest first, so the rows of every subtask leave in the order
    they came: each subtask's rows form a queue, kept in a ring of ``int32`` that grows (doubling)
    on demand. Which subtasks hold a row is kept beside it (``member``, K bools a row), so an
    evicted row is popped from the head of exactly those rings. Memory: ``4`` bytes per member
    (at most twice that while a ring has spare room) plus ``K`` bytes per row, where an index with
    a position per (subtask, row) would take ``16 K`` bytes per row.
    """

    def __init__(self, num_subtasks: int, capacity: int, initial: int = 1024) -> None:
        self.capacity = int(capacity)
        size = max(1, min(self.capacity, initial))
        self.rings = [np.zeros(size, dtype=np.int32) for _ in range(num_subtasks)]
        self.head = np.zeros(num_subtasks, dtype=np.int64)
        self.count = np.zeros(num_subtasks, dtype=np.int64)
        self.member = np.zeros((self.capacity, num_subtasks), dtype=bool)

    def push(self, subtask: int, row: int) -> None:
        ring, n = self.rings[subtask], int(self.count[subtask])
        if n == len(ring):  # full: unroll into a ring twice as large (never beyond the buffer)
            grown = np.zeros(min(2 * len(ring), self.capacity), dtype=np.int32)
            grown[:n] = np.roll(ring, -int(self.head[subtask]))
            self.rings[subtask] = ring = grown
            self.head[subtask] = 0
        ring[(self.head[subtask] + n) % len(ring)] = row
        self.count[subtask] = n + 1
        self.member[row, subtask] = True

    def evict(self, row: int) -> None:
        """Remove ``row`` (the oldest row of every ring that holds it)."""
        for subtask in np.flatnonzero(self.member[row]):
            ring = self.rings[subtask]
            if ring[self.head[subtask]] != row:
                raise RuntimeError(f"replay buffer index corrupted: row {row} is not the oldest of subtask {subtask}")
            self.head[subtask] = (self.head[subtask] + 1) % len(ring)
            self.count[subtask] -= 1
        self.member[row] = False

    def draw(self, uniform: np.ndarray) -> np.ndarray:
        """``(K, B)`` rows, ``uniform (K, B)`` in ``[0, 1)`` picking uniformly among each subtask's rows."""
        rows = np.zeros(uniform.shape, dtype=np.int64)
        for subtask, ring in enumerate(self.rings):
            n = int(self.count[subtask])
            if n:
                offsets = (uniform[subtask] * n).astype(np.int64)
                rows[subtask] = ring[(self.head[subtask] + offsets) % len(ring)]
        return rows

    def rows_of(self, subtask: int) -> np.ndarray:
        """The rows of ``subtask``, oldest first."""
        ring = self.rings[subtask]
        return ring[(self.head[subtask] + np.arange(self.count[subtask])) % len(ring)].astype(np.int64)

    @property
    def nbytes(self) -> int:
        return sum(r.nbytes for r in self.rings) + self.member.nbytes + self.head.nbytes + self.count.nbytes


class MultiTaskReplayBuffer(WrittenRowsPickle, ReplayBuffer):
    """Replay buffer for multi-task envs; see the module docstring.

    It subclasses SB3's ``ReplayBuffer`` so that ``save_replay_buffer``/``load_replay_buffer`` and
    ``OffPolicyAlgorithm`` accept it, but stores its own arrays (``buffer_size`` rows in total,
    shared by all envs).

    Args:
        buffer_size: rows kept (the oldest are overwritten).
        observation_space: the env's ``Dict(observation, subtask)`` space.
        action_space: the (Box) action space; actions are stored scaled to ``[-1, 1]`` as SB3 does.
        device: torch device of sampled batches.
        n_envs: number of parallel envs feeding the buffer.
        optimize_memory_usage: unsupported, must be False.
        successors: ``(K, K)`` bool, which subtasks may follow which (default: all).
        subtask_functions: the env's batched per-subtask functions; given, rows are relabelled.
        handle_timeout_termination: kept for SB3 compatibility; truncations always bootstrap here.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        successors: np.ndarray | None = None,
        subtask_functions: SubtaskFunctions | None = None,
        handle_timeout_termination: bool = True,
    ) -> None:
        if optimize_memory_usage:
            raise ValueError("optimize_memory_usage is not supported by MultiTaskReplayBuffer")
        if not isinstance(observation_space, spaces.Dict) or set(observation_space.spaces) != {
            "observation",
            "subtask",
        }:
            raise ValueError(f"observation_space must be Dict(observation, subtask), got {observation_space}")
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs=n_envs)
        if buffer_size < n_envs:
            raise ValueError(f"buffer_size must be at least n_envs={n_envs}, got {buffer_size}")
        self.buffer_size = int(buffer_size)
        self.handle_timeout_termination = handle_timeout_termination
        inner = observation_space["observation"]
        self.num_subtasks = k = int(cast(spaces.Discrete, observation_space["subtask"]).n)
        self.inner_shape = tuple(cast("tuple[int, ...]", inner.shape))  # a flattenable space (Box, Discrete, ...)
        self.inner_dtype = inner.dtype if inner.dtype is not None else np.float32
        self.successors = np.ones((k, k), dtype=bool) if successors is None else np.asarray(successors, dtype=bool)
        if self.successors.shape != (k, k):
            raise ValueError(f"successors must have shape ({k}, {k}), got {self.successors.shape}")
        self.subtask_functions = subtask_functions
        n = self.buffer_size
        if psutil is not None:
            mem_available = psutil.virtual_memory().available
        self.observations = np.zeros((n, *self.inner_shape), dtype=self.inner_dtype)
        self.next_observations = np.zeros((n, *self.inner_shape), dtype=self.inner_dtype)
        self.actions = np.zeros((n, self.action_dim), dtype=np.float32)
        self.rewards = np.zeros(n, dtype=np.float32)
        self.subtasks = np.zeros(n, dtype=np.min_scalar_type(k - 1))
        self.terminals = np.zeros(n, dtype=bool)
        self.completed = np.zeros(n, dtype=bool)
        self.slots = np.full(n, -1, dtype=np.int32)
        # SB3's ReplayBuffer API exposes these; they mirror ``terminals`` / are unused here.
        self.dones = self.terminals
        self.timeouts = np.zeros(n, dtype=bool)
        self.subtask_timeouts = np.zeros(n, dtype=bool)  # truncated by the subtask's own time limit
        self._index = _SubtaskRings(k, n)
        self._collected = np.zeros(k, dtype=np.int64)  # rows taken in each subtask, now in the buffer
        # Candidate storage grows on demand (doubling): completions are rare and their share is
        # not known in advance (one step in ten on Rooms, one in forty on F1/10th).
        capacity = min(1024, max(16, n // 16))
        self.candidate_observations = np.zeros((capacity, k, *self.inner_shape), dtype=self.inner_dtype)
        self.candidate_allowed = np.zeros((capacity, k), dtype=bool)
        self._free_slots: list[int] = list(range(capacity - 1, -1, -1))
        if psutil is not None:
            # SB3's check, on what a full buffer holds: the per-row arrays and one index entry per row.
            total_memory_usage = self.nbytes_per_row(completion_share=0.0) * n
            if total_memory_usage > mem_available:
                warnings.warn(
                    "This system does not have apparently enough memory to store the complete "
                    f"replay buffer {total_memory_usage / 1e9:.2f}GB > {mem_available / 1e9:.2f}GB",
                    stacklevel=2,
                )

    def nbytes_per_row(self, completion_share: float | None = None) -> float:
        """Bytes per row of a full buffer: the per-row arrays, the index, and the candidate store.

        Args:
            completion_share: the share of rows that complete a subtask (each holds K candidate
                observations); ``None`` takes the share in the buffer now.
        """
        per_row: float = sum(a.itemsize * int(np.prod(a.shape[1:])) for a in self._row_arrays())
        size = self.size()
        if completion_share is None:
            completion_share = float(self.completed[:size].mean()) if size else 0.0
        members_per_row = float(self._index.count.sum()) / size if size else 1.0
        per_row += self.num_subtasks * self._index.member.itemsize + 4 * members_per_row
        candidate = self.candidate_observations[0].nbytes + self.candidate_allowed[0].nbytes
        return float(per_row + completion_share * candidate)

    def nbytes(self) -> int:
        """Bytes held now by the buffer's arrays (rows, index, candidate store)."""
        arrays = (*self._row_arrays(), self.candidate_observations, self.candidate_allowed)
        return sum(a.nbytes for a in arrays) + self._index.nbytes

    _ROW_ARRAYS = (
        "observations", "next_observations", "actions", "rewards", "subtasks", "terminals", "completed", "slots",
        "timeouts", "subtask_timeouts",
    )  # fmt: skip
    _ROW_FILLS = {"slots": -1}  # no candidates

    def _row_arrays(self) -> tuple[np.ndarray, ...]:
        """The arrays with one entry per row (the candidate store and the index are not)."""
        return tuple(getattr(self, name) for name in self._ROW_ARRAYS)

    def __getstate__(self) -> dict[str, Any]:
        """Pickle only the rows written and their index entries (:class:`WrittenRowsPickle`)."""
        state = super().__getstate__()
        del state["dones"]  # the same array as terminals
        index = state["_index"] = copy.copy(self._index)
        index.member = index.member[: self._rows_written()]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Grow the rows and the index back to ``buffer_size``; ``dones`` is ``terminals`` again."""
        restore_unwritten_rows(vars(state["_index"]), ["member"], state["buffer_size"])
        # Buffers pickled before subtask timeouts were recorded: none recorded.
        state.setdefault("subtask_timeouts", np.zeros(len(state["terminals"]), dtype=bool))
        super().__setstate__(state)
        self.dones = self.terminals

    @property
    def relabel(self) -> bool:
        """Whether rows are relabelled to train every subtask."""
        return self.subtask_functions is not None

    def candidate_rows_in_use(self) -> int:
        """Completing rows whose candidate observations are stored now."""
        return len(self.candidate_observations) - len(self._free_slots)

    # ------------------------------------------------------------------ storage
    def add(self, obs, next_obs, action, reward, done, infos: list[dict[str, Any]]) -> None:
        """Store one step of every env; ``infos`` must follow the multi-task contract."""
        observation = np.asarray(obs["observation"]).reshape(self.n_envs, *self.inner_shape)
        subtask = np.asarray(obs["subtask"]).reshape(self.n_envs)
        next_observation = np.asarray(next_obs["observation"]).reshape(self.n_envs, *self.inner_shape)
        action = np.asarray(action, dtype=np.float32).reshape(self.n_envs, self.action_dim)
        reward = np.asarray(reward, dtype=np.float32).reshape(self.n_envs)
        done = np.asarray(done, dtype=bool).reshape(self.n_envs)
        check_finite(observation, "obs['observation']")
        check_finite(next_observation, "next_obs['observation']")
        check_finite(reward, "reward")
        for info in infos:
            for key in ("completion_observation", "candidate_observations"):
                if key in info:
                    check_finite(info[key], f"info[{key!r}]")
        valid_for = None
        if self.subtask_functions is not None:
            valid_for = ~np.stack(
                [
                    np.asarray(self.subtask_functions.is_complete(observation, j), dtype=bool)
                    for j in range(self.num_subtasks)
                ],
                axis=1,
            )
        for e in range(self.n_envs):
            info = infos[e]
            if "subtask_completed" not in info:
                raise ValueError(
                    "infos: the env does not follow the multi-task contract (no 'subtask_completed' key in info)"
                )
            row = self.pos
            self._evict(row)
            completed = bool(info["subtask_completed"])
            timeout = bool(info.get("TimeLimit.truncated", False))
            self.observations[row] = observation[e]
            self.next_observations[row] = info["completion_observation"] if completed else next_observation[e]
            self.actions[row] = action[e]
            self.rewards[row] = reward[e]
            self.subtasks[row] = subtask[e]
            self._collected[subtask[e]] += 1
            # A completed fixed task also terminates; the game goes on, so it bootstraps like a jump.
            self.terminals[row] = done[e] and not timeout and not completed
            self.completed[row] = completed
            self.timeouts[row] = timeout
            self.subtask_timeouts[row] = bool(info.get("subtask_timed_out", False))
            if completed:
                slot = self._allocate_slot()
                self.candidate_observations[slot] = info["candidate_observations"]
                self.candidate_allowed[slot] = info["allowed_next_subtasks"]
                self.slots[row] = slot
            if valid_for is None:
                self._index.push(int(subtask[e]), row)
            else:
                for j in np.flatnonzero(valid_for[e]):
                    self._index.push(int(j), row)
            self.pos += 1
            if self.pos == self.buffer_size:
                self.full = True
                self.pos = 0

    def _evict(self, row: int) -> None:
        if not self.full:  # the row was never written
            return
        self._index.evict(row)
        self._collected[self.subtasks[row]] -= 1
        if self.slots[row] >= 0:
            self._free_slots.append(int(self.slots[row]))
            self.slots[row] = -1

    def _allocate_slot(self) -> int:
        if not self._free_slots:
            old = len(self.candidate_observations)
            self.candidate_observations = np.concatenate(
                [self.candidate_observations, np.zeros_like(self.candidate_observations)]
            )
            self.candidate_allowed = np.concatenate([self.candidate_allowed, np.zeros_like(self.candidate_allowed)])
            self._free_slots = list(range(2 * old - 1, old - 1, -1))
        return self._free_slots.pop()

    def reset(self) -> None:
        """Empty the buffer."""
        super().reset()
        self._index = _SubtaskRings(self.num_subtasks, self.buffer_size)
        self._collected[:] = 0
        self.slots[:] = -1
        self._free_slots = list(range(len(self.candidate_observations) - 1, -1, -1))

    def rows_available(self) -> np.ndarray:
        """``(K,)`` number of rows each subtask can sample from (with relabelling, more than it collected)."""
        return self._index.count.copy()

    def rows_collected(self) -> np.ndarray:
        """``(K,)`` number of rows in the buffer that were taken while acting in each subtask."""
        return self._collected.copy()

    # ------------------------------------------------------------------ sampling
    def sample(self, batch_size: int, env=None) -> MultiTaskBatch:  # type: ignore[override]
        """A balanced :class:`MultiTaskBatch` of ``batch_size`` rows per subtask (as :meth:`sample_subtasks`).

        SB3's buffers return ``batch_size`` rows in all; ROSAC's batches are per subtask, so this
        returns ``K * batch_size`` rows in the stacked layout, never a flat ``ReplayBufferSamples``.
        """
        return self.sample_subtasks(batch_size, env=env)

    def sample_rows(self, batch_size: int) -> np.ndarray:
        """``(K, batch_size)`` row indices, uniform per subtask (zeros for subtasks without rows)."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        # The global generator, which SB3's set_random_seed seeds, as SB3's own buffers use.
        uniform = np.random.random_sample((self.num_subtasks, batch_size))  # noqa: NPY002
        return self._index.draw(uniform)

    def sample_subtasks(self, batch_size: int, env=None) -> MultiTaskBatch:
        """A balanced :class:`MultiTaskBatch` of ``batch_size`` rows per subtask."""
        if env is not None:
            raise ValueError("MultiTaskReplayBuffer does not support VecNormalize")
        if self.size() == 0:
            raise ValueError("the replay buffer is empty")
        rows = self.sample_rows(batch_size)
        return self.batch_from_rows(rows)

    def batch_from_rows(self, rows: np.ndarray) -> MultiTaskBatch:
        """The :class:`MultiTaskBatch` for ``rows (K, B)``: row block k is used to train subtask k."""
        k, b = rows.shape
        flat = rows.reshape(-1)
        observations = self.observations[flat].reshape(k, b, *self.inner_shape)
        next_observations = self.next_observations[flat].reshape(k, b, *self.inner_shape)
        actions = self.actions[flat].reshape(k, b, self.action_dim)
        terminals = self.terminals[rows]
        subtask_of_block = np.repeat(np.arange(k), b)
        if self.subtask_functions is None:
            rewards = self.rewards[rows]
            completed = self.completed[rows]
            completed_index = np.flatnonzero(completed.reshape(-1))
            slots = self.slots[flat[completed_index]]
            candidates = self.candidate_observations[slots]
            allowed = self.candidate_allowed[slots]
        else:
            functions = self.subtask_functions
            flat_next = next_observations.reshape(k * b, *self.inner_shape)
            rewards = np.asarray(
                functions.reward(
                    observations.reshape(k * b, *self.inner_shape),
                    actions.reshape(k * b, -1),
                    flat_next,
                    terminals.reshape(-1),
                    subtask_of_block,
                ),
                dtype=np.float32,
            ).reshape(k, b)
            completed = np.asarray(functions.is_complete(flat_next, subtask_of_block), dtype=bool).reshape(k, b)
            completed &= ~terminals
            completed_index = np.flatnonzero(completed.reshape(-1))
            finals = flat_next[completed_index]
            source = subtask_of_block[completed_index]
            candidates = np.stack(
                [
                    np.asarray(functions.jump(finals, source, j), dtype=self.inner_dtype).reshape(
                        len(finals), *self.inner_shape
                    )
                    for j in range(k)
                ],
                axis=1,
            )
            allowed = self.successors[source]
        weights = (self._index.count > 0).astype(np.float32)
        own = self.subtasks[rows] == np.arange(k)[:, None]
        subtask_timeouts = self.subtask_timeouts[rows] & own
        to = self.to_torch
        return MultiTaskBatch(
            observations=to(observations),
            actions=to(actions),
            rewards=to(rewards),
            next_observations=to(next_observations),
            terminals=to(terminals.astype(np.float32)),
            completed=th.as_tensor(completed, device=self.device),
            completed_index=th.as_tensor(completed_index, device=self.device),
            candidate_observations=to(candidates),
            candidate_allowed=th.as_tensor(allowed, device=self.device),
            weights=to(weights),
            subtask_timeouts=to(subtask_timeouts.astype(np.float32)),
        )

    def to_torch(self, array: np.ndarray, copy: bool = True) -> th.Tensor:
        """A tensor on the buffer's device (floats kept as stored; integer observations kept integer)."""
        return th.as_tensor(array, device=self.device)
