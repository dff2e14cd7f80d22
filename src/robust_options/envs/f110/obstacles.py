"""Obstacle modes: F1/10th subtasks made of static walls, a randomly placed obstacle and unsafe regions.

The authors' later F1/10th benchmarks (keyshor/rosac, ``hybrid_gym/envs/f110_rooms/``,
``f110_blocked/``, ``f110_turn/``) all build their subtasks from one class,
``F110ObstacleMode`` (``hybrid_gym/envs/f110/obstacle_mode.py``): the car of
:mod:`robust_options.envs.f110.dynamics` among fixed walls and an obstacle polygon whose position is
drawn anew at every entry into the subtask, with extra regions where ending a step is a crash, a goal
point for the reward and a goal region that completes the subtask. Here one :class:`ObstacleMode`
describes one such subtask's geometry as data, and :class:`F110ObstacleEnv` is the multi-task env of
any tuple of them (:mod:`robust_options.envs.f110.rooms`, ``RobustF110Rooms-v0``;
:mod:`robust_options.envs.f110.blocked`, ``RobustF110Blocked-v0``; :mod:`robust_options.envs.f110.turn`,
``RobustF110Turn-v0``; :mod:`robust_options.envs.f110.obstacle_testing`, ``RobustF110ObstacleTesting-v0``,
whose earlier modes add a motor, a reward and a centre line of their own).

State of :class:`F110ObstacleEnv`: ``(x, y, speed, heading, obstacle_x, obstacle_y, start_heading)``:
the car's pose and speed in the subtask's frame, the obstacle's centre, and the heading the car had
when the subtask began (the observation reports the turn since then, as the authors'
``observe_heading=True``, unless ``observe_heading=False``). A mode without an obstacle still draws
its centre (the authors' modes always do), so that seeded draws follow theirs.

Rules, per step in subtask ``sigma`` (those of :mod:`robust_options.envs.f110.env`, the reward's goal
point and the walls being the subtask's):

* crash: the car within 0.1 m of a wall or of the obstacle's edges at any moment of the step (exact
  along the arc, :func:`~robust_options.envs.f110.dynamics.step_car`), or the step ending inside one
  of the subtask's unsafe regions; the reward is then ``-100`` and the episode terminates;
* otherwise ``-3 + 10 (|g - p|_1 - |g - p'|_1)`` with ``g`` the goal point;
* completion: the end of a safe step inside the goal region (half-planes ``a x + b y <= c``);
* jump into ``sigma'``: the pose is carried rigidly from the goal transition pose of ``sigma`` (its
  goal pose unless overridden) onto the start transition pose of ``sigma'`` (its start pose unless
  overridden; :func:`~robust_options.envs.f110.env.carry_pose`), the speed kept, the obstacle of
  ``sigma'`` drawn anew, and ``start_heading`` becomes the new heading.

Options of the authors' modes that the envs here use: jump poses other than the start and goal poses
(their ``override_start_transition_pos`` and ``override_goal_transition_pos``, used by
``f110_blocked``: :attr:`ObstacleMode.start_transition`, :attr:`ObstacleMode.goal_transition`), and
an observation without the turn (their ``observe_heading=False``, as in ``f110_turn``:
``F110ObstacleEnv(observe_heading=False)``).

Not modelled (no env here needs them): the authors' previous-LiDAR observations
(``observe_previous_lidar``, ``observe_previous_lidar_avg``: ``f110_blocked`` asks for the average,
but their mode's constructor sets both flags from ``observe_previous_lidar``, which it is not given,
so none of their envs observes either), side-slip (``use_beta``) and a mode one-hot in the observation.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from robust_options._validation import probability, real_array
from robust_options.envs.core import Adversary, parse_subtask
from robust_options.envs.f110.dynamics import CRASH_DISTANCE, MAX_SPEED, wall_distance
from robust_options.envs.f110.env import (
    _COLORS,
    APPROACH_SPEED,
    COMPLETION_BONUS,
    LidarCarEnv,
    _drive,
    _wrap_angle,
    carry_pose,
)
from robust_options.envs.f110.lidar import NUM_BEAMS
from robust_options.envs.f110.segments import in_region
from robust_options.envs.rendering import Canvas

__all__ = ["F110ObstacleEnv", "ObstacleMode", "jump_state"]

Pose = tuple[float, float, float]

_OBSTACLE_COLORS = {**_COLORS, "unsafe": (235, 160, 160), "obstacle": (70, 70, 160)}


def _points(value: Any, name: str, minimum: int) -> np.ndarray:
    """``value`` as a read-only ``(P, 2)`` float64 array of at least ``minimum`` finite points."""
    try:
        array = real_array(value)
    except TypeError as error:
        raise TypeError(f"{name} must be an array of (x, y) points, got {value!r}") from error
    if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] < minimum:
        raise ValueError(f"{name} must have shape (P, 2) with P >= {minimum}, got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite")
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array


def _half_planes(value: Any, name: str) -> np.ndarray:
    """``value`` as a read-only ``(H, 3)`` float64 array of half-planes ``a x + b y <= c`` (H >= 1)."""
    try:
        array = real_array(value)
    except TypeError as error:
        raise TypeError(f"{name} must be an array of half-planes (a, b, c), got {value!r}") from error
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] < 1:
        raise ValueError(
            f"{name} must have shape (H, 3) with H >= 1 (rows a, b, c of a x + b y <= c), got {array.shape}"
        )
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite")
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array


def _floats(value: Any, name: str, size: int) -> tuple[float, ...]:
    try:
        array = real_array(value)
    except TypeError as error:
        raise TypeError(f"{name} must be {size} numbers, got {value!r}") from error
    if array.shape != (size,) or not np.isfinite(array).all():
        raise ValueError(f"{name} must be {size} finite numbers, got {value!r}")
    return tuple(float(v) for v in array)


def _edges(polylines: Sequence[np.ndarray], closed: bool) -> np.ndarray:
    """The line segments ``(x0, y0, x1, y1)`` of polylines (closed: with the edge back to the first vertex)."""
    rows = [np.hstack([p, np.roll(p, -1, axis=0)]) if closed else np.hstack([p[:-1], p[1:]]) for p in polylines]
    return np.ascontiguousarray(np.concatenate(rows) if rows else np.zeros((0, 4)), dtype=np.float64)


def _inside(vertices: np.ndarray, x: float, y: float) -> bool:
    """Whether ``(x, y)`` lies inside the polygon (even-odd rule; the boundary counts as outside)."""
    inside = False
    points = vertices.tolist()
    for (xa, ya), (xb, yb) in zip(points, points[1:] + points[:1]):
        if (ya > y) != (yb > y) and x < xa + (y - ya) * (xb - xa) / (yb - ya):
            inside = not inside
    return inside


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """The convex hull of ``points`` ``(P, 2)``, counter-clockwise (Andrew's monotone chain)."""
    ordered = sorted(set(map(tuple, points.tolist())))

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    upper: list[tuple[float, float]] = []
    for point in ordered:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], point) <= 0:
            lower.pop()
        lower.append(point)
    for point in reversed(ordered):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], point) <= 0:
            upper.pop()
        upper.append(point)
    return np.array(lower[:-1] + upper[:-1])


