"""The F1/10th racing car with a LiDAR: ``RobustF110-v0`` over five track segments and the authors' obstacle-mode envs.

``RobustF110Rooms-v0`` (a room of four halls), ``RobustF110Blocked-v0`` (a hall narrowed by blocks),
``RobustF110Turn-v0`` (``RobustF110-v0``'s segments as the authors' obstacle modes),
``RobustF110ObstacleTesting-v0`` (the authors' first obstacle modes, with their own reward).

Modules: :mod:`~robust_options.envs.f110.segments` (segment walls, completion regions, goal and start
poses), :mod:`~robust_options.envs.f110.dynamics` (closed-form kinematic bicycle, exact collision along
the step), :mod:`~robust_options.envs.f110.lidar` (numba ray casting),
:mod:`~robust_options.envs.f110.env` (the track env, documented there),
:mod:`~robust_options.envs.f110.obstacles` (subtasks of walls, a random obstacle and unsafe regions),
:mod:`~robust_options.envs.f110.rooms` (the authors' room of four halls),
:mod:`~robust_options.envs.f110.blocked` (the authors' blocked hall),
:mod:`~robust_options.envs.f110.turn` (the authors' straight and turns) and
:mod:`~robust_options.envs.f110.obstacle_testing` (their first obstacle modes), each documented there.
"""

from robust_options.envs.f110.blocked import BLOCKED_MODES, F110_BLOCKED_SUBTASKS, F110BlockedEnv
from robust_options.envs.f110.dynamics import step_car
from robust_options.envs.f110.env import F110Env, jump_pose
from robust_options.envs.f110.lidar import beam_angles, scan
from robust_options.envs.f110.obstacle_testing import (
    F110_OBSTACLE_TESTING_SUBTASKS,
    TESTING_MODES,
    CentreLineMode,
    F110ObstacleTestingEnv,
)
from robust_options.envs.f110.obstacles import F110ObstacleEnv, ObstacleMode
from robust_options.envs.f110.rooms import F110_ROOMS_SUBTASKS, ROOM_MODES, F110RoomsEnv
from robust_options.envs.f110.segments import F110_SUBTASKS, SEGMENTS, Segment
from robust_options.envs.f110.turn import F110_TURN_SUBTASKS, TURN_MODES, F110TurnEnv

__all__ = [
    "BLOCKED_MODES",
    "F110_BLOCKED_SUBTASKS",
    "F110_OBSTACLE_TESTING_SUBTASKS",
    "F110_ROOMS_SUBTASKS",
    "F110_SUBTASKS",
    "F110_TURN_SUBTASKS",
    "ROOM_MODES",
    "SEGMENTS",
    "TESTING_MODES",
    "TURN_MODES",
    "CentreLineMode",
    "F110BlockedEnv",
    "F110Env",
    "F110ObstacleEnv",
    "F110ObstacleTestingEnv",
    "F110RoomsEnv",
    "F110TurnEnv",
    "ObstacleMode",
    "Segment",
    "beam_angles",
    "jump_pose",
    "scan",
    "step_car",
]
