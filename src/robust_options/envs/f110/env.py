"""``RobustF110-v0``: the F1/10th racing car driving any track made of five segment types, seeing only its LiDAR.

The paper's second benchmark (Sections 1 and 5; numbers from keyshor/rosac, ``hybrid_gym/envs/f110/``).
Each subtask is to drive through one segment: ``straight``, ``left`` and ``right`` (90 deg turns),
``sharp_left`` and ``sharp_right`` (120 deg turns). On completion an adversary picks the next segment
and the car's state is carried into it by a rigid change of coordinates; the LiDAR is then scanned in
the new segment, so the post-jump observation differs per candidate next segment.

State ``(x, y, speed, heading)`` in the current segment's local frame (metres, m/s, radians, heading
0 = +x); every segment is entered driving up (+y) a corridor of width 1.5 m centred on ``x = 0``. The
geometry is in :mod:`robust_options.envs.f110.segments`, the car in
:mod:`robust_options.envs.f110.dynamics`, the scanner in :mod:`robust_options.envs.f110.lidar`.

Spaces:

* Action (``action="steering"``, the default, as in the reference experiments): ``Box(-1, 1, (1,))``,
  the steering angle as a fraction of 20 deg (positive turns left), at the constant throttle ``u = 16``
  (equilibrium speed 2.4 m/s). With ``action="throttle_steering"`` (the paper's 2-D action):
  ``Box(-1, 1, (2,))`` = (throttle, steering), the throttle ``u = 15 (a + 1)`` in ``[0, 30]``.
  Out-of-range actions are clipped (SB3 convention); non-finite ones raise ``ValueError``.
* Observation ``Dict(observation=Box(0, 5, (num_beams,), float32), subtask=Discrete(5))``: the LiDAR
  ranges in metres, beam 0 at -115 deg (the car's right) to the last at +115 deg (its left), capped at
  5 m; optional Gaussian range noise (``range_noise``, metres, clipped to ``[0, 5]``).

Dynamics: kinematic bicycle (wheelbase 0.45 m) with first-order speed ``dv/dt = 1.633 (V_eq - v)``,
``V_eq = 0.2 max(u - 4, 0)``, integrated in closed form over the 0.1 s step. Crash: the car (a point)
within 0.1 m of a wall at any moment of a step, found exactly along the step's arc; the episode
terminates and the car stops at the contact point.

Reward of a step in segment ``sigma``: ``-3 + 10 (|g - p|_1 - |g - p'|_1)`` with ``g`` the segment's goal
point and ``p``, ``p'`` the positions before and after; a crash step's reward is ``-100`` (replacing
the step reward, as in the reference code); ``+100`` (the completion bonus B) on the step that completes
the segment.

Jump out of ``sigma`` into ``sigma'``: with ``(g, h_g)`` the goal pose of ``sigma`` and ``(s, h_s)`` the nominal
start pose of ``sigma'``, the position becomes ``s + R(h_s - h_g) (p - g)``, the heading
``heading + h_s - h_g`` and the speed is kept.

Start states: the nominal start pose ((0, -10) on the straight, (0, -6) on the turns, heading 90 deg)
with noise ``U(+-0.2)`` on x and y, speed ``2.5 +- 0.5`` and heading ``+- 30 deg``; or
``reset(options={"initial_state": (x, y, speed, heading)})`` in the segment's local frame. Episodes are
truncated after 50 steps in one segment (the straight takes 42 at zero steering) and, by default for
training, 500 steps in all; they start in a uniformly random segment unless ``initial_subtask`` or a
``task`` is given. ``gamma = 0.99``.

Version History:

* v0: initial version (1081 beams, steering only at constant throttle, as the reference experiments).
  ``gymnasium.make("RobustF110-v0", max_episode_steps=N)`` sets the env's own per-episode cap (500
  registered; ``-1`` lifts it) and ``spec.max_episode_steps`` reports it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numba
import numpy as np
from gymnasium import spaces

from robust_options._validation import non_negative, non_negative_int, positive_int, real_array
from robust_options.envs.core import Adversary, MultiTaskEnv, parse_subtask
from robust_options.envs.f110.dynamics import (
    CONSTANT_THROTTLE,
    CRASH_DISTANCE,
    MAX_SPEED,
    MAX_THROTTLE,
    TIME_STEP,
    step_car,
    wall_distance,
)
from robust_options.envs.f110.lidar import LIDAR_RANGE, NUM_BEAMS, beam_angles, scan_into
from robust_options.envs.f110.segments import (
    F110_SUBTASKS,
    SEGMENTS,
    Segment,
    in_region,
    pack_completion_regions,
    pack_walls,
)
from robust_options.envs.rendering import Canvas

__all__ = [
    "COMPLETION_BONUS",
    "CRASH_REWARD",
    "PROGRESS_GAIN",
    "STEP_REWARD",
    "F110Env",
    "LidarCarEnv",
    "carry_pose",
    "jump_pose",
]

STEP_REWARD = -3.0
PROGRESS_GAIN = 10.0
CRASH_REWARD = -100.0
COMPLETION_BONUS = 100.0
START_POSITION_NOISE = 0.2
START_SPEED = 2.5
START_SPEED_NOISE = 0.5
START_HEADING_NOISE = math.radians(30.0)
# The speed of the completing moves' start poses (m/s; the checker's, not the env's dynamics).
APPROACH_SPEED = 2.0
ACTIONS = ("steering", "throttle_steering")

_WALLS = pack_walls()
_COMPLETION = pack_completion_regions()
# Python floats: the jump runs five times per completion, where numpy scalar indexing would dominate.
_GOALS = tuple(tuple(float(v) for v in s.goal) for s in SEGMENTS)
_STARTS = tuple(tuple(float(v) for v in s.start) for s in SEGMENTS)


@numba.njit(cache=True)
def _wrap_angle(angle):  # pragma: no cover - compiled
    """The angle in ``[-pi, pi)``."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(cache=True)