@dataclass(frozen=True, eq=False)
class ObstacleMode:
    """One subtask's geometry: walls, an obstacle drawn at every entry, unsafe regions, goal, starts.

    The fields of the authors' ``F110ObstacleMode`` that its rules read (keyshor/rosac,
    ``hybrid_gym/envs/f110/obstacle_mode.py``), in the subtask's own frame (metres, radians,
    heading 0 = +x). Arrays are copied, checked and made read-only.

    Attributes:
        name: the subtask name.
        walls: the static walls, open polylines ``(P, 2)`` (a closed wall repeats its first vertex).
        obstacle: the obstacle's closed polygons ``(V, 2)``, vertices relative to its centre
            (empty: no obstacle).
        obstacle_box: ``(x_low, x_high, y_low, y_high)``: the centre is drawn uniformly in it, x first.
        start: the nominal start pose ``(x, y, heading)``; a jump into the subtask lands relative to it
            unless ``start_transition`` says otherwise.
        start_noise: half-widths ``(x, y, heading)`` of the uniform noise about ``start``.
        start_speed: ``(centre, half-width)`` of the uniform start speed.
        goal: the goal pose ``(x, y, heading)``: its point is the reward's L1 target, and the pose the
            jump out of the subtask is carried from unless ``goal_transition`` says otherwise.
        goal_region: ``(H, 3)`` half-planes ``a x + b y <= c`` whose intersection completes the subtask.
        unsafe_regions: half-plane regions ``(H, 3)`` where ending a step is a crash.
        interior: the drivable area's polygon ``(V, 2)``, for checking given start states and drawing.
        view: ``(x_min, x_max, y_min, y_max)`` of the rendered window.
        naive_start_region: ``(x_low, x_high, y_low, y_high, heading_low, heading_high)``: the
            authors' ``override_start_region`` of their per-mode ``reset``, which NAIVE trains from
            (``None``: the nominal start distribution).
        naive_start_probability: how often that region is used instead of the nominal start.
        start_transition: the pose a jump *into* the subtask lands relative to (the authors'
            ``override_start_transition_pos``; ``None``: ``start``).
        goal_transition: the pose a jump *out of* the subtask is carried from (the authors'
            ``override_goal_transition_pos``; ``None``: ``goal``).
    """

    name: str
    walls: tuple[np.ndarray, ...]
    obstacle: tuple[np.ndarray, ...]
    obstacle_box: tuple[float, float, float, float]
    start: Pose
    start_noise: tuple[float, float, float]
    start_speed: tuple[float, float]
    goal: Pose
    goal_region: np.ndarray
    unsafe_regions: tuple[np.ndarray, ...]
    interior: np.ndarray
    view: tuple[float, float, float, float]
    naive_start_region: tuple[float, float, float, float, float, float] | None = None
    naive_start_probability: float = 0.9
    start_transition: Pose | None = None
    goal_transition: Pose | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a string, got {type(self.name).__name__}")
        if not self.name:
            raise ValueError("name must be a non-empty string")
        set_ = functools.partial(object.__setattr__, self)
        set_("walls", tuple(_points(p, f"walls[{i}]", 2) for i, p in enumerate(self.walls)))
        if not self.walls:
            raise ValueError("walls must hold at least one polyline")
        set_("obstacle", tuple(_points(p, f"obstacle[{i}]", 3) for i, p in enumerate(self.obstacle)))
        box = _floats(self.obstacle_box, "obstacle_box", 4)
        if not (box[0] <= box[1] and box[2] <= box[3]):
            raise ValueError(f"obstacle_box must be (x_low, x_high, y_low, y_high) with low <= high, got {box}")
        set_("obstacle_box", box)
        set_("start", _floats(self.start, "start", 3))
        noise = _floats(self.start_noise, "start_noise", 3)
        if min(noise) < 0.0:
            raise ValueError(f"start_noise must be half-widths >= 0, got {noise}")
        set_("start_noise", noise)
        speed = _floats(self.start_speed, "start_speed", 2)
        if not (speed[1] >= 0.0 and 0.0 <= speed[0] - speed[1] and speed[0] + speed[1] <= MAX_SPEED):
            raise ValueError(f"start_speed must be (centre, half-width) within [0, {MAX_SPEED:g}] m/s, got {speed}")
        set_("start_speed", speed)
        set_("goal", _floats(self.goal, "goal", 3))
        set_("goal_region", _half_planes(self.goal_region, "goal_region"))
        set_(
            "unsafe_regions",
            tuple(_half_planes(r, f"unsafe_regions[{i}]") for i, r in enumerate(self.unsafe_regions)),
        )
        set_("interior", _points(self.interior, "interior", 3))
        view = _floats(self.view, "view", 4)
        if not (view[0] < view[1] and view[2] < view[3]):
            raise ValueError(f"view must be (x_min, x_max, y_min, y_max) with min < max, got {view}")
        set_("view", view)
        if self.naive_start_region is not None:
            region = _floats(self.naive_start_region, "naive_start_region", 6)
            if not (region[0] <= region[1] and region[2] <= region[3] and region[4] <= region[5]):
                raise ValueError(f"naive_start_region must have low <= high in each pair, got {region}")
            set_("naive_start_region", region)
        set_("naive_start_probability", probability(self.naive_start_probability, "naive_start_probability"))
        # Resolved here, so that the jump reads one pose either way (the authors' start_trans_*, goal_trans_*).
        for field, nominal in (("start_transition", self.start), ("goal_transition", self.goal)):
            value = getattr(self, field)
            set_(field, nominal if value is None else _floats(value, field, 3))

    # ------------------------------------------------------------------ packed arrays for the kernels
    @functools.cached_property
    def wall_segments(self) -> np.ndarray:
        """The static walls as ``(M, 4)`` line segments ``(x0, y0, x1, y1)``."""
        return _edges(self.walls, closed=False)

    @functools.cached_property
    def obstacle_segments(self) -> np.ndarray:
        """The obstacle's edges ``(N, 4)`` about its centre."""
        return _edges(self.obstacle, closed=True)

    @functools.cached_property
    def packed_unsafe_regions(self) -> np.ndarray:
        """The unsafe regions as one ``(R, H, 3)`` array; rows ``(0, 0, 0)`` (``0 <= 0``) pad the shorter ones."""
        rows = max((len(r) for r in self.unsafe_regions), default=1)
        packed = np.zeros((len(self.unsafe_regions), rows, 3))
        for i, region in enumerate(self.unsafe_regions):
            packed[i, : len(region)] = region
        return packed

    @functools.cached_property
    def obstacle_sweep(self) -> np.ndarray | None:
        """The convex hull of every obstacle placement (polygon ``(V, 2)``), or ``None`` without an obstacle."""
        if not self.obstacle:
            return None
        x_low, x_high, y_low, y_high = self.obstacle_box
        corners = np.array([[x_low, y_low], [x_high, y_low], [x_high, y_high], [x_low, y_high]])
        vertices = np.concatenate(self.obstacle)
        return _convex_hull((vertices[None, :, :] + corners[:, None, :]).reshape(-1, 2))

    def segments(self, obstacle_x: float, obstacle_y: float) -> np.ndarray:
        """Every line the car can hit and the LiDAR sees: the walls, then the obstacle's edges at its centre."""
        shift = np.array([obstacle_x, obstacle_y, obstacle_x, obstacle_y])
        return np.ascontiguousarray(np.concatenate([self.wall_segments, self.obstacle_segments + shift]))

    # ------------------------------------------------------------------ regions
    def is_complete(self, x: float, y: float) -> bool:
        """Whether the position lies in the goal region."""
        return bool(in_region(float(x), float(y), self.goal_region))

    def is_unsafe(self, x: float, y: float) -> bool:
        """Whether the position lies in one of the unsafe regions."""
        return any(bool(in_region(float(x), float(y), region)) for region in self.unsafe_regions)

    def contains_interior(self, x: float, y: float) -> bool:
        """Whether the position lies inside the drivable area (its boundary counts as outside)."""
        return _inside(self.interior, float(x), float(y))

    def in_obstacle(self, x: float, y: float, obstacle_x: float, obstacle_y: float) -> bool:
        """Whether the position lies inside the obstacle placed at ``(obstacle_x, obstacle_y)``."""
        return any(_inside(p + np.array([obstacle_x, obstacle_y]), float(x), float(y)) for p in self.obstacle)

    # ------------------------------------------------------------------ random draws (the authors' order)
    def draw_obstacle(self, rng: np.random.Generator) -> tuple[float, float]:
        """A centre for the obstacle, uniform in ``obstacle_box``, x first (the authors' ``random_obstacle_pos``)."""
        x_low, x_high, y_low, y_high = self.obstacle_box
        return float(rng.uniform(x_low, x_high)), float(rng.uniform(y_low, y_high))

    def sample_start(self, rng: np.random.Generator) -> np.ndarray:
        """A start state: the obstacle, then ``x, y, speed, heading`` about the nominal start (``end_to_end_reset``)."""
        obstacle_x, obstacle_y = self.draw_obstacle(rng)
        (sx, sy, sh), (nx, ny, nh) = self.start, self.start_noise
        return self._state(rng, (sx - nx, sx + nx, sy - ny, sy + ny, sh - nh, sh + nh), obstacle_x, obstacle_y)

    def sample_naive_start(self, rng: np.random.Generator) -> np.ndarray:
        """A start state of the authors' per-mode ``reset``: ``naive_start_region`` (at its probability) or nominal."""
        obstacle_x, obstacle_y = self.draw_obstacle(rng)
        (sx, sy, sh), (nx, ny, nh) = self.start, self.start_noise
        bounds = (sx - nx, sx + nx, sy - ny, sy + ny, sh - nh, sh + nh)
        if self.naive_start_region is not None and rng.random() < self.naive_start_probability:
            bounds = self.naive_start_region
        return self._state(rng, bounds, obstacle_x, obstacle_y)

    def _state(self, rng: np.random.Generator, bounds: Sequence[float], obstacle_x: float, obstacle_y: float):
        x_low, x_high, y_low, y_high, heading_low, heading_high = bounds
        x = rng.uniform(x_low, x_high)
        y = rng.uniform(y_low, y_high)
        speed = rng.uniform(self.start_speed[0] - self.start_speed[1], self.start_speed[0] + self.start_speed[1])
        heading = rng.uniform(heading_low, heading_high)
        heading = float(_wrap_angle(heading))
        return np.array([x, y, speed, heading, obstacle_x, obstacle_y, heading])


