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

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer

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


class _MemberIndex:
    """For each subtask, the set of buffer rows it may sample, with O(1) insert, remove and draw."""

    def __init__(self, num_subtasks: int, capacity: int) -> None:
        self.members = np.zeros((num_subtasks, capacity), dtype=np.int64)
        self.position = np.full((num_subtasks, capacity), -1, dtype=np.int64)
        self.count = np.zeros(num_subtasks, dtype=np.int64)

    def add(self, subtask: int, row: int) -> None:
        n = self.count[subtask]
        self.members[subtask, n] = row
        self.position[subtask, row] = n
        self.count[subtask] = n + 1

    def remove(self, subtask: int, row: int) -> None:
        p = self.position[subtask, row]
        last = self.count[subtask] - 1
        moved = self.members[subtask, last]
        self.members[subtask, p] = moved
        self.position[subtask, moved] = p
        self.position[subtask, row] = -1
        self.count[subtask] = last

    def rows_of(self, row: int) -> np.ndarray:
        return np.flatnonzero(self.position[:, row] >= 0)


class MultiTaskReplayBuffer(ReplayBuffer):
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
        self.num_subtasks = k = int(observation_space["subtask"].n)
        self.inner_shape = tuple(inner.shape)
        self.inner_dtype = inner.dtype if inner.dtype is not None else np.float32
        self.successors = np.ones((k, k), dtype=bool) if successors is None else np.asarray(successors, dtype=bool)
        if self.successors.shape != (k, k):
            raise ValueError(f"successors must have shape ({k}, {k}), got {self.successors.shape}")
        self.subtask_functions = subtask_functions
        n = self.buffer_size
        self.observations = np.zeros((n, *self.inner_shape), dtype=self.inner_dtype)
        self.next_observations = np.zeros((n, *self.inner_shape), dtype=self.inner_dtype)
        self.actions = np.zeros((n, self.action_dim), dtype=np.float32)
        self.rewards = np.zeros(n, dtype=np.float32)
        self.subtasks = np.zeros(n, dtype=np.int64)
        self.terminals = np.zeros(n, dtype=bool)
        self.completed = np.zeros(n, dtype=bool)
        self.slots = np.full(n, -1, dtype=np.int64)
        # SB3's ReplayBuffer API exposes these; they mirror ``terminals`` / are unused here.
        self.dones = self.terminals
        self.timeouts = np.zeros(n, dtype=bool)
        self._index = _MemberIndex(k, n)
        capacity = max(16, n // 16)
        self.candidate_observations = np.zeros((capacity, k, *self.inner_shape), dtype=self.inner_dtype)
        self.candidate_allowed = np.zeros((capacity, k), dtype=bool)
        self._free_slots: list[int] = list(range(capacity - 1, -1, -1))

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
            # A completed fixed task also terminates; the game goes on, so it bootstraps like a jump.
            self.terminals[row] = done[e] and not timeout and not completed
            self.completed[row] = completed
            self.timeouts[row] = timeout
            if completed:
                slot = self._allocate_slot()
                self.candidate_observations[slot] = info["candidate_observations"]
                self.candidate_allowed[slot] = info["allowed_next_subtasks"]
                self.slots[row] = slot
            if valid_for is None:
                self._index.add(int(subtask[e]), row)
            else:
                for j in np.flatnonzero(valid_for[e]):
                    self._index.add(int(j), row)
            self.pos += 1
            if self.pos == self.buffer_size:
                self.full = True
                self.pos = 0

    def _evict(self, row: int) -> None:
        if not self.full:  # the row was never written
            return
        for j in self._index.rows_of(row):
            self._index.remove(int(j), row)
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
        self._index = _MemberIndex(self.num_subtasks, self.buffer_size)
        self.slots[:] = -1
        self._free_slots = list(range(len(self.candidate_observations) - 1, -1, -1))

    def rows_available(self) -> np.ndarray:
        """``(K,)`` number of rows each subtask can sample from."""
        return self._index.count.copy()

    # ------------------------------------------------------------------ sampling
    def sample(self, batch_size: int, env=None):
        """Not available: ROSAC samples balanced per-subtask batches with :meth:`sample_subtasks`."""
        raise TypeError("MultiTaskReplayBuffer samples per subtask: use sample_subtasks(batch_size)")

    def sample_rows(self, batch_size: int) -> np.ndarray:
        """``(K, batch_size)`` row indices, uniform per subtask (zeros for subtasks without rows)."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        counts = self._index.count
        # The global generator, which SB3's set_random_seed seeds, as SB3's own buffers use.
        uniform = np.random.random_sample((self.num_subtasks, batch_size))  # noqa: NPY002
        draws = (uniform * np.maximum(counts, 1)[:, None]).astype(np.int64)
        rows = np.take_along_axis(self._index.members, draws, axis=1)
        rows[counts == 0] = 0
        return rows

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
        )

    def to_torch(self, array: np.ndarray, copy: bool = True) -> th.Tensor:
        """A tensor on the buffer's device (floats kept as stored; integer observations kept integer)."""
        return th.as_tensor(array, device=self.device)
