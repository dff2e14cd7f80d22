"""``RobustTwoDoorRooms-v0``: Rooms with two doors in the top wall, one of which leads nowhere.

A benchmark the authors built and never published (keyshor/rosac,
``hybrid_gym/envs/rooms_two_doors/``: ``mode.py``, ``transition.py``, ``hybrid_env.py``; trained
there by ``test/rooms/cegrl_two_doors.py``). The robot, its moves, the subtasks and the rewards'
scale are those of :mod:`robust_options.envs.rooms`; the room differs:

Geometry (coordinates centred on the room; one cell spans ``[-6, 6]^2``):

* The interior is ``[-4, 4]^2``, walls 2 thick. The bottom, left and right walls have one door of
  width 2 in the middle (``|x| <= 1``, resp. ``|y| <= 1``); the top wall has two, ``x in [-3, -1]``
  (the left top door) and ``x in [1, 3]`` (the right top door). There is no obstacle.
* A move is a crash if its straight segment leaves the free space (interior and door passages) or
  the cell; segments are tested exactly, as on Rooms.

Subtasks (index order) ``left`` (complete when ``x < -5``), ``right`` (``x > 5``), ``up``
(``y > 5``: through either top door), reached by a safe move.

Spaces: as Rooms. Action ``Box(-1, 1, (2,))``: speed ``a[0]``, heading ``a[1] * pi / 2``.
Observation ``Dict(observation=Box(-7/6, 7/6, (2,), float32), subtask=Discrete(3))``: position / 6.

Reward of a step in subtask ``sigma``: ``-min_g ||g - p'|| / 10`` over the subtask's goals ``g``
(left ``(-5, 0)``; right ``(5, 0)``; up: both top doors' centres, ``(-2, 5)`` and ``(2, 5)``),
``-25`` more on a crash (the episode terminates), ``+25`` (B) on the completing step.

Jumps: ``left``: ``(x, y) -> (y, -x - 10)``; ``right``: ``(x, y) -> (-y, x - 10)`` (as Rooms);
``up`` through the right top door (``x >= 1``): ``(x, y) -> (x - 2, y - 10)``, into the next bottom
door; ``up`` through the left top door (``x < 1``): to the cell's corner ``(-6, -6)``, which lies in
the wall, so the next move crashes whatever it is. Reward-wise both top doors are goals of ``up``;
only the right one can be followed by another subtask: the trap robust options learn to avoid (the
last subtask of a task may still take either).

Start states: ``x ~ U[-1, 1]``, ``y = -4`` (the top of the bottom door), or
``reset(options={"initial_state": (x, y)})``. Time limits: 25 steps per subtask (the authors'
``time_limits``), 150 per episode for training (as Rooms). ``gamma = 0.99``.

Differences from the authors' code, as on Rooms: collisions are tested on the whole segment (theirs
tests where the segment crosses the interior's boundary, which lets a move cut a door's corner);
randomness comes from the env's ``np_random``; completion is tested only on safe moves.

Version History:

* v0: initial version.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

from robust_options.envs.rendering import Canvas
from robust_options.envs.rooms import (
    CRASH_PENALTY,
    HALF_CELL,
    HALF_DOOR,
    HALF_ROOM,
    OBSERVATION_SCALE,
    REWARD_SCALE,
    ROOM_SHIFT,
    RoomsEnv,
    RoomsSubtaskFunctions,
    _completes,
    _rows,
    segment_in_free_space,
)

__all__ = ["TOP_DOORS", "TwoDoorRoomsEnv", "TwoDoorRoomsSubtaskFunctions"]

# The two top doors' x ranges; the right one continues into the next room.
TOP_DOORS = ((-3.0, -1.0), (1.0, 3.0))
_FREE_RECTANGLES = np.array(
    [
        [-HALF_ROOM, HALF_ROOM, -HALF_ROOM, HALF_ROOM],
        [-HALF_DOOR, HALF_DOOR, -HALF_CELL, -HALF_ROOM],
        [TOP_DOORS[0][0], TOP_DOORS[0][1], HALF_ROOM, HALF_CELL],
        [TOP_DOORS[1][0], TOP_DOORS[1][1], HALF_ROOM, HALF_CELL],
        [-HALF_CELL, -HALF_ROOM, -HALF_DOOR, HALF_DOOR],
        [HALF_ROOM, HALF_CELL, -HALF_DOOR, HALF_DOOR],
    ]
)
_NO_OBSTACLES = np.zeros((0, 4))
# Per subtask, its goals (padded by repeating the one goal of left and right).
GOALS = np.array([[[-5.0, 0.0], [-5.0, 0.0]], [[5.0, 0.0], [5.0, 0.0]], [[-2.0, 5.0], [2.0, 5.0]]])
# Leaving up left of this x (through the left top door) jumps to the trap corner.
_TRAP_BELOW_X = TOP_DOORS[1][0]
TRAP = (-HALF_CELL, -HALF_CELL)
_UP_SHIFT_X = (TOP_DOORS[1][0] + TOP_DOORS[1][1]) / 2.0


@numba.njit(cache=True)
def segment_is_safe(x0, y0, x1, y1):  # pragma: no cover - compiled
    """Whether the straight move (x0, y0) -> (x1, y1) stays in the two-door room's free space."""
    return segment_in_free_space(x0, y0, x1, y1, _FREE_RECTANGLES, _NO_OBSTACLES)


