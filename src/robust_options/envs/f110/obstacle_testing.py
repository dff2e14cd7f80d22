"""``RobustF110ObstacleTesting-v0``: the authors' first obstacle modes: a straight, four turns, a hall with an obstacle.

The authors' ``hybrid_gym/envs/f110_obstacle_testing/`` (keyshor/rosac: ``mode.py``, ``transition.py``,
``hybrid_env.py``; trained there by ``test/f110_obstacle_testing/train.py``, evaluated by ``eval.py``).
Its ``hybrid_env.py`` imports ``hybrid_gym.envs.f110_obstacle.mode`` and ``.transition``, a package
their repository does not have: the folder's own ``mode.py`` and ``transition.py`` are what it means
(their classes are the ones it imports), and what this env follows. That ``mode.py`` is an earlier
version of the obstacle mode (``hybrid_gym/envs/f110/obstacle_mode.py``) with its own rules, which
this module adds to :mod:`robust_options.envs.f110.obstacles`: a faster motor, a reward that pays
for speed and for keeping to a centre line, and float64 walls.

Subtasks (index order; the authors' ``f110_straight_10m``, ``f110_square_right``,
``f110_square_left``, ``f110_sharp_right``, ``f110_sharp_left``, ``f110_obstacle`` without the
prefix), each entered driving up (+y) a hall 1.5 m wide centred on ``x = 0`` (metres; ``w = 0.75``,
``L = 10`` the straight's length; every start heading 90 deg):

* ``straight``: walls ``x = +-w`` for ``y`` in ``[-10, L + 10]``; start ``(0, 0)``; complete at
  ``y >= L``; goal ``(0, L)``, 90 deg; centre line ``(0, -5) -> (0, L + 5)`` where ``y >= -5``.
* ``square_right``: walls ``(-w, -10) -> (-w, w) -> (10, w)`` and ``(w, -10) -> (w, -w) -> (10, -w)``;
  start ``(0, -7)``; complete at ``x >= 7``, ``|y| <= w``; goal ``(7, 0)``, 0 deg; centre line
  ``(0, 0) -> (10, 0)`` where ``x >= w``. ``square_left``: its mirror in ``x`` (goal 180 deg).
* ``sharp_right`` (120 deg): walls ``(-w, -10) -> (-w, sqrt3 w) -> (10, (-10 + 2w) / sqrt3)`` and
  ``(w, -10) -> (w, -sqrt3 w) -> (10, (-10 - 2w) / sqrt3)``; start ``(0, -7)``; complete 7 m down the
  exit leg (``(sqrt3 / 2) x - y / 2 >= 7`` within it); goal ``(3.5 sqrt3, -3.5)``, -30 deg; centre
  line ``(0, 0) -> (10, -10 / sqrt3)`` along the leg. ``sharp_left``: its mirror (goal 210 deg).
* ``obstacle``: walls ``x = +-w`` widening to ``+-2w`` for ``y`` in ``[-3, 3]`` (``(-w, -12) -> (-w, -5)
  -> (-2w, -3) -> (-2w, 3) -> (-w, 5) -> (-w, 12)`` and its mirror); a 1 m square obstacle whose
  centre is drawn at every entry, ``x ~ U[-w, w]``, ``y ~ U[-2, 2]``; start ``(0, -11)``; complete at
  ``y >= 7``; goal ``(0, 7)``, 90 deg; centre line ``(0, 0) -> (0, 20)`` where ``y >= 5``.

Nothing is unsafe besides the walls and the obstacle. The other modes draw an obstacle centre too,
``(0, 0)`` (their box is a point; the draws still consume the generator, as theirs).

Action Space: ``Box(-1, 1, (2,))`` = (throttle, steering): this mode has no steering-only variant;
the motor input is ``u = 25 (a[0] + 1)`` in ``[0, 50]`` (their ``MAX_THROTTLE = 50``; equilibrium
speed ``0.2 max(u - 4, 0)``, up to 9.2 m/s) and the steering angle ``a[1] * 20 deg``. Out-of-range
actions are clipped; non-finite ones raise ``ValueError``.

Observation Space: ``Dict(observation=Box(0, 5, (num_beams,), float32), subtask=Discrete(6))``: the
LiDAR ranges alone (1081 beams over -115 .. +115 deg, metres, capped at 5; they see the obstacle).

State ``(x, y, speed, heading, obstacle_x, obstacle_y, start_heading)`` (``env.state``; the start
heading is not observed).

Rewards (their ``_reward_fn``), on a step ending at ``p'`` with speed ``v'``: ``-100`` on a crash
(within 0.1 m of a wall or the obstacle at any moment of the step); otherwise
``5 - 30 [v' < 1.5] + 10 (|g - p|_1 - |g - p'|_1) - 3 d(p', centre line) [p' in the centre region]``;
``+100`` (B) on the step that completes the subtask.

Jumps (their ``F110ObstacleTrans`` of this folder's ``transition.py``): the offset from the completed
subtask's goal point, projected on its goal heading's forward and right axes, is placed forward (+y)
and right (+x) of the next start point; the heading turns by ``90 deg - h_g``; the speed is kept and
the next obstacle centre drawn. Every start heading being 90 deg, this is the rigid carry of
:func:`~robust_options.envs.f110.env.carry_pose`.

Starting State: the start with noise ``U(+-0.2)`` on x and y, speed ``U[0, 5]``, heading
``90 +- 30 deg``, the obstacle centre drawn first (their ``reset``, the only one their mode has: it
is NAIVE's start distribution too), or ``reset(options={"initial_state": ...})`` with 4, 6 or 7
values as ``RobustF110Rooms-v0`` (speeds up to 9.2 m/s).

Episode End: a crash terminates; a completed fixed task terminates with ``is_success``; 100 steps
in one subtask (``train.py``'s ``max_episode_steps`` and ``eval.py``'s ``--mode-length``) and 500
steps in all (F1/10th's training cap; ``None`` lifts it) truncate. ``gamma = 0.99``.

Differences from the authors' code:

* Crashes are tested exactly along the step's arc; theirs samples 100 instants of the step.
* A steering angle of at most 1e-5 rad drives their car in a straight line; ours follows the arc.
* The heading is kept in ``[-pi, pi)``; theirs grows without bound.
* The ranges are float32 (theirs float64, in a space they declare float32).
* Their reward of a step ending in the centre region is a numpy array of one element (their
  ``distance`` returns one); ours is a float of the same value.
* The throttle comes first in the action; theirs is (steering, throttle).
* Randomness comes from the env's ``np_random``, in their order of draws; theirs is one generator
  shared by every mode.
* Several straights (``make_obstacle_testing_modes(straight_lengths=...)``) are named
  ``straight_<length>m``; theirs are ``f110_straight_<length>m`` as Python formats the length.

Version History:

* v0: initial version (1081 beams, their defaults: one straight of 10 m, halls 1.5 m wide).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from robust_options._validation import positive, real_array
from robust_options.envs.core import Adversary
from robust_options.envs.f110.dynamics import MOTOR_GAIN, THROTTLE_DEAD_ZONE, wall_distance
from robust_options.envs.f110.env import COMPLETION_BONUS, CRASH_REWARD, PROGRESS_GAIN
from robust_options.envs.f110.lidar import NUM_BEAMS
from robust_options.envs.f110.obstacles import F110ObstacleEnv, ObstacleMode, _floats, _half_planes
from robust_options.envs.f110.segments import in_region

__all__ = [
    "F110_OBSTACLE_TESTING_SUBTASKS",
    "TESTING_MODES",
    "CentreLineMode",
    "F110ObstacleTestingEnv",
    "make_obstacle_testing_modes",
]

F110_OBSTACLE_TESTING_SUBTASKS = ("straight", "square_right", "square_left", "sharp_right", "sharp_left", "obstacle")
"""The subtask names, in index order (the authors' ``f110_straight_10m``, ..., ``f110_obstacle``)."""

TESTING_MAX_THROTTLE = 50.0
"""Their ``MAX_THROTTLE`` in this mode (the later modes': 30)."""
TESTING_MAX_SPEED = MOTOR_GAIN * (TESTING_MAX_THROTTLE - THROTTLE_DEAD_ZONE)
"""The fastest equilibrium speed at full throttle, 9.2 m/s."""
STEP_BONUS = 5.0
"""Their ``STEP_REWARD_GAIN`` in this mode: paid every safe step (the later modes charge 3)."""
SLOW_SPEED = 1.5
"""Their ``MINIMUM_ACCEPTABLE_SPEED``: a step ending slower costs :data:`SLOW_PENALTY`."""
SLOW_PENALTY = -30.0
CENTRE_GAIN = -3.0
"""Their ``MIDDLE_GAIN``: per metre from the centre line, inside the centre region."""


@dataclass(frozen=True, eq=False)
class CentreLineMode(ObstacleMode):
    """An :class:`ObstacleMode` whose reward also pulls towards a centre line (their ``center_reward_*``).

    Attributes (besides :class:`ObstacleMode`'s):
        centre_line: the segment ``(x0, y0, x1, y1)`` (their ``center_reward_path``).
        centre_region: ``(H, 3)`` half-planes ``a x + b y <= c`` where the distance to it is charged
            (their ``center_reward_region``).
    """

    centre_line: tuple[float, float, float, float] | None = None
    centre_region: Any = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.centre_line is None or self.centre_region is None:
            raise ValueError("centre_line and centre_region must be given (a segment and its half-planes)")
        object.__setattr__(self, "centre_line", _floats(self.centre_line, "centre_line", 4))
        object.__setattr__(self, "centre_region", _half_planes(self.centre_region, "centre_region"))

    @functools.cached_property
    def centre_segment(self) -> np.ndarray:
        """The centre line as a ``(1, 4)`` array of one segment, as the distance kernel reads walls."""
        return np.array([self.centre_line], dtype=np.float64)


def _mode(
    name: str,
    walls: tuple[np.ndarray, np.ndarray],
    start_y: float,
    goal: tuple[float, float, float],
    goal_region: Any,
    centre_region: Any,
    centre_line: tuple[float, float, float, float],
    view: tuple[float, float, float, float],
    obstacle: tuple[np.ndarray, ...] = (),
    obstacle_box: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
) -> CentreLineMode:
    """A hall mode with the authors' start noise and speed, nothing unsafe."""
    return CentreLineMode(
        name=name,
        walls=walls,
        obstacle=obstacle,
        obstacle_box=obstacle_box,
        start=(0.0, start_y, float(np.radians(90))),
        start_noise=(0.2, 0.2, float(np.radians(30))),
        start_speed=(2.5, 2.5),
        goal=goal,
        goal_region=np.array(goal_region, dtype=np.float64),
        unsafe_regions=(),
        interior=np.concatenate([walls[0], walls[1][::-1]]),
        view=view,
        centre_line=centre_line,
        centre_region=np.array(centre_region, dtype=np.float64),
    )


def make_obstacle_testing_modes(
    straight_lengths: Sequence[float] = (10.0,), hall_width: float = 1.5
) -> tuple[CentreLineMode, ...]:
    """The subtasks of their ``make_f110_model`` (one straight per length, four turns, the obstacle hall).

    One straight is named ``straight``; several are named ``straight_<length>m``. The numbers are
    written as the authors' expressions, so that the defaults give their geometry to the last bit.
    """
    try:
        lengths = real_array(straight_lengths)
    except TypeError as error:
        raise TypeError(f"straight_lengths must be a sequence of lengths, got {straight_lengths!r}") from error
    if lengths.ndim != 1 or len(lengths) < 1 or not (np.isfinite(lengths) & (lengths > 0)).all():
        raise ValueError(f"straight_lengths must be one or more positive lengths, got {straight_lengths!r}")
    if len(set(lengths.tolist())) != len(lengths):
        raise ValueError(f"straight_lengths must be distinct (they name the straights), got {straight_lengths!r}")
    width = positive(hall_width, "hall_width")
    hhw = width / 2
    up = float(np.radians(90))
    sqrt3 = np.sqrt(3)
    modes: list[CentreLineMode] = []
    for length in lengths.tolist():
        modes.append(
            _mode(
                "straight" if len(lengths) == 1 else f"straight_{length:g}m",
                (np.array([(-hhw, -10), (-hhw, length + 10)]), np.array([(hhw, -10), (hhw, length + 10)])),
                0.0,
                (0.0, length, up),
                [[0, -1, -length], [-1, 0, hhw], [1, 0, hhw]],
                [[0, -1, 5], [-1, 0, hhw], [1, 0, hhw]],
                (0.0, -5.0, 0.0, length + 5),
                (-6.5, 6.5, -1.5, length + 1.5),
            )
        )
    square_goal = (float(np.radians(0)), float(np.radians(180)))
    square_walls = {
        "square_right": ([(-hhw, -10), (-hhw, hhw), (10, hhw)], [(hhw, -10), (hhw, -hhw), (10, -hhw)]),
        "square_left": ([(-hhw, -10), (-hhw, -hhw), (-10, -hhw)], [(hhw, -10), (hhw, hhw), (-10, hhw)]),
    }
    for side, name, heading in ((1, "square_right", square_goal[0]), (-1, "square_left", square_goal[1])):
        left_wall, right_wall = square_walls[name]
        modes.append(
            _mode(
                name,
                (np.array(left_wall), np.array(right_wall)),
                -7.0,
                (side * 7.0, 0.0, heading),
                [[-side, 0, -7], [0, -1, hhw], [0, 1, hhw]],
                [[-side, 0, -hhw], [0, -1, hhw], [0, 1, hhw]],
                (0.0, 0.0, side * 10.0, 0.0),
                (side * 2.0 - 6.5, side * 2.0 + 6.5, -8.5, 4.5),
            )
        )
    corner = float(hhw * np.sqrt(3))
    end_high = float((-10 + width) / np.sqrt(3))
    end_low = float((-10 - width) / np.sqrt(3))
    strip = 2 * hhw / np.sqrt(3)
    sharp_walls = {
        "sharp_right": ([(-hhw, -10), (-hhw, corner), (10, end_high)], [(hhw, -10), (hhw, -corner), (10, end_low)]),
        "sharp_left": ([(-hhw, -10), (-hhw, -corner), (-10, end_low)], [(hhw, -10), (hhw, corner), (-10, end_high)]),
    }
    for side, name, heading in ((1, "sharp_right", -30), (-1, "sharp_left", 210)):
        left_wall, right_wall = sharp_walls[name]
        modes.append(
            _mode(
                name,
                (np.array(left_wall), np.array(right_wall)),
                -7.0,
                (side * float(3.5 * np.sqrt(3)), -3.5, float(np.radians(heading))),
                # 7 m down the exit leg, within the leg's strip; the centre region from its start on.
                [[-side * 0.5 * sqrt3, 0.5, -7], [-side / sqrt3, -1, strip], [side / sqrt3, 1, strip]],
                [[-side * 0.5 * sqrt3, 0.5, -sqrt3 * hhw], [-side / sqrt3, -1, strip], [side / sqrt3, 1, strip]],
                (0.0, 0.0, side * 10.0, float(-10 / np.sqrt(3))),
                (side * 2.5 - 6.5, side * 2.5 + 6.5, -9.5, 3.5),
            )
        )
    widened = [(-hhw, -12), (-hhw, -5), (-width, -3), (-width, 3), (-hhw, 5), (-hhw, 12)]
    modes.append(
        _mode(
            "obstacle",
            (np.array(widened), np.array([(-x, y) for x, y in widened])),
            -11.0,
            (0.0, 7.0, up),
            [[0, -1, -7], [-1, 0, hhw], [1, 0, hhw]],
            [[0, -1, -5], [-1, 0, hhw], [1, 0, hhw]],
            (0.0, 0.0, 0.0, 20.0),
            (-5.25, 5.25, -12.5, 8.5),
            obstacle=(np.array([(0.5, 0.5), (0.5, -0.5), (-0.5, -0.5), (-0.5, 0.5)]),),
            obstacle_box=(-hhw, hhw, -2.0, 2.0),
        )
    )
    return tuple(modes)


TESTING_MODES: tuple[CentreLineMode, ...] = make_obstacle_testing_modes()
"""The six subtasks at the authors' sizes (a straight of 10 m, halls 1.5 m wide), in index order."""


class F110ObstacleTestingEnv(F110ObstacleEnv):
    """The authors' ``f110_obstacle_testing``; see the module docstring for geometry, spaces and rewards.

    Args:
        subtask_time_limit: steps per subtask before truncation (their ``train.py``: 100).
        max_episode_steps: steps per episode before truncation (500, F1/10th's training cap; ``None``
            lifts it).
        initial_subtask: first subtask (name or index), or ``None`` for a uniformly random one.
        successors: optional ``(6, 6)`` boolean constraints on which subtask may follow which.
        adversary: who picks the next subtask (default uniform random).
        num_beams: LiDAR beams spread over -115 .. +115 deg (the authors': 1081).
        range_noise: standard deviation (metres) of Gaussian noise on every range (theirs: 0).
        completion_bonus: B (100, as F1/10th).
        gamma: discount (0.99).
        render_mode: ``"rgb_array"``, ``"human"`` or ``None``.
        render_size: frame width in pixels.
        render_beams: at most this many LiDAR rays are drawn (evenly picked).
    """

    max_speed = TESTING_MAX_SPEED
    # Not declared: the centre-line charge, -3 per metre, has no bound. Inside a hall the distance stays
    # under 0.75 m, but a car that leaves through a hall's open end may come back into a centre region
    # (a goal region too) from anywhere it has driven to, so a step's reward may fall below -100.
    reward_bounds: tuple[float, float] | None = None

    def __init__(
        self,
        *,
        subtask_time_limit: int | None = 100,
        max_episode_steps: int | None = 500,
        initial_subtask: int | str | None = None,
        successors: np.ndarray | Sequence[Sequence[bool]] | None = None,
        adversary: Adversary | None = None,
        num_beams: int = NUM_BEAMS,
        range_noise: float = 0.0,
        completion_bonus: float = COMPLETION_BONUS,
        gamma: float = 0.99,
        render_mode: str | None = None,
        render_size: int = 400,
        render_beams: int = 60,
    ) -> None:
        super().__init__(
            TESTING_MODES,
            subtask_time_limit=subtask_time_limit,
            max_episode_steps=max_episode_steps,
            initial_subtask=initial_subtask,
            successors=successors,
            adversary=adversary,
            num_beams=num_beams,
            range_noise=range_noise,
            action="throttle_steering",
            observe_heading=False,
            completion_bonus=completion_bonus,
            gamma=gamma,
            render_mode=render_mode,
            render_size=render_size,
            render_beams=render_beams,
        )
        self.testing_modes: tuple[CentreLineMode, ...] = TESTING_MODES

    def _controls(self, action: np.ndarray) -> tuple[float, float]:
        # Their MAX_THROTTLE is 50 in this mode: u = 25 (a + 1).
        return float(action[1]), 0.5 * (float(action[0]) + 1.0) * TESTING_MAX_THROTTLE

    def _transition(self, state: np.ndarray, action: np.ndarray, subtask: int):
        # The car, its walls and its crash are the obstacle modes'; the reward is this mode's own.
        next_state, _, crashed = super()._transition(state, action, subtask)
        if crashed:
            return next_state, CRASH_REWARD, True
        mode = self.testing_modes[subtask]
        x0, y0 = float(state[0]), float(state[1])
        x1, y1, speed = float(next_state[0]), float(next_state[1]), float(next_state[2])
        gx, gy, _ = mode.goal
        # Their order of terms (floating-point sums are not associative).
        reward = STEP_BONUS
        if speed < SLOW_SPEED:
            reward += SLOW_PENALTY
        reward += PROGRESS_GAIN * ((abs(gx - x0) + abs(gy - y0)) - (abs(gx - x1) + abs(gy - y1)))
        if in_region(x1, y1, mode.centre_region):
            reward += CENTRE_GAIN * float(wall_distance(x1, y1, mode.centre_segment))
        return next_state, reward, False
