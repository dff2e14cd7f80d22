"""``RobustF110Blocked-v0``: the F1/10th car up a wide hall that a block narrows, again and again.

A benchmark the authors built and never published (keyshor/rosac, ``hybrid_gym/envs/f110_blocked/``:
``mode.py``, ``transition.py``, ``hybrid_env.py``; its one mode an ``F110ObstacleMode`` of
``hybrid_gym/envs/f110/obstacle_mode.py``; trained there by ``test/f110_blocked/cegrl.py`` and
``train.py``). The car, its dynamics, its LiDAR and the reward's scale are those of
:mod:`robust_options.envs.f110.env`; the rules of obstacle modes are in
:mod:`robust_options.envs.f110.obstacles`.

It has **one subtask**, ``blocked``: the adversary has a single choice, and a task is the subtask
repeated. Each completion carries the car 15 m back down the hall (a shift, not a turn), so a task of
``n`` subtasks is ``15 n`` metres of a hall with a block every 15 m.

Geometry (metres; defaults wide 4, narrow 1.5, length 15): a hall ``|x| <= 2`` from ``y = -15`` to
``y = 25.5``, its left wall jutting in twice: blocks ``x`` in ``[-2, 0.5]`` for ``y`` in
``[3, 4.5]`` and ``[18, 19.5]`` (0.2 and 0.3, 1.2 and 1.3 of the length), so that only a lane
1.5 m wide at the right wall, ``x`` in ``[0.5, 2]``, gets past. The two blocks are 15 m apart:
the hall seen from ``y`` and from ``y + 15`` is the same where the LiDAR (5 m) reaches. No obstacle
is placed (the authors' mode has none; its centre is still drawn, ``U[-1, 0]^2``, as theirs).

* Complete when a safe step ends at ``y >= 15`` (``|x| <= 2``).
* Goal pose (the reward's target): ``(1.25, 16)``, 90 deg, in the middle of the lane.
* Unsafe region: ``y <= -7.5`` (``|x| <= 2``): driving back down the hall is a crash.

Action Space (``action="throttle_steering"``, the default: ``cegrl.py`` passes
``use_throttle=not args.no_throttle``): ``Box(-1, 1, (2,))`` = (throttle, steering): the motor
input ``u = 15 (a[0] + 1)`` in ``[0, 30]`` (equilibrium speed ``0.2 max(u - 4, 0)``, up to 5.2 m/s)
and the steering angle ``a[1] * 20 deg`` (positive turns left). The 15 m of a subtask take 29 steps
at full speed (35 from standstill at full throttle); at ``action="steering"``'s constant ``u = 16``
(2.4 m/s) they take 56 to 69, more than the 50 steps a subtask is allowed: that variant cannot
complete. Out-of-range actions are clipped; non-finite ones raise ``ValueError``.

Observation Space: ``Dict(observation=Box(low, high, (num_beams + 1,), float32), subtask=Discrete(1))``:
the LiDAR ranges (1081 beams over -115 .. +115 deg about the heading, metres, capped at 5) and, last,
the turn since the subtask began, ``heading - start_heading`` wrapped into ``[-pi, pi)`` (the
authors' ``observe_heading=True``); ``low``/``high`` are 0/5 for the ranges and -pi/pi for the turn.
Their ``make_blocked`` also asks for the mean of the previous step's ranges
(``observe_previous_lidar_avg``), but their mode's constructor reads that flag from
``observe_previous_lidar``, which it is not given: their observation is the one above.

State ``(x, y, speed, heading, obstacle_x, obstacle_y, start_heading)`` (``env.state``; the obstacle
centre moves nothing here).

Rewards: ``-3 + 10 (|g - p|_1 - |g - p'|_1)`` per step, with ``g = (1.25, 16)`` and ``p``, ``p'`` the
positions before and after; ``-100`` instead on a crash (within 0.1 m of a wall at any moment of the
step, or a step ending at ``y <= -7.5``); ``+100`` (B) on the step that completes the subtask.

Jumps: from the goal *transition* pose ``(0, 15)``, 90 deg, onto the start transition pose ``(0, 0)``,
90 deg (the authors' ``override_goal_transition_pos``, ``override_start_transition_pos``; their
``F110BlockedTrans``): the position becomes ``(x, y - 15)``, heading and speed are kept, the observed
turn restarts at 0.

Starting State: ``x ~ U[1.025, 1.475]``, ``y ~ U[-0.2, 0.2]``, ``speed ~ U[0, 5]``, heading
``90 +- 30 deg`` (in the lane's line, below the first block), the obstacle centre drawn first (the
authors' ``end_to_end_reset``), or ``reset(options={"initial_state": ...})`` with 4 values
``(x, y, speed, heading)``, 6 (and the obstacle centre, within ``[-1, 0]^2``) or the 7 of the state.
NAIVE's start distribution (``sample_naive_initial_state``) is the authors' per-mode ``reset`` as
their ``cegrl.py`` configures it (``supplement_start_region=True``): 9 times in 10 anywhere in
``x`` in ``[-1.7, 0.8]``, ``y`` in ``[-0.2, 0.2]``, heading in ``[60, 120] deg`` (behind the
block, off the lane), else the start above.

Episode End: a crash terminates; a completed fixed task terminates with ``is_success``; 50 steps
in one subtask (the authors' ``time_limits``) and 500 steps in all (F1/10th's training cap; ``None``
lifts it) truncate. ``gamma = 0.99``.

Differences from the authors' code (as ``RobustF110Rooms-v0``'s, :mod:`robust_options.envs.f110.rooms`):

* Crashes against the walls are tested exactly along the step's arc, in float64; theirs samples 100
  instants of the step (``TIME_CHECK``) against float32 walls and stops the car at the first sample
  within 0.1 m (ours: at the exact first contact).
* A steering angle of at most 1e-5 rad drives their car in a straight line; ours follows the arc.
* The heading is kept in ``[-pi, pi)`` and the observed turn is wrapped there; theirs grows without
  bound.
* The throttle comes first in the 2-D action (as ``RobustF110-v0``); theirs is (steering, throttle).
* Randomness comes from the env's ``np_random``, in the authors' order of draws; theirs is one
  generator shared by every mode.
* Their unused ``center_reward_region`` and ``center_reward_path`` are left out.

Version History:

* v0: initial version (1081 beams, the throttle on, the authors' defaults: wide 4 m, narrow 1.5 m,
  length 15 m).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robust_options._validation import positive
from robust_options.envs.core import Adversary
from robust_options.envs.f110.env import COMPLETION_BONUS
from robust_options.envs.f110.lidar import NUM_BEAMS
from robust_options.envs.f110.obstacles import F110ObstacleEnv, ObstacleMode

__all__ = ["BLOCKED_MODES", "F110_BLOCKED_SUBTASKS", "F110BlockedEnv", "make_blocked_modes"]

F110_BLOCKED_SUBTASKS = ("blocked",)
"""The subtask names, in index order (the authors' ``f110_blocked``)."""


def make_blocked_modes(
    wide_width: float = 4.0, narrow_width: float = 1.5, length: float = 15.0
) -> tuple[ObstacleMode, ...]:
    """The one subtask of the blocked hall (the authors' ``make_blocked`` with these sizes), as a 1-tuple.

    The numbers are written as the authors' expressions of the sizes, so that the defaults give
    their geometry to the last bit.
    """
    wide_width = positive(wide_width, "wide_width")
    narrow_width = positive(narrow_width, "narrow_width")
    length = positive(length, "length")
    if narrow_width >= wide_width:
        raise ValueError(
            f"narrow_width must be less than wide_width ({wide_width}): the block needs room, got {narrow_width}"
        )
    right = 0.5 * wide_width
    left = -right
    lane = right - narrow_width  # the blocks' right end: the lane past them is x in [lane, right]
    left_wall = np.array(
        [
            (left, -length), (left, 0.2 * length), (lane, 0.2 * length), (lane, 0.3 * length),
            (left, 0.3 * length), (left, 1.2 * length), (lane, 1.2 * length), (lane, 1.3 * length),
            (left, 1.3 * length), (left, 1.7 * length),
        ]
    )  # fmt: skip
    right_wall = np.array([(right, -length), (right, 1.7 * length)])
    middle = right - 0.5 * narrow_width  # the lane's centre line
    up = float(np.radians(90))
    mode = ObstacleMode(
        name=F110_BLOCKED_SUBTASKS[0],
        walls=(left_wall, right_wall),
        obstacle=(),
        obstacle_box=(-1.0, 0.0, -1.0, 0.0),
        start=(middle, 0.0, up),
        start_noise=(0.15 * narrow_width, 0.2, float(np.radians(30))),
        start_speed=(2.5, 2.5),
        goal=(middle, length + 1, up),
        goal_region=np.array([[-1.0, 0.0, -left], [1.0, 0.0, right], [0.0, -1.0, -length]]),
        unsafe_regions=(np.array([[-1.0, 0.0, -left], [1.0, 0.0, right], [0.0, 1.0, -0.5 * length]]),),
        interior=np.concatenate([left_wall, right_wall[::-1]]),
        view=(left - 3.5, right + 3.5, -2.0, length + 5.0),
        # Behind the first block, off the lane (the authors' extra_start_region).
        naive_start_region=(
            left + 0.2 * narrow_width,
            right - 0.8 * narrow_width,
            -0.2,
            0.2,
            float(np.radians(60)),
            float(np.radians(120)),
        ),
        start_transition=(0.0, 0.0, up),
        goal_transition=(0.0, length, up),
    )
    return (mode,)


BLOCKED_MODES: tuple[ObstacleMode, ...] = make_blocked_modes()
"""The one subtask at the authors' sizes (wide 4 m, narrow 1.5 m, length 15 m)."""


class F110BlockedEnv(F110ObstacleEnv):
    """The authors' F1/10th blocked hall; see the module docstring for geometry, spaces and rewards.

    Args:
        subtask_time_limit: steps per subtask before truncation (the authors' ``time_limits``: 50).
        max_episode_steps: steps per episode before truncation (500, F1/10th's training cap; ``None``
            lifts it).
        initial_subtask: first subtask (name or index; there is one), or ``None``.
        successors: optional ``(1, 1)`` boolean constraints (the one subtask must follow itself).
        adversary: who picks the next subtask (default uniform random: always ``blocked``).
        num_beams: LiDAR beams spread over -115 .. +115 deg (the authors': 1081).
        range_noise: standard deviation (metres) of Gaussian noise on every range (theirs: 0).
        action: ``"throttle_steering"`` (2-D, the authors') or ``"steering"`` (1-D, u = 16).
        completion_bonus: B (100, as F1/10th).
        gamma: discount (0.99).
        render_mode: ``"rgb_array"``, ``"human"`` or ``None``.
        render_size: frame width in pixels (the frame is twice as tall).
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
            BLOCKED_MODES,
            subtask_time_limit=subtask_time_limit,
            max_episode_steps=max_episode_steps,
            initial_subtask=initial_subtask,
            successors=successors,
            adversary=adversary,
            num_beams=num_beams,
            range_noise=range_noise,
            action=action,
            observe_heading=True,
            completion_bonus=completion_bonus,
            gamma=gamma,
            render_mode=render_mode,
            render_size=render_size,
            render_beams=render_beams,
        )
