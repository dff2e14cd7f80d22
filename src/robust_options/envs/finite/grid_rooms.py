"""The Rooms grid world: the paper's Rooms on a grid of cells, as a finite multi-task MDP.

The paper's Rooms (Section 5; geometry from the authors' repository keyshor/rosac,
``hybrid_gym/envs/rooms/mode.py`` and ``hybrid_gym/envs/rooms/transition.py``) on a grid of unit
cells (``scale`` cells per unit for a finer one). ``RobustGridRooms-v0``
(:class:`~robust_options.envs.finite.env.GridRoomsEnv`) runs it:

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

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from robust_options._validation import finite_real, positive_int, probability
from robust_options.envs.finite.mdp import FiniteMultiTaskMDP

__all__ = ["GRID_OBSTACLE", "GRID_ROOMS_SUBTASKS", "GridRooms", "build_grid_rooms"]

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
    scale = positive_int(scale, "scale")
    slip = probability(slip, "slip", open_high=True)
    exit_bonus = finite_real(exit_bonus, "exit_bonus")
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
