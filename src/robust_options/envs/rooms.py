"""``RobustRooms-v0``: a point robot crossing an endless chain of identical rooms.

The paper's Rooms benchmark (Section 5; numbers from keyshor/rosac, ``hybrid_gym/envs/rooms/mode.py``).
Each room is entered through its bottom door; a subtask is to leave through one of the three other
exits. After an exit, coordinates change so that the exit just taken becomes the bottom door of the
next, identical room, and an adversary picks which exit to take there.

Geometry (coordinates centred on the room; one cell spans ``[-6, 6]^2``):

* The room interior is ``[-4, 4]^2``; walls are 2 thick. A door (width 2) sits in the middle of
  each wall: ``|x| <= 1`` through the bottom and top walls, ``|y| <= 1`` through the left and right.
* An L-shaped obstacle: a horizontal bar at ``y = -3`` for ``x in [-3, 0]`` and a vertical bar at
  ``x = 0`` for ``y in [-6, -3]``. The vertical bar splits the bottom door: its right half opens into
  the room, its left half leads into a side lane (``-3 < x < 0, y < -3``) whose only way out is its
  west end.
* A move is a crash if its straight segment leaves the free space (interior and door passages),
  touches the obstacle, or leaves the cell. Segments are tested exactly, so no corner can be cut.

Subtasks (index order): ``left`` (complete when ``x < -5``), ``right`` (``x > 5``), ``up``
(``y > 5``), reached by a safe move.

Spaces:

* Action ``Box(-1, 1, (2,))``: speed ``v = a[0]`` (negative moves backwards), heading
  ``theta = a[1] * pi / 2``; the robot moves by ``v * (cos theta, sin theta)``. Out-of-range actions
  are clipped (SB3 convention); non-finite ones raise ``ValueError``.
* Observation ``Dict(observation=Box(-7/6, 7/6, (2,), float32), subtask=Discrete(3))``: the position
  divided by 6.

Reward of a step in subtask ``sigma``: ``-||c_sigma - p'|| / 10`` with ``p'`` the new position and
``c_sigma`` the exit centre (left ``(-5, 0)``, right ``(5, 0)``, up ``(0, 5)``); ``-25`` more on a
crash (the episode terminates); ``+25`` (the completion bonus B) on the step that completes the
subtask.

Jumps: ``up``: ``(x, y) -> (x, y - 10)``; ``left``: rotate ``(x, y) -> (y, -x)`` then the up map;
``right``: rotate ``(x, y) -> (-y, x)`` then the up map. Leaving ``right`` above the middle
(``y > 0``) therefore lands in the left half of the next bottom door, in the side lane: the trap that
robust options learn to avoid. The jump does not depend on the next subtask.

Start states: ``x ~ U[0, 1]``, ``y = -4`` (top of the bottom door, right of the bar), or
``reset(options={"initial_state": (x, y)})`` in centred coordinates. Episodes are truncated after
25 steps in one subtask and (by default, for training) 150 steps in all; they start in a uniformly
random subtask unless ``initial_subtask`` or a ``task`` is given. ``gamma = 0.99``.

Two fixes over the reference code: collisions are tested on the whole move segment, and all
randomness comes from the env's ``np_random``.

Version History:

* v0: initial version. ``gymnasium.make("RobustRooms-v0", max_episode_steps=N)`` sets the env's
  own per-episode cap (150 registered; ``-1`` lifts it) and ``spec.max_episode_steps`` reports it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numba
import numpy as np
from gymnasium import spaces

from robust_options._validation import real_array
from robust_options.envs.core import Adversary, MultiTaskEnv, parse_subtask
from robust_options.envs.rendering import Canvas

__all__ = ["ROOMS_LAYOUT", "ROOM_SUBTASKS", "RoomLayout", "RoomsEnv", "RoomsSubtaskFunctions"]

ROOM_SUBTASKS = ("left", "right", "up")

HALF_CELL = 6.0
HALF_ROOM = 4.0
HALF_DOOR = 1.0
OBSERVATION_SCALE = 6.0
REWARD_SCALE = 10.0
CRASH_PENALTY = 25.0
COMPLETION_BONUS = 25.0
COMPLETION_DEPTH = 5.0
ROOM_SHIFT = 10.0

# Free space: the interior and the four door passages, as closed rectangles (x0, x1, y0, y1).
_FREE_RECTANGLES = np.array(
    [
        [-HALF_ROOM, HALF_ROOM, -HALF_ROOM, HALF_ROOM],
        [-HALF_DOOR, HALF_DOOR, -HALF_CELL, -HALF_ROOM],
        [-HALF_DOOR, HALF_DOOR, HALF_ROOM, HALF_CELL],
        [-HALF_CELL, -HALF_ROOM, -HALF_DOOR, HALF_DOOR],
        [HALF_ROOM, HALF_CELL, -HALF_DOOR, HALF_DOOR],
    ]
)
# The L-shaped obstacle: bar at y = -3 for x in [-3, 0]; bar at x = 0 for y in [-6, -3].
OBSTACLE_SEGMENTS = ((-3.0, -3.0, 0.0, -3.0), (0.0, -6.0, 0.0, -3.0))
_OBSTACLES = np.array(OBSTACLE_SEGMENTS)
# Per subtask: exit centre, outward direction (completion when direction . p > 5) and the jump's
# rotation (x', y') = (r00 x + r01 y, r10 x + r11 y - 10).
EXIT_CENTRES = np.array([[-5.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
EXIT_DIRECTIONS = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
JUMP_ROTATIONS = np.array([[[0.0, 1.0], [-1.0, 0.0]], [[0.0, -1.0], [1.0, 0.0]], [[1.0, 0.0], [0.0, 1.0]]])

_COVER_TOLERANCE = 1e-12


@numba.njit(cache=True)
def _clip_to_rectangle(x0, y0, dx, dy, x_lo, x_hi, y_lo, y_hi):  # pragma: no cover - compiled
    """Liang-Barsky: the parameter interval [t0, t1] of p + t d inside a closed rectangle (t0 > t1: empty)."""
    t0 = 0.0
    t1 = 1.0
    for axis in range(2):
        p = x0 if axis == 0 else y0
        d = dx if axis == 0 else dy
        lo = x_lo if axis == 0 else y_lo
        hi = x_hi if axis == 0 else y_hi
        if d == 0.0:
            if p < lo or p > hi:
                return 1.0, 0.0
        else:
            ta = (lo - p) / d
            tb = (hi - p) / d
            if ta > tb:
                ta, tb = tb, ta
            if ta > t0:
                t0 = ta
            if tb < t1:
                t1 = tb
    return t0, t1


@numba.njit(cache=True)
def _touches_axis_segment(x0, y0, dx, dy, sx0, sy0, sx1, sy1):  # pragma: no cover - compiled
    """Whether the segment p + t d, t in [0, 1], touches the axis-aligned segment (sx0, sy0)-(sx1, sy1)."""
    if sx0 == sx1:  # vertical obstacle x = c, y in [lo, hi]
        c, lo, hi, p, d, q, e = sx0, min(sy0, sy1), max(sy0, sy1), x0, dx, y0, dy
    else:  # horizontal obstacle y = c, x in [lo, hi]
        c, lo, hi, p, d, q, e = sy0, min(sx0, sx1), max(sx0, sx1), y0, dy, x0, dx
    if d == 0.0:
        if p != c:
            return False
        a, b = q, q + e
        if a > b:
            a, b = b, a
        return b >= lo and a <= hi
    t = (c - p) / d
    if t < 0.0 or t > 1.0:
        return False
    along = q + t * e
    return lo <= along <= hi


@numba.njit(cache=True)
def segment_in_free_space(x0, y0, x1, y1, rectangles, obstacles):  # pragma: no cover - compiled
    """Whether the segment (x0, y0) -> (x1, y1) lies in the union of the closed ``rectangles``
    (rows ``x0, x1, y0, y1``) and touches none of the axis-aligned ``obstacles`` (rows ``x0, y0, x1, y1``)."""
    dx = x1 - x0
    dy = y1 - y0
    for k in range(obstacles.shape[0]):
        if _touches_axis_segment(x0, y0, dx, dy, obstacles[k, 0], obstacles[k, 1], obstacles[k, 2], obstacles[k, 3]):
            return False
    n = rectangles.shape[0]
    starts = np.empty(n)
    ends = np.empty(n)
    for k in range(n):
        starts[k], ends[k] = _clip_to_rectangle(
            x0, y0, dx, dy, rectangles[k, 0], rectangles[k, 1], rectangles[k, 2], rectangles[k, 3]
        )
    # The segment is free iff the rectangles' parameter intervals cover [0, 1].
    reach = -1.0
    for k in range(n):
        if starts[k] <= 0.0 and ends[k] >= 0.0 and ends[k] > reach:
            reach = ends[k]
    if reach < 0.0:
        return False
    progress = True
    while reach < 1.0 and progress:
        progress = False
        for k in range(n):
            if starts[k] <= ends[k] and starts[k] <= reach + _COVER_TOLERANCE and ends[k] > reach:
                reach = ends[k]
                progress = True
    return reach >= 1.0


@numba.njit(cache=True)
def _completes(x, y, subtask, directions):  # pragma: no cover - compiled
    """Whether (x, y) lies in F_subtask (beyond the middle of the exit's door passage)."""
    return directions[subtask, 0] * x + directions[subtask, 1] * y > COMPLETION_DEPTH


@numba.njit(cache=True)
def _step_reward(x, y, subtask, crashed, goals):  # pragma: no cover - compiled
    """Reward of a move ending at (x, y) in ``subtask``, without the completion bonus."""
    nearest = math.inf
    for g in range(goals.shape[1]):
        nearest = min(nearest, math.hypot(goals[subtask, g, 0] - x, goals[subtask, g, 1] - y))
    reward = -nearest / REWARD_SCALE
    if crashed:
        reward -= CRASH_PENALTY
    return reward


@numba.njit(cache=True)
def _jump_point(x, y, completed, rotations, shifts, trap_below_x, trap):  # pragma: no cover - compiled
    """Change of coordinates into the next room after leaving through ``completed``'s exit."""
    if x < trap_below_x[completed]:
        return trap[0], trap[1]
    r = rotations[completed]
    # Subtracting the shift (not adding its negative) keeps Rooms' x' = r00 x + r01 y bit for bit (-0.0 - 0.0).
    return r[0, 0] * x + r[0, 1] * y - shifts[completed, 0], r[1, 0] * x + r[1, 1] * y - shifts[completed, 1]


@numba.njit(cache=True)
def _move(x, y, speed, heading, subtask, rectangles, obstacles, goals):  # pragma: no cover - compiled
    """One move: (x', y', reward without bonus, crashed)."""
    theta = heading * (math.pi / 2.0)
    nx = x + speed * math.cos(theta)
    ny = y + speed * math.sin(theta)
    crashed = not segment_in_free_space(x, y, nx, ny, rectangles, obstacles)
    return nx, ny, _step_reward(nx, ny, subtask, crashed, goals), crashed


@numba.njit(cache=True)
def _batch_reward(positions, crashed, subtask, bonus, goals, directions):  # pragma: no cover - compiled
    out = np.empty(positions.shape[0])
    for i in range(positions.shape[0]):
        x, y, s = positions[i, 0], positions[i, 1], subtask[i]
        out[i] = _step_reward(x, y, s, crashed[i], goals)
        if not crashed[i] and _completes(x, y, s, directions):
            out[i] += bonus
    return out


@numba.njit(cache=True)
def _batch_completes(positions, subtask, directions):  # pragma: no cover - compiled
    out = np.empty(positions.shape[0], dtype=np.bool_)
    for i in range(positions.shape[0]):
        out[i] = _completes(positions[i, 0], positions[i, 1], subtask[i], directions)
    return out


@numba.njit(cache=True)
def _batch_jump(positions, completed, rotations, shifts, trap_below_x, trap):  # pragma: no cover - compiled
    out = np.empty_like(positions)
    for i in range(positions.shape[0]):
        out[i, 0], out[i, 1] = _jump_point(
            positions[i, 0], positions[i, 1], completed[i], rotations, shifts, trap_below_x, trap
        )
    return out


class RoomLayout(NamedTuple):
    """A room of the Rooms family as arrays, which the compiled kernels read: the one place of its rules.

    Attributes:
        free_rectangles: ``(n, 4)`` closed rectangles ``x0, x1, y0, y1`` whose union is the free space.
        obstacles: ``(m, 4)`` axis-aligned segments ``x0, y0, x1, y1`` that no move may touch.
        goals: ``(S, G, 2)`` per subtask, the points whose nearest one the reward measures (a subtask
            with fewer goals repeats one).
        exit_directions: ``(S, 2)``: subtask ``s`` is complete where ``exit_directions[s] . p > 5``.
        jump_rotations: ``(S, 2, 2)`` and ``jump_shifts``: ``(S, 2)``: leaving through ``s`` maps ``p``
            to ``R_s p - shift_s``, ...
        trap_below_x: ``(S,)`` ... except that leaving ``s`` with ``x`` below ``trap_below_x[s]`` lands
            on ``trap`` (``-inf``: never).
        trap: ``(2,)`` the point such jumps land on.
    """

    free_rectangles: np.ndarray
    obstacles: np.ndarray
    goals: np.ndarray
    exit_directions: np.ndarray
    jump_rotations: np.ndarray
    jump_shifts: np.ndarray
    trap_below_x: np.ndarray
    trap: np.ndarray

    def segment_is_safe(self, x0: float, y0: float, x1: float, y1: float) -> bool:
        """Whether the straight move (x0, y0) -> (x1, y1) stays in free space and clear of the obstacles."""
        return bool(
            segment_in_free_space(float(x0), float(y0), float(x1), float(y1), self.free_rectangles, self.obstacles)
        )

    def point_is_free(self, x: float, y: float) -> bool:
        """Whether (x, y) lies in the free space (interior or a door passage) and off the obstacles."""
        return self.segment_is_safe(x, y, x, y)

    def move(self, x: float, y: float, speed: float, heading: float, subtask: int) -> tuple[float, float, float, bool]:
        """One move from (x, y) in ``subtask``: ``(x', y', reward without the completion bonus, crashed)``."""
        return _move(x, y, speed, heading, subtask, self.free_rectangles, self.obstacles, self.goals)

    def completes(self, x: float, y: float, subtask: int) -> bool:
        """Whether (x, y) lies in ``subtask``'s final set."""
        return bool(_completes(float(x), float(y), subtask, self.exit_directions))

    def jump_point(self, x: float, y: float, completed: int) -> tuple[float, float]:
        """Where (x, y) lands in the next room after leaving through ``completed``'s exit."""
        return _jump_point(
            float(x), float(y), completed, self.jump_rotations, self.jump_shifts, self.trap_below_x, self.trap
        )


ROOMS_LAYOUT = RoomLayout(
    free_rectangles=_FREE_RECTANGLES,
    obstacles=_OBSTACLES,
    goals=EXIT_CENTRES[:, None, :],
    exit_directions=EXIT_DIRECTIONS,
    jump_rotations=JUMP_ROTATIONS,
    jump_shifts=np.array([[0.0, ROOM_SHIFT]] * len(ROOM_SUBTASKS)),
    trap_below_x=np.full(len(ROOM_SUBTASKS), -math.inf),
    trap=np.zeros(2),
)


def _rows(observation: Any, *per_row: np.ndarray) -> tuple[np.ndarray, ...]:
    """Positions ``(N, 2)`` from observations, with per-row arguments broadcast to ``(N,)``."""
    positions = np.ascontiguousarray(np.asarray(observation, dtype=np.float64).reshape(-1, 2) * OBSERVATION_SCALE)
    n = len(positions)
    # Most calls (a replay batch) pass one value per row already: broadcasting them costs more than the loop.
    return (positions, *(_per_row(a, n) for a in per_row))


def _per_row(a: np.ndarray, n: int) -> np.ndarray:
    """``a`` as ``n`` contiguous values, one per row (a single value repeated)."""
    flat = a.reshape(-1)
    if flat.shape == (n,) and flat.flags.c_contiguous:
        return flat
    return np.ascontiguousarray(np.broadcast_to(flat, (n,)))


class RoomsSubtaskFunctions:
    """Batched per-subtask reward, completion test and jump of a Rooms-family room, on observations (position / 6).

    Picklable and stateless, so algorithms can hold it apart from the env (e.g. with subprocess envs).

    Args:
        completion_bonus: B, added on a completing step.
        layout: the room (default: Rooms').
    """

    def __init__(self, completion_bonus: float = COMPLETION_BONUS, layout: RoomLayout = ROOMS_LAYOUT) -> None:
        self.completion_bonus = float(completion_bonus)
        self.layout = layout

    def reward(self, observation, action, next_observation, crashed, subtask) -> np.ndarray:
        """The env's reward of each step in ``subtask`` (bonus and crash penalty included)."""
        positions, crashed, subtask = _rows(
            next_observation, np.asarray(crashed, dtype=np.bool_), np.asarray(subtask, dtype=np.int64)
        )
        layout = self.layout
        return _batch_reward(positions, crashed, subtask, self.completion_bonus, layout.goals, layout.exit_directions)

    def is_complete(self, observation, subtask) -> np.ndarray:
        """Whether each observation lies in ``F_subtask``."""
        positions, subtask = _rows(observation, np.asarray(subtask, dtype=np.int64))
        return _batch_completes(positions, subtask, self.layout.exit_directions)

    def jump(self, observation, completed_subtask, next_subtask) -> np.ndarray:
        """The observation after the jump out of ``completed_subtask`` (independent of ``next_subtask``)."""
        positions, completed = _rows(observation, np.asarray(completed_subtask, dtype=np.int64))
        layout = self.layout
        jumped = _batch_jump(
            positions, completed, layout.jump_rotations, layout.jump_shifts, layout.trap_below_x, layout.trap
        )
        return (jumped / OBSERVATION_SCALE).astype(np.float32)


_COLORS = {
    "wall": (70, 70, 70),
    "floor": (255, 255, 255),
    "obstacle": (200, 30, 30),
    "left": (60, 110, 220),
    "right": (235, 190, 30),
    "up": (150, 150, 150),
    "trap": (200, 30, 30),
    "start": (60, 170, 80),
    "path": (30, 30, 30),
    "robot": (220, 60, 20),
    "text": (255, 255, 255),
}


class RoomsEnv(MultiTaskEnv[np.ndarray]):
    """The paper's Rooms environment; see the module docstring for geometry, spaces and reward.

    Args:
        subtask_time_limit: steps per subtask before truncation (reference: 25).
        max_episode_steps: steps per episode before truncation (reference training cap: 150;
            ``None`` lifts it, e.g. for long evaluation tasks).
        initial_subtask: first subtask (name or index), or ``None`` for a uniformly random one.
        successors: optional ``(3, 3)`` boolean constraints on which subtask may follow which.
        adversary: who picks the next subtask (default uniform random).
        completion_bonus: B (reference: 25).
        gamma: discount (reference: 0.99).
        render_mode: ``"rgb_array"``, ``"human"`` or ``None``.
        render_size: frame width and height in pixels.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}
    # A move ends within one unit of the cell (|x|, |y| <= 7), at most sqrt(12^2 + 7^2) from an exit
    # centre; the reward is 0 at the centre itself, and a crash costs CRASH_PENALTY more.
    reward_bounds = (-math.hypot(HALF_CELL + 1.0 + 5.0, HALF_CELL + 1.0) / REWARD_SCALE - CRASH_PENALTY, 0.0)
    # The room's rules (free space, obstacles, goals, final sets, jumps); a Rooms-family env sets its own.
    layout: RoomLayout = ROOMS_LAYOUT

    def __init__(
        self,
        *,
        subtask_time_limit: int | None = 25,
        max_episode_steps: int | None = 150,
        initial_subtask: int | str | None = None,
        successors: np.ndarray | Sequence[Sequence[bool]] | None = None,
        adversary: Adversary | None = None,
        completion_bonus: float = COMPLETION_BONUS,
        gamma: float = 0.99,
        render_mode: str | None = None,
        render_size: int = 360,
    ) -> None:
        bound = (HALF_CELL + 1.0) / OBSERVATION_SCALE
        super().__init__(
            observation_space=spaces.Box(-bound, bound, shape=(2,), dtype=np.float32),
            action_space=spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32),
            subtasks=ROOM_SUBTASKS,
            completion_bonus=completion_bonus,
            gamma=gamma,
            subtask_time_limit=subtask_time_limit,
            max_episode_steps=max_episode_steps,
            initial_subtask=initial_subtask,
            successors=successors,
            adversary=adversary,
            render_mode=render_mode,
        )
        self._subtask_functions = RoomsSubtaskFunctions(self.completion_bonus, self.layout)
        self.render_size = int(render_size)

    @property
    def subtask_functions(self) -> RoomsSubtaskFunctions:
        """Batched per-subtask reward, completion and jump (the dynamics ignore the subtask)."""
        return self._subtask_functions

    # ------------------------------------------------------------------ hooks
    def _sample_initial_state(self, subtask: int) -> np.ndarray:
        return np.array([self.np_random.uniform(0.0, HALF_DOOR), -HALF_ROOM])

    def sample_naive_initial_state(self, subtask: int) -> np.ndarray:
        """The NAIVE baseline's hand-chosen start distribution: the whole bottom door."""
        return np.array([self.np_random.uniform(-HALF_DOOR, HALF_DOOR), self.np_random.uniform(-5.0, -HALF_ROOM)])

    def _check_initial_state(self, state: Any, subtask: int) -> np.ndarray:
        try:
            position = real_array(state)
        except (TypeError, ValueError) as error:
            raise ValueError(f"initial_state must be a position (x, y), got {state!r}") from error
        if position.shape != (2,):
            raise ValueError(f"initial_state must be a position (x, y) of shape (2,), got shape {position.shape}")
        if not np.isfinite(position).all():
            raise ValueError(f"initial_state must be finite, got {tuple(position)}")
        x, y = float(position[0]), float(position[1])
        if not self._can_start_at(x, y):
            raise ValueError(f"initial_state {tuple(position)} lies inside a wall, on an obstacle or outside the cell")
        if self.layout.completes(x, y, subtask):
            raise ValueError(f"initial_state {tuple(position)} already completes subtask {self.subtasks[subtask]!r}")
        return position.copy()

    def _can_start_at(self, x: float, y: float) -> bool:
        """Whether a subtask may start at (x, y): on Rooms, every state a jump reaches is free space."""
        return self.layout.point_is_free(x, y)

    def completing_moves(self, subtask: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per goal of ``subtask``, from half a unit inside its exit, one unit straight out (the layout's data)."""
        subtask = parse_subtask(subtask, self.subtasks)
        dx, dy = self.layout.exit_directions[subtask]
        # Heading a[1] * pi / 2 reaches only the half-plane x >= 0: leave leftwards in reverse.
        speed = 1.0 if dx >= 0.0 else -1.0
        heading = math.atan2(speed * dy, speed * dx) / (math.pi / 2.0)
        action = np.array([speed, heading], dtype=np.float32)
        goals = np.unique(self.layout.goals[subtask], axis=0)
        return [(goal - 0.5 * np.array([dx, dy]), action) for goal in goals]

    def _transition(self, state: np.ndarray, action: np.ndarray, subtask: int):
        nx, ny, reward, crashed = self.layout.move(
            float(state[0]), float(state[1]), float(action[0]), float(action[1]), subtask
        )
        return np.array([nx, ny]), reward, crashed

    def _is_complete(self, state: np.ndarray, subtask: int) -> bool:
        return self.layout.completes(state[0], state[1], subtask)

    def _jump(self, state: np.ndarray, completed: int, next_subtask: int) -> np.ndarray:
        return np.array(self.layout.jump_point(state[0], state[1], completed))

    def _jump_candidates(self, state: np.ndarray, completed: int) -> list[np.ndarray]:
        jumped = self._jump(state, completed, 0)
        return [jumped] * self.num_subtasks

    def _observe(self, state: np.ndarray, subtask: int) -> np.ndarray:
        return (state / OBSERVATION_SCALE).astype(np.float32)

    # ------------------------------------------------------------------ rendering
    def _trace_point(self, state: np.ndarray) -> tuple[float, float]:
        return float(state[0]), float(state[1])

    def _draw(self) -> np.ndarray:
        margin = 0.5
        canvas = Canvas(
            (-HALF_CELL - margin, HALF_CELL + margin, -HALF_CELL - margin, HALF_CELL + margin),
            size=self.render_size,
            background=_COLORS["wall"],
        )
        for x0, x1, y0, y1 in self.layout.free_rectangles:
            canvas.fill_rect(x0, y0, x1, y1, _COLORS["floor"])
        self._draw_regions(canvas)
        width = max(2.0, self.render_size / 120)
        for x0, y0, x1, y1 in self.layout.obstacles:
            canvas.lines(np.array([[x0, y0]]), np.array([[x1, y1]]), _COLORS["obstacle"], width)
        if self.state is not None:
            current = self.subtasks[self.current_subtask]
            canvas.fill_rect(-HALF_CELL - margin, HALF_CELL, -HALF_CELL, HALF_CELL + margin, _COLORS[current])
            # The subtask being played and how many the episode has completed, beside its colour.
            label = f"{current}, {self.subtasks_completed} completed"
            text_size = max(9, self.render_size // 30)
            canvas.text((-HALF_CELL + 0.1, HALF_CELL + margin - 0.06), label, _COLORS["text"], text_size)
            canvas.polyline(self.trace, _COLORS["path"], max(1.0, width / 2))
            canvas.circle(self.state, 0.2, _COLORS["robot"])
        return canvas.image

    def _draw_regions(self, canvas: Canvas) -> None:
        """Paint the exit regions (where each subtask completes) and the start line onto the floor."""
        canvas.fill_rect(-HALF_CELL, -HALF_DOOR, -COMPLETION_DEPTH, HALF_DOOR, _COLORS["left"])
        canvas.fill_rect(COMPLETION_DEPTH, -HALF_DOOR, HALF_CELL, HALF_DOOR, _COLORS["right"])
        canvas.fill_rect(-HALF_DOOR, COMPLETION_DEPTH, HALF_DOOR, HALF_CELL, _COLORS["up"])
        canvas.fill_rect(0.0, -HALF_ROOM - 0.15, HALF_DOOR, -HALF_ROOM + 0.15, _COLORS["start"])