@numba.njit(cache=True)
def _step_reward(x, y, subtask, crashed):  # pragma: no cover - compiled
    """Reward of a move ending at (x, y) in ``subtask``: minus the distance to its nearest goal / 10."""
    nearest = math.inf
    for g in range(GOALS.shape[1]):
        nearest = min(nearest, math.hypot(GOALS[subtask, g, 0] - x, GOALS[subtask, g, 1] - y))
    reward = -nearest / REWARD_SCALE
    if crashed:
        reward -= CRASH_PENALTY
    return reward


@numba.njit(cache=True)
def _jump_point(x, y, completed):  # pragma: no cover - compiled
    """Change of coordinates into the next room after leaving through ``completed``'s exit."""
    if completed == 0:
        return y, -x - ROOM_SHIFT
    if completed == 1:
        return -y, x - ROOM_SHIFT
    if x < _TRAP_BELOW_X:
        return TRAP[0], TRAP[1]
    return x - _UP_SHIFT_X, y - ROOM_SHIFT


@numba.njit(cache=True)
def _two_doors_step(x, y, speed, heading, subtask):  # pragma: no cover - compiled
    """One move: (x', y', reward without bonus, crashed)."""
    theta = heading * (math.pi / 2.0)
    nx = x + speed * math.cos(theta)
    ny = y + speed * math.sin(theta)
    crashed = not segment_is_safe(x, y, nx, ny)
    return nx, ny, _step_reward(nx, ny, subtask, crashed), crashed


@numba.njit(cache=True)
def _batch_reward(positions, crashed, subtask, bonus):  # pragma: no cover - compiled
    out = np.empty(positions.shape[0])
    for i in range(positions.shape[0]):
        x, y, s = positions[i, 0], positions[i, 1], subtask[i]
        out[i] = _step_reward(x, y, s, crashed[i])
        if not crashed[i] and _completes(x, y, s):
            out[i] += bonus
    return out


@numba.njit(cache=True)
def _batch_jump(positions, completed):  # pragma: no cover - compiled
    out = np.empty_like(positions)
    for i in range(positions.shape[0]):
        out[i, 0], out[i, 1] = _jump_point(positions[i, 0], positions[i, 1], completed[i])
    return out


def point_is_free(x: float, y: float) -> bool:
    """Whether (x, y) lies in the two-door room's free space (interior or a door passage)."""
    return bool(segment_is_safe(float(x), float(y), float(x), float(y)))


class TwoDoorRoomsSubtaskFunctions(RoomsSubtaskFunctions):
    """Batched per-subtask reward, completion test and jump of the two-door room, on observations."""

    def reward(self, observation, action, next_observation, crashed, subtask) -> np.ndarray:
        """The env's reward of each step in ``subtask`` (bonus and crash penalty included)."""
        positions, crashed, subtask = _rows(
            next_observation, np.asarray(crashed, dtype=np.bool_), np.asarray(subtask, dtype=np.int64)
        )
        return _batch_reward(positions, crashed, subtask, self.completion_bonus)

    def jump(self, observation, completed_subtask, next_subtask) -> np.ndarray:
        """The observation after the jump out of ``completed_subtask`` (independent of ``next_subtask``)."""
        positions, completed = _rows(observation, np.asarray(completed_subtask, dtype=np.int64))
        return (_batch_jump(positions, completed) / OBSERVATION_SCALE).astype(np.float32)