def _in_any_region(x, y, regions):  # pragma: no cover - compiled
    """Whether ``(x, y)`` lies in one of ``regions`` ``(R, H, 3)``, each the half-planes of :func:`in_region`."""
    for r in range(regions.shape[0]):
        if in_region(x, y, regions[r]):
            return True
    return False


@numba.njit(cache=True)
def _drive(x, y, speed, heading, steering, throttle, walls, unsafe, goal_x, goal_y):  # pragma: no cover - compiled
    """One step of the car and its reward (without the bonus): ``(x', y', v', heading', reward, crashed)``.

    ``unsafe`` ``(R, H, 3)``: regions where ending the step is a crash as well (none on the track
    segments; the wrong halls of the obstacle modes). Rows ``(0, 0, 0)`` pad a region's half-planes.
    """
    nx, ny, nv, nh, crashed = step_car(x, y, speed, heading, steering, throttle, walls)
    if not crashed and _in_any_region(nx, ny, unsafe):
        crashed = True
    if crashed:
        reward = CRASH_REWARD
    else:
        before = abs(goal_x - x) + abs(goal_y - y)
        after = abs(goal_x - nx) + abs(goal_y - ny)
        reward = STEP_REWARD + PROGRESS_GAIN * (before - after)
    return nx, ny, nv, _wrap_angle(nh), reward, crashed


_NO_UNSAFE_REGIONS = np.zeros((0, 1, 3))


def carry_pose(
    x: float, y: float, heading: float, goal: Sequence[float], start: Sequence[float]
) -> tuple[float, float, float]:
    """The pose ``(x, y, heading)`` near a goal pose carried rigidly onto a start pose: the jump of every F1/10th env.

    The offset from the goal point is rotated by (start heading - goal heading) and added to the
    start point; the heading turns by the same angle (and is wrapped into ``[-pi, pi)``).
    """
    gx, gy, gh = goal
    sx, sy, sh = start
    turn = sh - gh
    c, s = math.cos(turn), math.sin(turn)
    dx, dy = x - gx, y - gy
    return sx + c * dx - s * dy, sy + s * dx + c * dy, float(_wrap_angle(heading + turn))


def jump_pose(state: np.ndarray, completed: int, next_subtask: int) -> np.ndarray:
    """The state ``(x, y, speed, heading)`` after the jump from ``completed`` into ``next_subtask``.

    The completed segment's goal pose is carried onto the next segment's nominal start pose
    (:func:`carry_pose`); the speed is kept.
    """
    x, y, speed, heading = (float(v) for v in state)
    nx, ny, nh = carry_pose(x, y, heading, _GOALS[completed], _STARTS[next_subtask])
    return np.array([nx, ny, speed, nh])


_COLORS = {
    "background": (90, 90, 90),
    "floor": (245, 245, 245),
    "wall": (20, 20, 20),
    "completion": (150, 205, 150),
    "start": (140, 170, 230),
    "path": (40, 90, 200),
    "ray": (240, 150, 40),
    "car": (210, 30, 30),
    "crash": (120, 0, 120),
    "text": (255, 255, 255),
}
_VIEW_SIZE = 13.0


