"""``RobustF110-v0``: the F1/10th racing car with a LiDAR over five track segments.

Modules: :mod:`~robust_options.envs.f110.segments` (segment walls, completion regions, goal and start
poses), :mod:`~robust_options.envs.f110.dynamics` (closed-form kinematic bicycle, exact collision along
the step), :mod:`~robust_options.envs.f110.lidar` (numba ray casting) and
:mod:`~robust_options.envs.f110.env` (the multi-task env, documented there).
"""

from robust_options.envs.f110.dynamics import step_car
from robust_options.envs.f110.env import F110Env, jump_pose
from robust_options.envs.f110.lidar import beam_angles, scan
from robust_options.envs.f110.segments import F110_SUBTASKS, SEGMENTS, Segment

__all__ = ["F110_SUBTASKS", "SEGMENTS", "F110Env", "Segment", "beam_angles", "jump_pose", "scan", "step_car"]