def jump_state(state: np.ndarray, source: ObstacleMode, target: ObstacleMode, rng: np.random.Generator) -> np.ndarray:
    """The state after the jump from a final state of ``source`` into ``target``.

    The pose is carried rigidly from ``source.goal_transition`` onto ``target.start_transition`` (the
    goal and start poses unless a mode overrides them), the speed is kept, the target's obstacle is
    drawn from ``rng`` and the turn observed from then on starts at zero.
    """
    goal, start = source.goal_transition, target.start_transition
    assert goal is not None and start is not None  # __post_init__ resolved them
    x, y, heading = carry_pose(float(state[0]), float(state[1]), float(state[3]), goal, start)
    obstacle_x, obstacle_y = target.draw_obstacle(rng)
    return np.array([x, y, float(state[2]), heading, obstacle_x, obstacle_y, heading])


class F110ObstacleEnv(LidarCarEnv):
    """The F1/10th car over subtasks given as :class:`ObstacleMode` s; see the module docstring.

    Args:
        modes: one :class:`ObstacleMode` per subtask, in index order (the subtask names are theirs).
        subtask_time_limit: steps per subtask before truncation.
        max_episode_steps: steps per episode before truncation (``None`` lifts it).
        initial_subtask: first subtask (name or index), or ``None`` for a uniformly random one.
        successors: optional ``(K, K)`` boolean constraints on which subtask may follow which.
        adversary: who picks the next subtask (default uniform random).
        num_beams: LiDAR beams spread over -115 .. +115 deg.
        range_noise: standard deviation (metres) of Gaussian noise on every range.
        action: ``"throttle_steering"`` (2-D, the authors' obstacle modes default to it) or
            ``"steering"`` (1-D, constant throttle u = 16).
        observe_heading: whether the observation ends with the turn since the subtask began (the
            authors' ``observe_heading``); ``False``: the LiDAR ranges alone.
        completion_bonus: B.
        gamma: discount.
        render_mode: ``"rgb_array"``, ``"human"`` or ``None``.
        render_size: frame width in pixels.
        render_beams: at most this many LiDAR rays are drawn (evenly picked).
    """

    #: The fastest speed the car reaches (m/s): the bound on given start states' speeds.
    max_speed: float = MAX_SPEED

    def __init__(
        self,
        modes: Sequence[ObstacleMode],
        *,
        subtask_time_limit: int | None = 50,
        max_episode_steps: int | None = 500,
        initial_subtask: int | str | None = None,
        successors: np.ndarray | Sequence[Sequence[bool]] | None = None,
        adversary: Adversary | None = None,
        num_beams: int = NUM_BEAMS,
        range_noise: float = 0.0,
        action: str = "throttle_steering",
        observe_heading: bool = True,
        completion_bonus: float = COMPLETION_BONUS,
        gamma: float = 0.99,
        render_mode: str | None = None,
        render_size: int = 400,
        render_beams: int = 60,
    ) -> None:
        if isinstance(modes, ObstacleMode) or not isinstance(modes, Sequence):
            raise TypeError(f"modes must be a sequence of ObstacleMode, got {type(modes).__name__}")
        if not modes or not all(isinstance(m, ObstacleMode) for m in modes):
            raise TypeError("modes must hold at least one ObstacleMode, and only ObstacleModes")
        if not isinstance(observe_heading, (bool, np.bool_)):
            raise TypeError(f"observe_heading must be a bool, got {type(observe_heading).__name__}")
        # Read by _observation_space, which the base class's constructor calls.
        self.observe_heading = bool(observe_heading)
        super().__init__(
            subtasks=[m.name for m in modes],
            subtask_time_limit=subtask_time_limit,
            max_episode_steps=max_episode_steps,
            initial_subtask=initial_subtask,
            successors=successors,
            adversary=adversary,
            num_beams=num_beams,
            range_noise=range_noise,
            action=action,
            completion_bonus=completion_bonus,
            gamma=gamma,
            render_mode=render_mode,
            render_size=render_size,
            render_beams=render_beams,
        )
        self.modes: tuple[ObstacleMode, ...] = tuple(modes)
        # Per subtask, the wall array of the last obstacle placement asked for: a step, its scan and
        # the candidates' scans reuse it instead of rebuilding it.
        self._walls_cache: list[tuple[tuple[float, float], np.ndarray] | None] = [None] * len(self.modes)

    def _observation_space(self, lidar: spaces.Box) -> spaces.Box:
        if not self.observe_heading:
            return lidar
        # The LiDAR, then the turn since the subtask began, wrapped into [-pi, pi).
        low = np.append(lidar.low, np.float32(-math.pi))
        high = np.append(lidar.high, np.float32(math.pi))
        return spaces.Box(low, high, dtype=np.float32)

    # ------------------------------------------------------------------ public helpers
    def walls(self, subtask: int | str, obstacle_x: float, obstacle_y: float) -> np.ndarray:
        """The ``(M, 4)`` segments of ``subtask``'s walls and its obstacle at ``(obstacle_x, obstacle_y)``."""
        return self._walls(parse_subtask(subtask, self.subtasks), obstacle_x, obstacle_y)

    def _walls(self, index: int, obstacle_x: float, obstacle_y: float) -> np.ndarray:
        mode = self.modes[index]
        if not mode.obstacle:  # the drawn centre moves nothing
            return mode.wall_segments
        key = (float(obstacle_x), float(obstacle_y))
        cached = self._walls_cache[index]
        if cached is None or cached[0] != key:
            cached = (key, mode.segments(*key))
            self._walls_cache[index] = cached
        return cached[1]

    def scan(self, state: Sequence[float] | np.ndarray, subtask: int | str) -> np.ndarray:
        """The noise-free LiDAR ranges (float32) of a 7-value state in ``subtask``."""
        values = np.asarray(state, dtype=np.float64)
        if values.shape != (7,):
            raise ValueError(f"state must be the 7 values of F110ObstacleEnv.state, got shape {values.shape}")
        walls = self._walls(parse_subtask(subtask, self.subtasks), values[4], values[5])
        return self._lidar(float(values[0]), float(values[1]), float(values[3]), walls)

    def sample_naive_initial_state(self, subtask: int) -> np.ndarray:
        """The NAIVE baseline's start distribution: the authors' per-mode ``reset`` (its start region 9 times in 10)."""
        return self.modes[subtask].sample_naive_start(self.np_random)

    def completing_moves(self, subtask: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """From just short of the goal region, towards the goal pose, straight on, the obstacle in its box's centre."""
        index = parse_subtask(subtask, self.subtasks)
        mode = self.modes[index]
        x, y, heading, action = self._approach(mode.goal, mode.is_complete)
        x_low, x_high, y_low, y_high = mode.obstacle_box
        obstacle = (0.5 * (x_low + x_high), 0.5 * (y_low + y_high))
        return [(np.array([x, y, APPROACH_SPEED, heading, *obstacle, heading]), action)]

    # ------------------------------------------------------------------ hooks
    def _sample_initial_state(self, subtask: int) -> np.ndarray:
        return self.modes[subtask].sample_start(self.np_random)

    def _check_initial_state(self, state: Any, subtask: int) -> np.ndarray:
        mode = self.modes[subtask]
        name = mode.name
        form = "(x, y, speed, heading[, obstacle_x, obstacle_y[, start_heading]])"
        try:
            values = real_array(state)
        except (TypeError, ValueError) as error:
            raise ValueError(f"initial_state must be {form}, got {state!r}") from error
        if values.shape not in ((4,), (6,), (7,)):
            raise ValueError(f"initial_state must be {form}: 4, 6 or 7 values, got shape {values.shape}")
        if not np.isfinite(values).all():
            raise ValueError(f"initial_state must be finite, got {tuple(values.tolist())}")
        x, y, speed, heading = (float(v) for v in values[:4])
        if not 0.0 <= speed <= self.max_speed:
            raise ValueError(f"initial_state speed must lie in [0, {self.max_speed:g}] m/s, got {speed}")
        if not mode.contains_interior(x, y):
            raise ValueError(f"initial_state position ({x}, {y}) lies outside the drivable area of subtask {name!r}")
        distance = float(wall_distance(x, y, mode.wall_segments))
        if distance <= CRASH_DISTANCE:
            raise ValueError(
                f"initial_state position ({x}, {y}) lies within {CRASH_DISTANCE} m of a wall of subtask {name!r} "
                f"(distance {distance:.4g} m): that is a crash"
            )
        if mode.is_unsafe(x, y):
            raise ValueError(f"initial_state position ({x}, {y}) lies in an unsafe region of subtask {name!r}")
        if mode.is_complete(x, y):
            raise ValueError(f"initial_state position ({x}, {y}) already completes subtask {name!r}")
        if values.shape == (4,):
            # The obstacle will be drawn: the car must be clear of every placement (of their hull).
            sweep = mode.obstacle_sweep
            if sweep is not None and (
                _inside(sweep, x, y) or float(wall_distance(x, y, _edges((sweep,), closed=True))) <= CRASH_DISTANCE
            ):
                raise ValueError(
                    f"initial_state position ({x}, {y}) lies within {CRASH_DISTANCE} m of where subtask {name!r}'s "
                    f"obstacle may be drawn (its centre in {mode.obstacle_box}): give the obstacle's centre too "
                    "(x, y, speed, heading, obstacle_x, obstacle_y)"
                )
            obstacle_x, obstacle_y = mode.draw_obstacle(self.np_random)
        else:
            obstacle_x, obstacle_y = float(values[4]), float(values[5])
            x_low, x_high, y_low, y_high = mode.obstacle_box
            if not (x_low <= obstacle_x <= x_high and y_low <= obstacle_y <= y_high):
                raise ValueError(
                    f"initial_state obstacle centre ({obstacle_x}, {obstacle_y}) lies outside subtask {name!r}'s "
                    f"obstacle box (x in [{x_low}, {x_high}], y in [{y_low}, {y_high}])"
                )
            if mode.in_obstacle(x, y, obstacle_x, obstacle_y):
                raise ValueError(f"initial_state position ({x}, {y}) lies inside the obstacle")
            if mode.obstacle:
                shift = np.array([obstacle_x, obstacle_y, obstacle_x, obstacle_y])
                clearance = float(wall_distance(x, y, mode.obstacle_segments + shift))
                if clearance <= CRASH_DISTANCE:
                    raise ValueError(
                        f"initial_state position ({x}, {y}) lies within {CRASH_DISTANCE} m of the obstacle "
                        f"(distance {clearance:.4g} m): that is a crash"
                    )
        start_heading = heading if values.shape != (7,) else float(values[6])
        return np.array(
            [x, y, speed, float(_wrap_angle(heading)), obstacle_x, obstacle_y, float(_wrap_angle(start_heading))]
        )

    def _transition(self, state: np.ndarray, action: np.ndarray, subtask: int):
        # Python floats: indexing the array once per value would cost more than the kernel's dispatch.
        x, y, speed, heading, obstacle_x, obstacle_y, start_heading = state.tolist()
        steering, throttle = self._controls(action)
        mode = self.modes[subtask]
        walls = self._walls(subtask, obstacle_x, obstacle_y)
        gx, gy, _ = mode.goal
        x, y, speed, heading, reward, crashed = _drive(
            x, y, speed, heading, steering, throttle, walls, mode.packed_unsafe_regions, gx, gy
        )
        return np.array([x, y, speed, heading, obstacle_x, obstacle_y, start_heading]), reward, crashed

    def _is_complete(self, state: np.ndarray, subtask: int) -> bool:
        return bool(in_region(float(state[0]), float(state[1]), self.modes[subtask].goal_region))

    def _jump(self, state: np.ndarray, completed: int, next_subtask: int) -> np.ndarray:
        # Called once per candidate (core's _jump_candidates), each drawing its own obstacle.
        return jump_state(state, self.modes[completed], self.modes[next_subtask], self.np_random)

    def _observe(self, state: np.ndarray, subtask: int) -> np.ndarray:
        x, y, _, heading, obstacle_x, obstacle_y, start_heading = state.tolist()
        walls = self._walls(subtask, obstacle_x, obstacle_y)
        if not self.observe_heading:
            return self._noisy_lidar(x, y, heading, walls)
        out = np.empty(self.num_beams + 1, dtype=np.float32)
        self._noisy_lidar(x, y, heading, walls, out[:-1])
        out[-1] = (heading - start_heading + math.pi) % (2.0 * math.pi) - math.pi  # the turn, in [-pi, pi)
        return out

    # ------------------------------------------------------------------ rendering
    def _draw_mode(self, canvas: Canvas, mode: ObstacleMode) -> None:
        """Draw the subtask's floor, unsafe regions, goal region, start and walls."""
        colors = _OBSTACLE_COLORS
        canvas.fill_polygon(mode.interior, colors["floor"])
        # The regions are half-plane sets, unbounded: drawn within the drivable area's bounding box.
        (x_min, y_min), (x_max, y_max) = mode.interior.min(axis=0), mode.interior.max(axis=0)
        box = np.array([[x_min, y_min], [x_max, y_min], [x_max, y_max], [x_min, y_max]])
        for region, color in [(r, colors["unsafe"]) for r in mode.unsafe_regions] + [
            (mode.goal_region, colors["completion"])
        ]:
            polygon = _clip(box, region)
            if polygon is not None:
                canvas.fill_polygon(polygon, color)
        sx, sy, _ = mode.start
        canvas.fill_rect(sx - 0.2, sy - 0.2, sx + 0.2, sy + 0.2, colors["start"])
        for polyline in mode.walls:
            canvas.polyline(polyline, colors["wall"], self._line_width())

    def _draw(self) -> np.ndarray:
        subtask = self.current_subtask if self.state is not None else 0
        mode = self.modes[subtask]
        x_min, _, _, y_max = mode.view
        canvas = Canvas(mode.view, size=self.render_size, background=_OBSTACLE_COLORS["background"])
        self._draw_mode(canvas, mode)
        if self.state is None:
            return canvas.image
        obstacle_x, obstacle_y = float(self.state[4]), float(self.state[5])
        for polygon in mode.obstacle:
            canvas.fill_polygon(polygon + np.array([obstacle_x, obstacle_y]), _OBSTACLE_COLORS["obstacle"])
        label = f"{self.subtasks[subtask]}, {self.subtasks_completed} completed"
        canvas.text((x_min + 0.1, y_max - 0.1), label, _OBSTACLE_COLORS["text"], max(9, self.render_size // 30))
        self._draw_car(canvas, self._walls(subtask, obstacle_x, obstacle_y))
        return canvas.image


def _clip(polygon: np.ndarray, half_planes: np.ndarray) -> np.ndarray | None:
    """The convex ``polygon`` cut by the half-planes ``a x + b y <= c`` (Sutherland-Hodgman), or ``None`` if empty."""
    points = [(float(x), float(y)) for x, y in polygon.tolist()]
    for a, b, c in half_planes.tolist():
        kept: list[tuple[float, float]] = []
        for (xa, ya), (xb, yb) in zip(points, points[1:] + points[:1]):
            fa, fb = a * xa + b * ya - c, a * xb + b * yb - c
            if fa <= 0.0:
                kept.append((xa, ya))
            if (fa <= 0.0) != (fb <= 0.0):  # the edge crosses the line: keep the crossing
                t = fa / (fa - fb)
                kept.append((xa + t * (xb - xa), ya + t * (yb - ya)))
        points = kept
        if len(points) < 3:
            return None
    return np.array(points)
