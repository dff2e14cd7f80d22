"""``RobustF110Turn-v0``: the F1/10th car over a straight, square turns and sharp turns, as the authors' obstacle modes.

The authors' ``hybrid_gym/envs/f110_turn/`` (keyshor/rosac: ``mode.py``, ``hybrid_env.py``, with the
transition ``F110ObstacleTrans`` of ``hybrid_gym/envs/f110/transition.py``; every mode an
``F110ObstacleMode`` of ``hybrid_gym/envs/f110/obstacle_mode.py``). It is the env their F1/10th
training scripts build: ``test/f110_turn/masac.py`` (ROSAC, the paper's F1/10th runs: 25 jumps,
500 steps), ``cegrl.py`` (AROSAC, DAGGER, NAIVE), ``maddpg.py`` and ``paired.py``. The car, its
dynamics, its LiDAR and the rewards are those of :mod:`robust_options.envs.f110.env`; the rules of
obstacle modes are in :mod:`robust_options.envs.f110.obstacles`.

Its five subtasks have the geometry, goal poses, completion regions, start poses and jumps of
``RobustF110-v0``'s five segments (which were built from the authors' older ``hybrid_gym/envs/f110/
mode.py``): the two envs are one MDP, here in the authors' subtask order and names, with the
obstacle modes' state (``tests/test_f110_turn.py`` steps both from the same states and finds them
equal). What differs is only what the obstacle modes carry: a 7-value state and an obstacle centre
drawn (and unused: no mode has an obstacle) at every entry, which changes the seeded random draws.

Subtasks (index order, the authors' ``f110_straight``, ``f110_square_right``, ``f110_square_left``,
``f110_sharp_right``, ``f110_sharp_left`` without the prefix), each entered driving up (+y) a
corridor 1.5 m wide centred on ``x = 0`` (metres; ``w = 0.75`` the half width, ``L = 10`` the
straight's length, ``sqrt3 = 3 ** 0.5``):

* ``straight``: walls ``x = -w`` and ``x = w`` for ``y`` in ``[-L - 5, 5]``; complete at ``y >= 0``,
  ``|x| <= w``; goal pose ``(0, 0)``, 90 deg; start ``(0, -L)``.
* ``square_right`` (90 deg): walls ``(-w, -10) -> (-w, w) -> (7, w)`` and ``(w, -10) -> (w, -w) ->
  (7, -w)``; complete at ``x >= w``, ``|y| <= w``; goal pose ``(w, 0)``, 0 deg; start ``(0, -6)``.
* ``square_left``: its mirror in ``x``; goal pose ``(-w, 0)``, 180 deg.
* ``sharp_right`` (120 deg): walls ``(-w, -10) -> (-w, w) -> ((2 - sqrt3) w, w) -> (5, (-5 + 2w) / sqrt3)``
  and ``(w, -10) -> (w, -sqrt3 w) -> (5, (-5 - 2w) / sqrt3)``; complete at ``x >= w`` and
  ``(-x - 2w) / sqrt3 <= y <= (-x + 2w) / sqrt3``; goal pose ``(w, -w / sqrt3)``, -30 deg; start ``(0, -6)``.
* ``sharp_left``: its mirror in ``x``; goal pose ``(-w, -w / sqrt3)``, 210 deg.

No obstacle and no unsafe region in any subtask (the authors' ``obstacle_polygons=[]``; their
obstacle centre is still drawn, ``U[-1, 1]^2``, and so is ours).

Action Space (``action="steering"``, the default: ``make_f110_model(use_throttle=False)``, as every
training script calls it): ``Box(-1, 1, (1,))``, the steering angle ``a * 20 deg`` (positive turns
left) at the constant motor input ``u = 16`` (equilibrium speed 2.4 m/s). ``action="throttle_steering"``:
``Box(-1, 1, (2,))`` = (throttle, steering), ``u = 15 (a[0] + 1)`` in ``[0, 30]``. Out-of-range actions
are clipped; non-finite ones raise ``ValueError``.

Observation Space: ``Dict(observation=Box(0, 5, (num_beams,), float32), subtask=Discrete(5))``: the
LiDAR ranges alone (1081 beams over -115 .. +115 deg about the heading, metres, capped at 5; the
authors' ``observe_heading=False``, their mode's default, which ``f110_turn`` keeps).

State ``(x, y, speed, heading, obstacle_x, obstacle_y, start_heading)`` (``env.state``; the obstacle
centre and the start heading move and show nothing here).

Rewards: ``-3 + 10 (|g - p|_1 - |g - p'|_1)`` per step, with ``g`` the subtask's goal point and
``p``, ``p'`` the positions before and after; ``-100`` instead on a crash (within 0.1 m of a wall at
any moment of the step); ``+100`` (B) on the step that completes the subtask.

Jumps (the authors' ``F110ObstacleTrans`` of ``f110/transition.py``, called with ``plain_modes={}``
and every mode as an obstacle mode): the offset from the completed subtask's goal pose ``(g, h_g)``
is rotated by ``h_s - h_g`` and added to the next subtask's start pose ``(s, h_s)``; the heading
turns by ``h_s - h_g``, the speed is kept and the next subtask's obstacle centre is drawn.

Starting State: the nominal start with noise ``U(+-0.2)`` on x and y, speed ``U[2, 3]``, heading
``90 +- 30 deg``, the obstacle centre drawn first (the authors' ``end_to_end_reset``; their ``reset``,
NAIVE's start distribution, is the same here: no mode overrides its start region), or
``reset(options={"initial_state": ...})`` with 4, 6 or 7 values as ``RobustF110Rooms-v0``.

Episode End: a crash terminates; a completed fixed task terminates with ``is_success``; 50 steps in
one subtask (the authors' ``time_limits``) and 500 steps in all (``masac.py``'s) truncate.
``gamma = 0.99``.

Differences from the authors' code (as ``RobustF110Rooms-v0``'s, :mod:`robust_options.envs.f110.rooms`):

* Crashes are tested exactly along the step's arc against float64 walls; theirs samples 100 instants
  against float32 walls (some of theirs, ``(2 - sqrt3) w`` and the sharp turns' far ends, are not
  exact in float32).
* A steering angle of at most 1e-5 rad drives their car in a straight line; ours follows the arc.
* The heading is kept in ``[-pi, pi)``; theirs grows without bound (its goal heading 210 deg included).
* Randomness comes from the env's ``np_random``, in the authors' order of draws; theirs is one
  generator shared by every mode.
* Several straights (``make_turn_modes(straight_lengths=...)``) are named ``straight_<length>m``;
  the authors' ``make_straight`` names every one ``f110_straight``, so that their model keeps only the
  last.
* Their ``goal_guide`` (a centre-line reward region, off by default and in every script) is left out.

Version History:

* v0: initial version (1081 beams, steering only, the authors' defaults: a straight of 10 m, halls
  1.5 m wide).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robust_options._validation import positive, real_array
from robust_options.envs.core import Adversary
from robust_options.envs.f110.env import COMPLETION_BONUS
from robust_options.envs.f110.lidar import LIDAR_RANGE, NUM_BEAMS
from robust_options.envs.f110.obstacles import F110ObstacleEnv, ObstacleMode

__all__ = ["F110_TURN_SUBTASKS", "TURN_MODES", "F110TurnEnv", "make_turn_modes"]

F110_TURN_SUBTASKS = ("straight", "square_right", "square_left", "sharp_right", "sharp_left")
"""The subtask names, in index order (the authors' ``f110_straight``, ``f110_square_right``, ...)."""


def _mode(
    name: str,
    walls: tuple[np.ndarray, np.ndarray],
    start_y: float,
    goal: tuple[float, float, float],
    goal_region: np.ndarray,
    view_centre: tuple[float, float],
) -> ObstacleMode:
    """A corridor mode: the authors' obstacle box, start noise and speed, no obstacle, nothing unsafe."""
    cx, cy = view_centre
    half = 6.5  # RobustF110-v0's 13 m window
    return ObstacleMode(
        name=name,
        walls=walls,
        obstacle=(),
        obstacle_box=(-1.0, 1.0, -1.0, 1.0),
        start=(0.0, start_y, float(np.radians(90))),
        start_noise=(0.2, 0.2, float(np.radians(30))),
        start_speed=(2.5, 0.5),
        goal=goal,
        goal_region=goal_region,
        unsafe_regions=(),
        # The corridor closed across its two open ends: one wall out, the other back.
        interior=np.concatenate([walls[0], walls[1][::-1]]),
        view=(cx - half, cx + half, cy - half, cy + half),
    )


def make_turn_modes(straight_lengths: Sequence[float] = (10.0,), hall_width: float = 1.5) -> tuple[ObstacleMode, ...]:
    """The subtasks (the authors' ``make_straight`` per length, ``make_square_*``, ``make_sharp_*``).

    One straight is named ``straight``; several are named ``straight_<length>m`` (in the given
    order, before the four turns). The numbers are written as the authors' expressions, so that the
    defaults give their geometry to the last bit.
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
    reach = float(LIDAR_RANGE)  # the authors' walls are sized by the LiDAR's range
    sqrt3 = np.sqrt(3)
    w_div_sqrt3 = width / sqrt3
    up, left = float(np.radians(90)), float(np.radians(180))
    modes = []
    for length in lengths.tolist():
        walls = (np.array([(-hhw, -length - reach), (-hhw, reach)]), np.array([(hhw, -length - reach), (hhw, reach)]))
        name = "straight" if len(lengths) == 1 else f"straight_{length:g}m"
        region = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, hhw], [1.0, 0.0, hhw]])
        modes.append(_mode(name, walls, -length, (0.0, 0.0, up), region, (0.0, -length / 2)))
    turn_start = -reach - 1.0
    far = reach + 2
    modes.append(
        _mode(
            "square_right",
            (
                np.array([(-hhw, -2 * reach), (-hhw, hhw), (far, hhw)]),
                np.array([(hhw, -2 * reach), (hhw, -hhw), (far, -hhw)]),
            ),
            turn_start,
            (hhw, 0.0, 0.0),
            np.array([[-1.0, 0.0, -hhw], [0.0, -1.0, hhw], [0.0, 1.0, hhw]]),
            (1.0, -3.0),
        )
    )
    modes.append(
        _mode(
            "square_left",
            (
                np.array([(-hhw, -2 * reach), (-hhw, -hhw), (-far, -hhw)]),
                np.array([(hhw, -2 * reach), (hhw, hhw), (-far, hhw)]),
            ),
            turn_start,
            (-hhw, 0.0, left),
            np.array([[1.0, 0.0, -hhw], [0.0, -1.0, hhw], [0.0, 1.0, hhw]]),
            (-1.0, -3.0),
        )
    )
    modes.append(
        _mode(
            "sharp_right",
            (
                np.array(
                    [(-hhw, -2 * reach), (-hhw, hhw), ((2 - sqrt3) * hhw, hhw), (reach, (-reach + width) / sqrt3)]
                ),
                np.array([(hhw, -2 * reach), (hhw, -sqrt3 * hhw), (reach, (-reach - width) / sqrt3)]),
            ),
            turn_start,
            (hhw, -hhw / sqrt3, float(np.radians(-30))),
            np.array([[-1.0, 0.0, -hhw], [-1 / sqrt3, -1.0, w_div_sqrt3], [1 / sqrt3, 1.0, w_div_sqrt3]]),
            (1.0, -3.5),
        )
    )
    modes.append(
        _mode(
            "sharp_left",
            (
                np.array([(-hhw, -2 * reach), (-hhw, -hhw * sqrt3), (-reach, (-reach - width) / sqrt3)]),
                np.array([(hhw, -2 * reach), (hhw, hhw), ((sqrt3 - 2) * hhw, hhw), (-reach, (-reach + width) / sqrt3)]),
            ),
            turn_start,
            (-hhw, -hhw / sqrt3, float(np.radians(210))),
            np.array([[1.0, 0.0, -hhw], [1 / sqrt3, -1.0, w_div_sqrt3], [-1 / sqrt3, 1.0, w_div_sqrt3]]),
            (-1.0, -3.5),
        )
    )
    return tuple(modes)


TURN_MODES: tuple[ObstacleMode, ...] = make_turn_modes()
"""The five subtasks at the authors' sizes (a straight of 10 m, halls 1.5 m wide), in index order."""


class F110TurnEnv(F110ObstacleEnv):
    """The authors' ``f110_turn``; see the module docstring for geometry, spaces and rewards.

    Args:
        subtask_time_limit: steps per subtask before truncation (the authors' ``time_limits``: 50).
        max_episode_steps: steps per episode before truncation (500, ``masac.py``'s; ``None`` lifts it).
        initial_subtask: first subtask (name or index), or ``None`` for a uniformly random one.
        successors: optional ``(5, 5)`` boolean constraints on which subtask may follow which.
        adversary: who picks the next subtask (default uniform random).
        num_beams: LiDAR beams spread over -115 .. +115 deg (the authors': 1081).
        range_noise: standard deviation (metres) of Gaussian noise on every range (theirs: 0).
        action: ``"steering"`` (1-D at u = 16, the authors') or ``"throttle_steering"`` (2-D).
        completion_bonus: B (100, as F1/10th).
        gamma: discount (0.99).
        render_mode: ``"rgb_array"``, ``"human"`` or ``None``.
        render_size: frame width and height in pixels.
        render_beams: at most this many LiDAR rays are drawn (evenly picked).
    """

    def __init__(
        self,
        *,
        subtask_time_limit: int | None = 50,
        max_episode_steps: int | None = 500,
        initial_subtask: int | str | None = None,
        successors: np.ndarray | Sequence[Sequence[bool]] | None = None,
        adversary: Adversary | None = None,
        num_beams: int = NUM_BEAMS,
        range_noise: float = 0.0,
        action: str = "steering",
        completion_bonus: float = COMPLETION_BONUS,
        gamma: float = 0.99,
        render_mode: str | None = None,
        render_size: int = 400,
        render_beams: int = 60,
    ) -> None:
        super().__init__(
            TURN_MODES,
            subtask_time_limit=subtask_time_limit,
            max_episode_steps=max_episode_steps,
            initial_subtask=initial_subtask,
            successors=successors,
            adversary=adversary,
            num_beams=num_beams,
            range_noise=range_noise,
            action=action,
            observe_heading=False,
            completion_bonus=completion_bonus,
            gamma=gamma,
            render_mode=render_mode,
            render_size=render_size,
            render_beams=render_beams,
        )
