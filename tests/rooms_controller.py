"""A scripted Rooms controller used by the tests: it always succeeds, whatever the task.

It leaves every room through the half of the exit that lands in the right half of the next room's
bottom door (never the side lane), so after any jump it starts again at x = 0.5.
"""

from __future__ import annotations

import math

import numpy as np

# Per subtask (left, right, up): the waypoints, in order, from the bottom door to beyond the exit.
WAYPOINTS = {
    0: [(0.5, 0.5), (-5.5, 0.5)],
    1: [(0.5, -0.5), (5.5, -0.5)],
    2: [(0.5, 5.5)],
}


def action_towards(position: np.ndarray, target: tuple[float, float]) -> np.ndarray:
    """The action moving straight towards ``target`` by at most 1 (negative speed for westward moves)."""
    dx, dy = target[0] - position[0], target[1] - position[1]
    distance = math.hypot(dx, dy)
    speed = min(1.0, distance)
    phi = math.atan2(dy, dx)
    if math.cos(phi) < 0:  # the heading only covers [-pi/2, pi/2]: go backwards instead
        speed, phi = -speed, phi - math.copysign(math.pi, phi)
    return np.array([speed, phi / (math.pi / 2)], dtype=np.float32)


def safe_action(observation: dict) -> np.ndarray:
    """The controller's action for one Dict observation of ``RobustRooms-v0``."""
    position = np.asarray(observation["observation"], dtype=np.float64) * 6.0
    subtask = int(observation["subtask"])
    path = WAYPOINTS[subtask]
    # Observations are float32: compare with a tolerance far above their rounding.
    for target in path[:-1]:
        if position[1] < target[1] - 1e-3:
            return action_towards(position, target)
    return action_towards(position, path[-1])