class LidarCarEnv(MultiTaskEnv[np.ndarray]):
    """What the F1/10th envs share: the car's action modes, its LiDAR, and drawing the car with its rays and path.

    The state is an array that starts with ``(x, y, speed, heading)``. Subclasses pass their subtasks
    and limits, implement the multi-task hooks, and override :meth:`_observation_space` when the
    observation holds more than the LiDAR ranges. Arguments as :class:`F110Env`.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}
    # A step drives at most MAX_SPEED * TIME_STEP (speeds start and relax within [0, MAX_SPEED]), so the
    # L1 distance to the goal falls by at most sqrt(2) times that; a crash replaces the reward.
    reward_bounds: tuple[float, float] | None = (
        CRASH_REWARD,
        STEP_REWARD + PROGRESS_GAIN * math.sqrt(2.0) * MAX_SPEED * TIME_STEP,
    )

    def __init__(
        self,
        *,
        subtasks: Sequence[str],
        subtask_time_limit: int | None,
        max_episode_steps: int | None,
        initial_subtask: int | str | None,
        successors: np.ndarray | Sequence[Sequence[bool]] | None,
        adversary: Adversary | None,
        num_beams: int,
        range_noise: float,
        action: str,
        completion_bonus: float,
        gamma: float,
        render_mode: str | None,
        render_size: int,
        render_beams: int,
    ) -> None:
        angles = beam_angles(num_beams)
        range_noise = non_negative(range_noise, "range_noise")  # a standard deviation, in metres
        if action not in ACTIONS:
            raise ValueError(f"action must be one of {ACTIONS}, got {action!r}")
        render_size = positive_int(render_size, "render_size", minimum=64)  # pixels
        render_beams = non_negative_int(render_beams, "render_beams")
        super().__init__(
            observation_space=self._observation_space(
                spaces.Box(0.0, LIDAR_RANGE, shape=(len(angles),), dtype=np.float32)
            ),
            action_space=spaces.Box(-1.0, 1.0, shape=(1 if action == "steering" else 2,), dtype=np.float32),
            subtasks=subtasks,
            completion_bonus=completion_bonus,
            gamma=gamma,
            subtask_time_limit=subtask_time_limit,
            max_episode_steps=max_episode_steps,
            initial_subtask=initial_subtask,
            successors=successors,
            adversary=adversary,
            render_mode=render_mode,
        )
        self.num_beams = len(angles)
        self.beam_angles = angles
        self.range_noise = float(range_noise)
        self.action_mode = action
        self._cos_angles = np.cos(angles)
        self._sin_angles = np.sin(angles)
        self.render_size = int(render_size)
        self.render_beams = int(render_beams)
        self._crash_point: tuple[float, float] | None = None

    def _observation_space(self, lidar: spaces.Box) -> spaces.Box:
        """The ``"observation"`` space, given the LiDAR's (the default: the LiDAR ranges alone)."""
        return lidar

    # ------------------------------------------------------------------ the car and its LiDAR
    def _controls(self, action: np.ndarray) -> tuple[float, float]:
        """``(steering, throttle)`` of an action: steering in ``[-1, 1]``, the motor input ``u`` in ``[0, 30]``."""
        if self.action_mode == "steering":
            return float(action[0]), CONSTANT_THROTTLE
        return float(action[1]), 0.5 * (float(action[0]) + 1.0) * MAX_THROTTLE

    def _lidar(
        self, x: float, y: float, heading: float, walls: np.ndarray, out: np.ndarray | None = None
    ) -> np.ndarray:
        """The noise-free ranges (float32) seen from ``(x, y, heading)`` among ``walls`` ``(M, 4)``, into ``out``."""
        if out is None:
            out = np.empty(self.num_beams, dtype=np.float32)
        scan_into(x, y, heading, self._cos_angles, self._sin_angles, walls, LIDAR_RANGE, out)
        return out

    def _noisy_lidar(
        self, x: float, y: float, heading: float, walls: np.ndarray, out: np.ndarray | None = None
    ) -> np.ndarray:
        """The ranges with the env's Gaussian range noise (drawn from ``np_random``), clipped to ``[0, 5]``."""
        out = self._lidar(x, y, heading, walls, out)
        if self.range_noise > 0.0:
            noisy = out + self.np_random.normal(0.0, self.range_noise, size=out.shape)
            out[:] = np.clip(noisy, 0.0, LIDAR_RANGE)  # rounded to float32 as it is stored
        return out

    # ------------------------------------------------------------------ rendering
    def _approach(
        self, goal: Sequence[float], is_complete: Callable[[float, float], bool]
    ) -> tuple[float, float, float, np.ndarray]:
        """A pose ``(x, y, heading)`` just short of a goal region, and the action driving straight on.

        The pose lies on the line into the goal point along the goal heading, backed off in steps of
        5 cm until the region is left, then 5 cm more: one step straight on (about 0.2 m at
        :data:`APPROACH_SPEED` and the constant throttle) re-enters it (:meth:`completing_moves`).
        """
        gx, gy, heading = goal
        ux, uy = math.cos(heading), math.sin(heading)
        distance = 0.05
        while is_complete(gx - distance * ux, gy - distance * uy) and distance < 10.0:
            distance += 0.05
        distance += 0.05
        throttle = 2.0 * CONSTANT_THROTTLE / MAX_THROTTLE - 1.0
        action = np.array([0.0] if self.action_mode == "steering" else [throttle, 0.0], dtype=np.float32)
        return gx - distance * ux, gy - distance * uy, float(_wrap_angle(heading)), action

    def _trace_point(self, state: np.ndarray) -> tuple[float, float]:
        return float(state[0]), float(state[1])

    def _on_reset(self) -> None:
        self._crash_point = None

    def _on_step(self, previous: np.ndarray, action: Any, info: dict[str, Any]) -> None:
        if info["crashed"] and self.trace:
            self._crash_point = self.trace[-1]

    def _line_width(self) -> float:
        """The walls' width in pixels (thinner lines scale from it)."""
        return max(2.0, self.render_size / 150)

    def _draw_car(self, canvas: Canvas, walls: np.ndarray) -> None:
        """Draw the LiDAR rays (noise-free, among ``walls``), the path in this subtask, the car and any crash."""
        assert self.state is not None  # drawn only during an episode
        width = self._line_width()
        x, y, _, heading = (float(v) for v in self.state[:4])
        if self.render_beams > 0:
            ranges = self._lidar(x, y, heading, walls)
            picked = np.unique(np.linspace(0, self.num_beams - 1, min(self.render_beams, self.num_beams)).astype(int))
            angles = heading + self.beam_angles[picked]
            ends = np.stack([x + ranges[picked] * np.cos(angles), y + ranges[picked] * np.sin(angles)], axis=1)
            canvas.lines(np.repeat([[x, y]], len(picked), axis=0), ends, _COLORS["ray"], 1.0)
        canvas.polyline(self.trace, _COLORS["path"], max(1.0, width / 2))
        canvas.circle((x, y), 0.15, _COLORS["car"])
        canvas.lines(
            np.array([[x, y]]),
            np.array([[x + 0.4 * math.cos(heading), y + 0.4 * math.sin(heading)]]),
            _COLORS["car"],
            width,
        )
        if self._crash_point is not None:
            canvas.circle(self._crash_point, 0.25, _COLORS["crash"])


