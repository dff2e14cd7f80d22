"""The F1/10th racing car with a LiDAR: ``RobustF110-v0`` over five track segments, ``RobustF110Rooms-v0`` in a room.

Modules: :mod:`~robust_options.envs.f110.segments` (segment walls, completion regions, goal and start
poses), :mod:`~robust_options.envs.f110.dynamics` (closed-form kinematic bicycle, exact collision along
the step), :mod:`~robust_options.envs.f110.lidar` (numba ray casting),
:mod:`~robust_options.envs.f110.env` (the track env, documented there),
:mod:`~robust_options.envs.f110.obstacles` (subtasks of walls, a random obstacle and unsafe regions)
and :mod:`~robust_options.envs.f110.rooms` (the authors' room of four halls, documented there).
"""

from robust_options.envs.f110.dynamics import step_car
from robust_options.envs.f110.env import F110Env, jump_pose
from robust_options.envs.f110.lidar import beam_angles, scan
from robust_options.envs.f110.obstacles import F110ObstacleEnv, ObstacleMode
from robust_options.envs.f110.rooms import F110_ROOMS_SUBTASKS, ROOM_MODES, F110RoomsEnv
from robust_options.envs.f110.segments import F110_SUBTASKS, SEGMENTS, Segment

__all__ = [
    "F110_ROOMS_SUBTASKS",
    "F110_SUBTASKS",
    "ROOM_MODES",
    "SEGMENTS",
    "F110Env",
    "F110ObstacleEnv",
    "F110RoomsEnv",
    "ObstacleMode",
    "Segment",
    "beam_angles",
    "jump_pose",
    "scan",
    "step_car",
]
