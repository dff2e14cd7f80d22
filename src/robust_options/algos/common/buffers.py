"""Replay-buffer pieces every algorithm of the library uses: checkpoints that pickle only the rows
written, and ``add`` refusing non-finite values.

SB3's replay buffers pickle all ``buffer_size`` rows into every checkpoint however few were
written; :class:`WrittenRowsPickle` keeps the written ones only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer

__all__ = [
    "CompactDictReplayBuffer",
    "CompactReplayBuffer",
    "FiniteRows",
    "WrittenRowsPickle",
    "check_finite",
    "restore_unwritten_rows",
    "without_unwritten_rows",
]


def without_unwritten_rows(state: dict[str, Any], rows: dict[str, int]) -> dict[str, Any]:
    """A copy of a buffer's ``__dict__`` whose arrays named in ``rows`` keep only their first ``rows[name]`` rows.

    Replay buffers allocate every row up front (SB3's default 1M rows are 8.6 GB per F1/10th buffer)
    and checkpoints pickle them: a buffer's ``__getstate__`` cuts the rows never written. An entry
    that is a dict of arrays (``DictReplayBuffer``'s observations) is cut key by key.
    """
    state = dict(state)
    for name, count in rows.items():
        value = state.get(name)
        if isinstance(value, np.ndarray):
            state[name] = value[:count]
        elif isinstance(value, dict):
            state[name] = {key: array[:count] for key, array in value.items()}
    return state


def restore_unwritten_rows(state: dict[str, Any], names: Sequence[str], size: int, fill: int = 0) -> None:
    """Grow, in ``state``, each array in ``names`` cut by :func:`without_unwritten_rows` back to ``size`` rows.

    The rows past the written ones are what the buffer allocates: ``fill`` (zeros by default).
    """

    def grown(array: np.ndarray) -> np.ndarray:
        if len(array) >= size:
            return array
        whole = np.full((size, *array.shape[1:]), fill, dtype=array.dtype)
        whole[: len(array)] = array
        return whole

    for name in names:
        value = state.get(name)
        if isinstance(value, np.ndarray):
            state[name] = grown(value)
        elif isinstance(value, dict):
            state[name] = {key: grown(array) for key, array in value.items()}


def check_finite(value: Any, name: str) -> None:
    """``ValueError`` naming ``name`` unless every number in ``value`` (an array or a dict of arrays) is finite.

    Where data enters a replay buffer: one NaN there reaches every weight at the next update, and
    training goes on silently until an action is NaN.
    """
    if isinstance(value, dict):
        for key, item in value.items():
            check_finite(item, f"{name}[{key!r}]")
        return
    array = np.asarray(value)
    if array.dtype.kind in "fc" and not np.isfinite(array).all():
        shown = array.ravel()[~np.isfinite(array.ravel())][:3].tolist()
        raise ValueError(
            f"{name}: the env gave a non-finite value ({', '.join(map(str, shown))}); a replay buffer takes "
            "finite numbers only (check the env or its wrappers)"
        )


class WrittenRowsPickle:
    """Mixin for SB3 replay buffers (``ReplayBuffer``, ``DictReplayBuffer``): pickle only the rows written.

    Checkpoints (``save_replay_buffer``) then take the size of the data, not of ``buffer_size``;
    the unpickled buffer has every row again (zeros past the written ones, as SB3 allocates) and
    samples and continues as the original would.
    """

    #: The arrays with one entry per row.
    _ROW_ARRAYS: tuple[str, ...] = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
    #: What the buffer allocates in a row array, where it is not 0.
    _ROW_FILLS: dict[str, int] = {}

    buffer_size: int
    pos: int
    full: bool

    def _rows_written(self) -> int:
        return self.buffer_size if self.full else self.pos

    def __getstate__(self) -> dict[str, Any]:
        """The buffer's ``__dict__`` with its row arrays cut to the rows written."""
        written = self._rows_written()
        rows = dict.fromkeys(self._ROW_ARRAYS, written)
        if getattr(self, "optimize_memory_usage", False) and not self.full:
            rows["observations"] = min(written + 1, self.buffer_size)  # the last next observation lies at pos
        return without_unwritten_rows(self.__dict__, rows)

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Grow the row arrays back to ``buffer_size`` rows."""
        for name in self._ROW_ARRAYS:
            restore_unwritten_rows(state, [name], state["buffer_size"], fill=self._ROW_FILLS.get(name, 0))
        self.__dict__.update(state)


class FiniteRows:
    """Mixin for SB3 replay buffers: ``add`` refuses non-finite observations and rewards (:func:`check_finite`)."""

    def add(self, obs: Any, next_obs: Any, action: Any, reward: Any, done: Any, infos: Any) -> None:
        """SB3's ``add``, after :func:`check_finite` on the observations and rewards."""
        check_finite(obs, "obs")
        check_finite(next_obs, "next_obs")
        check_finite(reward, "reward")
        super().add(obs, next_obs, action, reward, done, infos)  # type: ignore[misc]


class CompactReplayBuffer(FiniteRows, WrittenRowsPickle, ReplayBuffer):
    """SB3's ``ReplayBuffer`` whose pickles (checkpoints) hold only the rows written."""


class CompactDictReplayBuffer(FiniteRows, WrittenRowsPickle, DictReplayBuffer):
    """SB3's ``DictReplayBuffer`` whose pickles (checkpoints) hold only the rows written."""