class F110Env(LidarCarEnv):
    """The F1/10th car over five track segments; see the module docstring for geometry, spaces and reward.

    Args:
        subtask_time_limit: steps per segment before truncation (reference: 50).
        max_episode_steps: steps per episode before truncation (reference training cap: 500; ``None``
            lifts it, e.g. for evaluating 25-segment tracks).
        initial_subtask: first segment (name or index), or ``None`` for a uniformly random one.
        successors: optional ``(5, 5)`` boolean constraints on which segment may follow which.
        adversary: who picks the next segment (default uniform random).
        num_beams: LiDAR beams spread over -115 .. +115 deg (reference: 1081).
        range_noise: standard deviation (metres) of Gaussian noise on every range (reference: 0).
        action: ``"steering"`` (1-D, constant throttle) or ``"throttle_steering"`` (2-D).
        completion_bonus: B (reference: 100).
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
            subtasks=F110_SUBTASKS,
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
        self.segments: tuple[Segment, ...] = SEGMENTS

    # ------------------------------------------------------------------ public helpers
    def scan(self, state: Sequence[float] | np.ndarray, subtask: int | str) -> np.ndarray:
        """The noise-free LiDAR ranges (float32) of ``state`` ``(x, y, speed, heading)`` in ``subtask``'s segment."""
        index = parse_subtask(subtask, self.subtasks)
        return self._lidar(float(state[0]), float(state[1]), float(state[3]), _WALLS[index])

    def sample_naive_initial_state(self, subtask: int) -> np.ndarray:
        """The NAIVE baseline's hand-chosen start distribution: the segment's nominal start pose with its noise."""
        return self._sample_initial_state(subtask)

    # ------------------------------------------------------------------ hooks
    def _sample_initial_state(self, subtask: int) -> np.ndarray:
        sx, sy, sh = _STARTS[subtask]
        rng = self.np_random
        noise = START_POSITION_NOISE
        return np.array(
            [
                sx + rng.uniform(-noise, noise),
                sy + rng.uniform(-noise, noise),
                rng.uniform(START_SPEED - START_SPEED_NOISE, START_SPEED + START_SPEED_NOISE),
                sh + rng.uniform(-START_HEADING_NOISE, START_HEADING_NOISE),
            ]
        )

    def _check_initial_state(self, state: Any, subtask: int) -> np.ndarray:
        name = self.subtasks[subtask]
        try:
            values = real_array(state)
        except (TypeError, ValueError) as error:
            raise ValueError(f"initial_state must be (x, y, speed, heading), got {state!r}") from error
        if values.shape != (4,):
            raise ValueError(f"initial_state must be (x, y, speed, heading) of shape (4,), got shape {values.shape}")
        if not np.isfinite(values).all():
            raise ValueError(f"initial_state must be finite, got {tuple(values.tolist())}")
        x, y, speed, heading = (float(v) for v in values)
        if not 0.0 <= speed <= MAX_SPEED:
            raise ValueError(f"initial_state speed must lie in [0, {MAX_SPEED:g}] m/s, got {speed}")
        segment = self.segments[subtask]
        if not segment.contains_interior(x, y):
            raise ValueError(f"initial_state position ({x}, {y}) lies outside the track of segment {name!r}")
        distance = float(wall_distance(x, y, _WALLS[subtask]))
        if distance <= CRASH_DISTANCE:
            raise ValueError(
                f"initial_state position ({x}, {y}) lies within {CRASH_DISTANCE} m of a wall of segment {name!r} "
                f"(distance {distance:.4g} m): that is a crash"
            )
        if in_region(x, y, _COMPLETION[subtask]):
            raise ValueError(f"initial_state position ({x}, {y}) already completes segment {name!r}")
        return np.array([x, y, speed, float(_wrap_angle(heading))])

    def completing_moves(self, subtask: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """One per segment: from just short of its completion region, towards its goal pose, straight on."""
        index = parse_subtask(subtask, self.subtasks)
        x, y, heading, action = self._approach(_GOALS[index], lambda x, y: bool(in_region(x, y, _COMPLETION[index])))
        return [(np.array([x, y, APPROACH_SPEED, heading]), action)]

    def _transition(self, state: np.ndarray, action: np.ndarray, subtask: int):
        steering, throttle = self._controls(action)
        goal = _GOALS[subtask]
        x, y, speed, heading, reward, crashed = _drive(
            state[0],
            state[1],
            state[2],
            state[3],
            steering,
            throttle,
            _WALLS[subtask],
            _NO_UNSAFE_REGIONS,
            goal[0],
            goal[1],
        )
        return np.array([x, y, speed, heading]), reward, crashed

    def _is_complete(self, state: np.ndarray, subtask: int) -> bool:
        return bool(in_region(state[0], state[1], _COMPLETION[subtask]))

    def _jump(self, state: np.ndarray, completed: int, next_subtask: int) -> np.ndarray:
        return jump_pose(state, completed, next_subtask)

    def _observe(self, state: np.ndarray, subtask: int) -> np.ndarray:
        return self._noisy_lidar(state[0], state[1], state[3], _WALLS[subtask])

    # ------------------------------------------------------------------ rendering
    def _draw(self) -> np.ndarray:
        subtask = self.current_subtask if self.state is not None else 0
        segment = self.segments[subtask]
        cx, cy = segment.view_centre
        half = _VIEW_SIZE / 2.0
        canvas = Canvas(
            (cx - half, cx + half, cy - half, cy + half), size=self.render_size, background=_COLORS["background"]
        )
        canvas.fill_polygon(segment.interior, _COLORS["floor"])
        canvas.fill_polygon(segment.completion_polygon, _COLORS["completion"])
        sx, sy, _ = segment.start
        canvas.fill_rect(sx - 0.2, sy - 0.2, sx + 0.2, sy + 0.2, _COLORS["start"])
        width = self._line_width()
        for polyline in segment.walls:
            canvas.polyline(polyline, _COLORS["wall"], width)
        if self.state is None:
            return canvas.image
        label = f"{self.subtasks[subtask]}, {self.subtasks_completed} completed"
        canvas.text((cx - half + 0.1, cy + half - 0.1), label, _COLORS["text"], max(9, self.render_size // 30))
        self._draw_car(canvas, _WALLS[subtask])
        return canvas.image
