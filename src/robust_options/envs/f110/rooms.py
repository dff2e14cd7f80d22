"""``RobustF110Rooms-v0``: the F1/10th car crossing a room with four halls, past an obstacle, into the named hall.

A benchmark the authors built and never published (keyshor/rosac, ``hybrid_gym/envs/f110_rooms/``:
``mode.py``, ``transition.py``, ``hybrid_env.py``; every mode an ``F110ObstacleMode`` of
``hybrid_gym/envs/f110/obstacle_mode.py``; trained there by ``test/f110_rooms/cegrl.py`` and
``train.py``). The car, its dynamics, its LiDAR and the reward's scale are those of
:mod:`robust_options.envs.f110.env`; the rules of obstacle modes are in
:mod:`robust_options.envs.f110.obstacles`.

Geometry (metres; one frame for every subtask, the room centred on the origin): a square room
``[-2.5, 2.5]^2`` with a hall of width 1.5 and length 5 in the middle of each side (the bottom one
``|x| <= 0.75``, ``y`` in ``[-7.5, -2.5]``; the walls are four L-shaped polylines, the halls' far ends
open). A bar 1 m wide and 0.2 m deep (``|dx| <= 0.5``, ``|dy| <= 0.1``) stands in the room in front
of the bottom hall; its centre is drawn at every entry into a subtask: ``x ~ U[-0.75, 0.75]``, and
``y ~ U[-1.5, -1.25]`` in ``left``, ``U[-1.5, -1.0]`` in ``right`` and ``up``.

Subtasks (index order) ``left``, ``right``, ``up`` (the authors' ``f110_room_left``,
``f110_room_right``, ``f110_room_up``): enter from the bottom hall and leave through the named one.

* Complete when a safe step ends at least 2.5 m into the hall: ``left`` ``x <= -5, |y| <= 0.75``;
  ``right`` ``x >= 5, |y| <= 0.75``; ``up`` ``y >= 5, |x| <= 0.75``.
* Goal poses (reward target and jump reference): ``(-5.5, 0)`` 180 deg, ``(5.5, 0)`` 0 deg,
  ``(0, 5.5)`` 90 deg.
* Unsafe regions: ending a step 3.5 m or more into any of the three other halls (the bottom one
  included: ``|x| <= 0.75, y <= -6``) is a crash.

Action Space (``action="throttle_steering"``, the default: the authors' modes always have the
throttle): ``Box(-1, 1, (2,))`` = (throttle, steering): the motor input ``u = 15 (a[0] + 1)`` in
``[0, 30]`` (equilibrium speed ``0.2 max(u - 4, 0)``, up to 5.2 m/s) and the steering angle
``a[1] * 20 deg`` (positive turns left). ``action="steering"``: ``Box(-1, 1, (1,))``, the steering
at the constant throttle ``u = 16`` (2.4 m/s). Out-of-range actions are clipped; non-finite ones
raise ``ValueError``.

Observation Space: ``Dict(observation=Box(low, high, (num_beams + 1,), float32), subtask=Discrete(3))``:
the LiDAR ranges (1081 beams over -115 .. +115 deg about the heading, metres, capped at 5; they see
the obstacle) and, last, the turn since the subtask began, ``heading - start_heading`` wrapped into
``[-pi, pi)`` (the authors' ``observe_heading=True``); ``low``/``high`` are 0/5 for the ranges and
-pi/pi for the turn.

State ``(x, y, speed, heading, obstacle_x, obstacle_y, start_heading)`` (``env.state``).

Rewards: ``-3 + 10 (|g - p|_1 - |g - p'|_1)`` per step, with ``g`` the subtask's goal point and
``p``, ``p'`` the positions before and after; ``-100`` instead on a crash (within 0.1 m of a wall or
of the bar at any moment of the step, or a step ending in an unsafe region); ``+100`` (B) on the
step that completes the subtask.

Jumps: from the goal pose ``(g, h_g)`` of the completed subtask onto the start pose ``(s, 90 deg)``:
the position becomes ``s + R(90 deg - h_g) (p - g)``, i.e. the offset from the goal projected on the
goal heading's forward and right axes, placed forward (+y) and right (+x) of ``s = (0, -5)``; the
heading turns by ``90 deg - h_g``, the speed is kept, the next subtask's bar is drawn anew, and the
observed turn restarts at 0. Since the bar moves, the post-jump scans
(``info["candidate_observations"]``) are one draw each.

Starting State: ``x ~ U[-0.15, 0.15]``, ``y ~ U[-5.2, -4.8]``, ``speed ~ U[0, 5]``, heading
``90 +- 30 deg`` in the bottom hall, the bar drawn first (the authors' ``end_to_end_reset``), or
``reset(options={"initial_state": ...})`` with 4 values ``(x, y, speed, heading)`` (the bar drawn;
refused where some bar could touch the car), 6 (and the bar's centre) or the 7 of the state. NAIVE's
start distribution (``sample_naive_initial_state``) is the authors' per-mode ``reset`` as their
``cegrl.py`` configures it: 9 times in 10 anywhere in ``x`` in ``[-2, 2]``, ``y`` in ``[-2, -1.75]``,
heading in ``[-60, 240] deg``, else the start above.

Episode End: a crash terminates; a completed fixed task terminates with ``is_success``; 50 steps
in one subtask (the authors' ``time_limits``) and 500 steps in all (F1/10th's training cap; ``None``
lifts it) truncate. ``gamma = 0.99``.

Differences from the authors' code:

* Crashes against the walls and the bar are tested exactly along the step's arc, in float64; theirs
  samples 100 instants of the step (``TIME_CHECK``), stops the car at the first sample within 0.1 m
  (ours: at the exact first contact), and measures distances to float32 segments with a 1e-10
  tolerance on the foot of the perpendicular, which float32 rounding of the bar's edges exceeds:
  their car then drives into the bar through the middle of an edge (``docs/f110_rooms.md``).
* A steering angle of at most 1e-5 rad drives their car in a straight line; ours follows the arc.
* The heading is kept in ``[-pi, pi)`` and the observed turn is wrapped there; theirs grows without
  bound (the two differ only after more than half a turn within one subtask).
* Their ``jump`` (``transition.py``) builds its ``State`` without 5 of its 13 fields and raises
  ``TypeError``; ours applies its formula (the projection, which on these modes equals the rigid
  carry of :func:`~robust_options.envs.f110.env.carry_pose` because every start heading is 90 deg).
* The throttle comes first in the 2-D action (as ``RobustF110-v0``); theirs is (steering, throttle).
* Randomness comes from the env's ``np_random``, in the authors' order of draws (a seeded
  ``numpy.random.default_rng(seed)`` in their mode draws the same start states); theirs is one
  generator shared by every mode.

Version History:

* v0: initial version (1081 beams, the throttle on, the authors' defaults: room 5 m, halls 1.5 m
  by 5 m).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robust_options._validation import positive
from robust_options.envs.core import Adversary
from robust_options.envs.f110.env import COMPLETION_BONUS
from robust_options.envs.f110.lidar import NUM_BEAMS
from robust_options.envs.f110.obstacles import F110ObstacleEnv, ObstacleMode

__all__ = ["F110_ROOMS_SUBTASKS", "ROOM_MODES", "F110RoomsEnv", "make_room_modes"]

F110_ROOMS_SUBTASKS = ("left", "right", "up")
"""The subtask names, in index order (the authors' ``f110_room_left``, ``_right``, ``_up``)."""


def make_room_modes(
    room_width: float = 5.0, hall_width: float = 1.5, hall_length: float = 5.0
) -> tuple[ObstacleMode, ...]:
    """The three subtasks of the room (the authors' ``make_room_left``, ``_right``, ``_up`` with these sizes).

    The numbers are written as the authors' expressions of the sizes, so that the defaults give
    their geometry to the last bit.
    """
    room_width = positive(room_width, "room_width")
    hall_width = positive(hall_width, "hall_width")
    hall_length = positive(hall_length, "hall_length")
    if hall_width > room_width:
        raise ValueError(f"hall_width must be at most room_width ({room_width}), got {hall_width}")
    w = hall_width / 2
    r = room_width / 2
    far = r + hall_length
    walls = (
        np.array([(-w, -far), (-w, -r), (-r, -r), (-r, -w), (-far, -w)]),
        np.array([(-far, w), (-r, w), (-r, r), (-w, r), (-w, far)]),
        np.array([(w, far), (w, r), (r, r), (r, w), (far, w)]),
        np.array([(far, -w), (r, -w), (r, -r), (w, -r), (w, -far)]),
    )
    interior = np.array(
        [
            (-w, -far), (w, -far), (w, -r), (r, -r), (r, -w), (far, -w), (far, w), (r, w),
            (r, r), (w, r), (w, far), (-w, far), (-w, r), (-r, r), (-r, w), (-far, w),
            (-far, -w), (-r, -w), (-r, -r), (-w, -r),
        ]
    )  # fmt: skip
    bar = (np.array([(0.5, 0.1), (0.5, -0.1), (-0.5, -0.1), (-0.5, 0.1)]),)
    completion = r + 0.5 * hall_length  # the goal regions begin halfway down the halls
    unsafe = r + 0.7 * hall_length  # the wrong halls are unsafe from 70% of their length on
    goal_distance = r + 0.6 * hall_length
    # Half-planes a x + b y <= c of each hall's far part, from depth `depth` on.
    halls = {
        "left": lambda depth: [[1.0, 0.0, -depth], [0.0, -1.0, w], [0.0, 1.0, w]],
        "right": lambda depth: [[-1.0, 0.0, -depth], [0.0, -1.0, w], [0.0, 1.0, w]],
        "up": lambda depth: [[0.0, -1.0, -depth], [-1.0, 0.0, w], [1.0, 0.0, w]],
        "down": lambda depth: [[0.0, 1.0, -depth], [-1.0, 0.0, w], [1.0, 0.0, w]],
    }
    goals = {
        "left": (-goal_distance, 0.0, float(np.radians(180))),
        "right": (goal_distance, 0.0, 0.0),
        "up": (0.0, goal_distance, float(np.radians(90))),
    }
    obstacle_rows = {"left": (-0.6 * r, -0.5 * r), "right": (-r + 1.0, -r + 1.5), "up": (-r + 1.0, -r + 1.5)}
    return tuple(
        ObstacleMode(
            name=name,
            walls=walls,
            obstacle=bar,
            obstacle_box=(-w, w, *obstacle_rows[name]),
            start=(0.0, -r - 0.5 * hall_length, float(np.radians(90))),
            start_noise=(0.2 * w, 0.2, float(np.radians(30))),
            start_speed=(2.5, 2.5),
            goal=goals[name],
            goal_region=np.array(halls[name](completion)),
            unsafe_regions=tuple(np.array(halls[other](unsafe)) for other in halls if other != name),
            interior=interior,
            view=(-far, far, -far, far),
            naive_start_region=(-0.8 * r, 0.8 * r, -0.8 * r, -0.7 * r, float(np.radians(-60)), float(np.radians(240))),
        )
        for name in F110_ROOMS_SUBTASKS
    )


ROOM_MODES: tuple[ObstacleMode, ...] = make_room_modes()
"""The three subtasks at the authors' sizes (room 5 m, halls 1.5 m by 5 m), in index order."""


class F110RoomsEnv(F110ObstacleEnv):
    """The authors' F1/10th rooms; see the module docstring for geometry, spaces and rewards.

    Args:
        subtask_time_limit: steps per subtask before truncation (the authors' ``time_limits``: 50).
        max_episode_steps: steps per episode before truncation (500, F1/10th's training cap; ``None``
            lifts it).
        initial_subtask: first subtask (name or index), or ``None`` for a uniformly random one.
        successors: optional ``(3, 3)`` boolean constraints on which subtask may follow which.
        adversary: who picks the next subtask (default uniform random).
        num_beams: LiDAR beams spread over -115 .. +115 deg (the authors': 1081).
        range_noise: standard deviation (metres) of Gaussian noise on every range (theirs: 0).
        action: ``"throttle_steering"`` (2-D, the authors') or ``"steering"`` (1-D, u = 16).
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
        action: str = "throttle_steering",
        completion_bonus: float = COMPLETION_BONUS,
        gamma: float = 0.99,
        render_mode: str | None = None,
        render_size: int = 400,
        render_beams: int = 60,
    ) -> None:
        super().__init__(
            ROOM_MODES,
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