_COLORS = {
    "wall": (70, 70, 70),
    "floor": (255, 255, 255),
    "left": (60, 110, 220),
    "right": (235, 190, 30),
    "up": (150, 150, 150),
    "trap": (200, 30, 30),
    "start": (60, 170, 80),
    "path": (30, 30, 30),
    "robot": (220, 60, 20),
    "text": (255, 255, 255),
}


class TwoDoorRoomsEnv(RoomsEnv):
    """The authors' two-door Rooms; see the module docstring. Arguments as :class:`RoomsEnv`."""

    # A move ends within one unit of the cell, at most sqrt(12^2 + 7^2) from a goal; a crash costs more.
    reward_bounds = RoomsEnv.reward_bounds

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._subtask_functions = TwoDoorRoomsSubtaskFunctions(self.completion_bonus)

    def _sample_initial_state(self, subtask: int) -> np.ndarray:
        return np.array([self.np_random.uniform(-HALF_DOOR, HALF_DOOR), -HALF_ROOM])

    def sample_naive_initial_state(self, subtask: int) -> np.ndarray:
        """The NAIVE baseline's hand-chosen start distribution: the whole bottom door (the authors' ``reset``)."""
        return np.array([self.np_random.uniform(-HALF_DOOR, HALF_DOOR), self.np_random.uniform(-5.0, -HALF_ROOM)])

    def _can_start_at(self, x: float, y: float) -> bool:
        return point_is_free(x, y)

    def _check_initial_state(self, state: Any, subtask: int) -> np.ndarray:
        # The trap corner the left top door jumps to is a state the env reaches (AROSAC's start-state
        # set D holds it): accepted as a start in any subtask, though it lies in the wall (and beyond
        # left's completion line); the first move from it crashes, as after the jump.
        if np.shape(state) == (2,) and tuple(np.asarray(state).tolist()) == TRAP:
            return np.array(TRAP)
        return super()._check_initial_state(state, subtask)

    def _transition(self, state: np.ndarray, action: np.ndarray, subtask: int):
        nx, ny, reward, crashed = _two_doors_step(
            float(state[0]), float(state[1]), float(action[0]), float(action[1]), subtask
        )
        return np.array([nx, ny]), reward, crashed

    def _jump(self, state: np.ndarray, completed: int, next_subtask: int) -> np.ndarray:
        return np.array(_jump_point(float(state[0]), float(state[1]), completed))

    def _draw(self) -> np.ndarray:
        margin = 0.5
        canvas = Canvas(
            (-HALF_CELL - margin, HALF_CELL + margin, -HALF_CELL - margin, HALF_CELL + margin),
            size=self.render_size,
            background=_COLORS["wall"],
        )
        for x0, x1, y0, y1 in _FREE_RECTANGLES:
            canvas.fill_rect(x0, y0, x1, y1, _COLORS["floor"])
        depth = 5.0  # completion beyond the middle of each door passage
        canvas.fill_rect(-HALF_CELL, -HALF_DOOR, -depth, HALF_DOOR, _COLORS["left"])
        canvas.fill_rect(depth, -HALF_DOOR, HALF_CELL, HALF_DOOR, _COLORS["right"])
        canvas.fill_rect(TOP_DOORS[1][0], depth, TOP_DOORS[1][1], HALF_CELL, _COLORS["up"])
        canvas.fill_rect(TOP_DOORS[0][0], depth, TOP_DOORS[0][1], HALF_CELL, _COLORS["trap"])  # leads nowhere
        canvas.fill_rect(-HALF_DOOR, -HALF_ROOM - 0.15, HALF_DOOR, -HALF_ROOM + 0.15, _COLORS["start"])
        if self.state is not None:
            current = self.subtasks[self.current_subtask]
            canvas.fill_rect(-HALF_CELL - margin, HALF_CELL, -HALF_CELL, HALF_CELL + margin, _COLORS[current])
            label = f"{current}, {self.subtasks_completed} completed"
            text_size = max(9, self.render_size // 30)
            canvas.text((-HALF_CELL + 0.1, HALF_CELL + margin - 0.06), label, _COLORS["text"], text_size)
            canvas.polyline(self.trace, _COLORS["path"], max(1.0, self.render_size / 240))
            canvas.circle(self.state, 0.2, _COLORS["robot"])
        return canvas.image
