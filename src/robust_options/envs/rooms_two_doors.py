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

import numpy as np

from robust_options.envs.rendering import Canvas
from robust_options.envs.rooms import (
    _COLORS,
    COMPLETION_DEPTH,
    EXIT_DIRECTIONS,
    HALF_CELL,
    HALF_DOOR,
    HALF_ROOM,
    JUMP_ROTATIONS,
    ROOM_SHIFT,
    RoomLayout,
    RoomsEnv,
)

__all__ = ["TOP_DOORS", "TRAP", "TWO_DOORS_LAYOUT", "TwoDoorRoomsEnv"]

# The two top doors' x ranges; the right one continues into the next room.
TOP_DOORS = ((-3.0, -1.0), (1.0, 3.0))
# The cell's corner the left top door jumps to: in the wall, so the next move crashes.
TRAP = (-HALF_CELL, -HALF_CELL)
_UP_SHIFT_X = (TOP_DOORS[1][0] + TOP_DOORS[1][1]) / 2.0

TWO_DOORS_LAYOUT = RoomLayout(
    free_rectangles=np.array(
        [
            [-HALF_ROOM, HALF_ROOM, -HALF_ROOM, HALF_ROOM],
            [-HALF_DOOR, HALF_DOOR, -HALF_CELL, -HALF_ROOM],
            [TOP_DOORS[0][0], TOP_DOORS[0][1], HALF_ROOM, HALF_CELL],
            [TOP_DOORS[1][0], TOP_DOORS[1][1], HALF_ROOM, HALF_CELL],
            [-HALF_CELL, -HALF_ROOM, -HALF_DOOR, HALF_DOOR],
            [HALF_ROOM, HALF_CELL, -HALF_DOOR, HALF_DOOR],
        ]
    ),
    obstacles=np.zeros((0, 4)),
    # left and right have one goal each (repeated to pad); up has both top doors' centres.
    goals=np.array([[[-5.0, 0.0], [-5.0, 0.0]], [[5.0, 0.0], [5.0, 0.0]], [[-2.0, 5.0], [2.0, 5.0]]]),
    exit_directions=EXIT_DIRECTIONS,
    jump_rotations=JUMP_ROTATIONS,
    # up through the right top door lands in the next bottom door: shifted left by the door's centre.
    jump_shifts=np.array([[0.0, ROOM_SHIFT], [0.0, ROOM_SHIFT], [_UP_SHIFT_X, ROOM_SHIFT]]),
    # up left of the right top door (through the left one) lands on the trap corner.
    trap_below_x=np.array([-math.inf, -math.inf, TOP_DOORS[1][0]]),
    trap=np.array(TRAP),
)


class TwoDoorRoomsEnv(RoomsEnv):
    """The authors' two-door Rooms; see the module docstring. Arguments as :class:`RoomsEnv`."""

    layout = TWO_DOORS_LAYOUT

    def _sample_initial_state(self, subtask: int) -> np.ndarray:
        return np.array([self.np_random.uniform(-HALF_DOOR, HALF_DOOR), -HALF_ROOM])

    def sample_naive_initial_state(self, subtask: int) -> np.ndarray:
        """The NAIVE baseline's hand-chosen start distribution: the whole bottom door (the authors' ``reset``)."""
        return np.array([self.np_random.uniform(-HALF_DOOR, HALF_DOOR), self.np_random.uniform(-5.0, -HALF_ROOM)])

    def _check_initial_state(self, state: Any, subtask: int) -> np.ndarray:
        # The trap corner the left top door jumps to is a state the env reaches (AROSAC's start-state
        # set D holds it): accepted as a start in any subtask, though it lies in the wall (and beyond
        # left's completion line); the first move from it crashes, as after the jump.
        if np.shape(state) == (2,) and tuple(np.asarray(state).tolist()) == TRAP:
            return np.array(TRAP)
        return super()._check_initial_state(state, subtask)

    def _draw_regions(self, canvas: Canvas) -> None:
        canvas.fill_rect(-HALF_CELL, -HALF_DOOR, -COMPLETION_DEPTH, HALF_DOOR, _COLORS["left"])
        canvas.fill_rect(COMPLETION_DEPTH, -HALF_DOOR, HALF_CELL, HALF_DOOR, _COLORS["right"])
        canvas.fill_rect(TOP_DOORS[1][0], COMPLETION_DEPTH, TOP_DOORS[1][1], HALF_CELL, _COLORS["up"])
        # The left top door leads nowhere.
        canvas.fill_rect(TOP_DOORS[0][0], COMPLETION_DEPTH, TOP_DOORS[0][1], HALF_CELL, _COLORS["trap"])
        canvas.fill_rect(-HALF_DOOR, -HALF_ROOM - 0.15, HALF_DOOR, -HALF_ROOM + 0.15, _COLORS["start"])
